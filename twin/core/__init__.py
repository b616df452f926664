"""Foundations: errors, units, configuration, the stage's parameters, progress bars, versions, the
registry of named extensions (patterns, samples), importing user code."""

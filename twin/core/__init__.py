"""Foundations: errors, units, configuration, the stage's parameters, progress bars, versions."""

"""Runnable scenario scripts (``python scenarios/NAME.py`` or ``afm-twin NAME``); shipped in the wheel as ``twin.scenarios``."""

"""Rerun recordings: the recorder, the blueprint, reading back and repairing."""

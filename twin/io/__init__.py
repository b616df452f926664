"""Files and streams: atomic writes, Gwyddion exports, Rerun recordings."""

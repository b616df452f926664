"""Imaging: settings, the pipeline of one imaging run, spiral-to-raster mapping, metrics, plots."""

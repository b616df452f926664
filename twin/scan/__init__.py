"""Scan patterns (CAV, CLV, raster): laws, scan times, path lengths; tracking metrics."""

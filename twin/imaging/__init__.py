"""Imaging: settings, the pipeline of one imaging run, spiral-to-raster mapping, metrics, plots.

Public names of the pipeline (:mod:`twin.imaging.pipeline`): :class:`ImagingSettings`,
:func:`run_scan` (plan → commands → scanner loop → lever pass → acquisition),
:func:`form_images`, :func:`image_quality_summary`, and the stages :func:`plan_trajectory`,
:func:`scan_commands`, :func:`acquisition_from_run`.
"""

from twin.imaging.pipeline import (Acquisition, ImagingSettings, acquisition_from_run, form_images,
                                   image_quality_summary, plan_trajectory, run_scan, scan_commands)

__all__ = ["ImagingSettings", "run_scan", "form_images", "image_quality_summary", "plan_trajectory", "scan_commands",
           "acquisition_from_run", "Acquisition"]

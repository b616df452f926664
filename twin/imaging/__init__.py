"""Imaging: one AFM imaging run from scan plan to images and metrics.

The public API: :class:`ImagingConfig`, :func:`run_scan` (the whole run), its stages
(:func:`plan_scan` -> :class:`ScanPlan`, :func:`scanner_runner`, :func:`run_scanner_loop`,
:func:`run_lever_pass`, :func:`acquire`; :mod:`twin.imaging.stages`), :func:`form_images` and
:func:`image_quality_summary`; :func:`frame_samples` drops a pattern's lead-in.
"""

from twin.imaging.pipeline import form_images, frame_samples, image_quality_summary, run_scan, signal_image
from twin.imaging.settings import (
    LEVER_CONTACTS,
    LEVER_STEPPINGS,
    SHAPINGS,
    TIER_NAMES,
    ImagingSection,
    ImagingConfig,
    check_against_stage,
    check_imaging_extras,
)
from twin.imaging.stages import (
    Acquisition,
    ScanPlan,
    acquire,
    acquisition_from_run,
    lever_info,
    plan_scan,
    plan_trajectory,
    run_lever_pass,
    run_scanner_loop,
    scan_commands,
    scanner_runner,
    velocity_um_s,
)

__all__ = [
    "ImagingConfig",
    "ImagingSection",
    "SHAPINGS",
    "LEVER_CONTACTS",
    "LEVER_STEPPINGS",
    "TIER_NAMES",
    "check_against_stage",
    "check_imaging_extras",
    "run_scan",
    "form_images",
    "signal_image",
    "frame_samples",
    "image_quality_summary",
    "ScanPlan",
    "plan_scan",
    "scanner_runner",
    "run_scanner_loop",
    "run_lever_pass",
    "lever_info",
    "acquire",
    "plan_trajectory",
    "scan_commands",
    "acquisition_from_run",
    "velocity_um_s",
    "Acquisition",
]

"""Where the MJCF models are: the ``twin.models`` data package (wheel) or ``models/``."""

from __future__ import annotations

from pathlib import Path

from twin.core.errors import ConfigError
from twin.core.resources import data_dir


def models_dir() -> Path:
    """Folder holding the MJCF files, installed (``twin/models``) or in the source tree."""
    return data_dir("twin.models", "models", "common.xml")


def model_path(name: str) -> Path:
    """Path of a model file, e.g. ``model_path("stage_scene.xml")``; clear error if missing.

    Parameters
    ----------
    name : str
        File name inside :func:`models_dir`, or an absolute path (used as it is).
    """
    path = Path(name) if Path(name).is_absolute() else models_dir() / name
    if not path.is_file():
        raise ConfigError(f"model file not found: {path}")
    return path

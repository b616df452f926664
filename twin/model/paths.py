"""Where the MJCF models are: the ``twin.models`` data package (wheel) or ``models/``."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from twin.core.errors import ConfigError


def models_dir() -> Path:
    """Folder holding the MJCF files, installed (``twin/models``) or in the source tree."""
    try:
        p = Path(str(resources.files("twin.models")))
        if (p / "common.xml").is_file():
            return p
    except ModuleNotFoundError:
        pass
    p = Path(__file__).resolve().parents[2] / "models"
    if (p / "common.xml").is_file():
        return p
    raise ConfigError("cannot find the afm-twin MJCF models (twin.models package or ./models/)")


def model_path(name: str) -> Path:
    """Path of a model file, e.g. ``model_path("stage_scene.xml")``; clear error if missing."""
    path = Path(name) if Path(name).is_absolute() else models_dir() / name
    if not path.is_file():
        raise ConfigError(f"model file not found: {path}")
    return path

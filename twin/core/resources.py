"""Data folders that ship inside the wheel as data packages and sit beside the code in a
source checkout (the MJCF models, the scenario scripts)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from twin.core.errors import ConfigError

#: the source checkout's root (the folder holding ``twin/``)
SOURCE_ROOT = Path(__file__).resolve().parents[2]


def data_dir(package: str, source_folder: str, marker: str) -> Path:
    """The folder of data package ``package`` (installed), else ``source_folder`` of the source
    checkout; the one that holds the file ``marker``.

    Parameters
    ----------
    package : str
        The data package, e.g. ``"twin.models"``.
    source_folder : str
        Its folder in the source checkout, e.g. ``"models"``.
    marker : str
        A file the folder must hold.

    Raises
    ------
    ConfigError
        Neither holds ``marker``.
    """
    try:
        p = Path(str(resources.files(package)))
        if (p / marker).is_file():
            return p
    except ModuleNotFoundError:
        pass
    p = SOURCE_ROOT / source_folder
    if (p / marker).is_file():
        return p
    raise ConfigError(f"cannot find {marker} (the {package} package or ./{source_folder}/ of a source checkout)")

"""What the machine holds for a run: the data folders that ship inside the wheel as data packages
and sit beside the code in a source checkout (the MJCF models, the scenario scripts), and the
memory still available."""

from __future__ import annotations

import os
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


def available_memory_bytes() -> int | None:
    """Memory (bytes) this process can still take without swapping, or None where it cannot be read.

    Linux's own estimate, ``MemAvailable`` of ``/proc/meminfo`` (proc(5)), bounded by the control
    group's limit where one is set (cgroup v2 ``memory.max`` less ``memory.current``, as in a
    container); elsewhere the free physical pages (``os.sysconf``).
    """
    found = []
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                found.append(int(line.split()[1]) * 1024)  # kB
    except (OSError, ValueError, IndexError):
        pass
    try:
        cg = Path("/sys/fs/cgroup")
        limit = (cg / "memory.max").read_text().strip()
        if limit != "max":
            found.append(int(limit) - int((cg / "memory.current").read_text().strip()))
    except (OSError, ValueError):
        pass
    if not found:
        try:
            found.append(int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE")))
        except (AttributeError, OSError, ValueError):
            return None
    return max(0, min(found))

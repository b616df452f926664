"""Crash-safe file output: everything is written to a temporary file and renamed.

A run that is interrupted or diverges never leaves a half-written file behind and never
corrupts a file that was already complete: the temporary file is flushed to the disk
(``fsync``) before the rename. Inside :func:`synced_in_background` that last step, the wait for
the disk, happens in a second thread while the run goes on.
"""

from __future__ import annotations

import contextlib
import contextvars
import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

#: the pending last steps of the atomic writes of :func:`synced_in_background` (this thread's, if any)
_BACKGROUND: contextvars.ContextVar = contextvars.ContextVar("afm_twin_synced_in_background", default=None)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_file(path: str | os.PathLike):
    """A file written atomically, as a context manager: the block writes into the binary file object
    it gets (a temporary file in the same folder, open for writing and reading), which is flushed
    to the disk and renamed to ``path`` when the block ends; a block that fails leaves no file and
    ``path`` as it was.

    Inside :func:`synced_in_background` the flush and the rename happen in its thread: the file has
    its name when the ``with`` block of :func:`synced_in_background` ends.

    Parameters
    ----------
    path : path-like
        Output file; missing parent folders are created, an existing file is replaced.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    fh = os.fdopen(fd, "w+b")  # readable too: HDF5 reads back what it writes
    try:
        yield fh
        fh.flush()
    except BaseException:
        _discard(fh, tmp)
        raise
    pending = _BACKGROUND.get()
    if pending is None:
        _sync_and_rename(fh, tmp, path)
    else:
        pending[1].append(pending[0].submit(_sync_and_rename, fh, tmp, path))


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (:func:`atomic_file`: a temporary file in the same
    folder, flushed to the disk, then renamed).

    Parameters
    ----------
    path : path-like
        Output file; missing parent folders are created, an existing file is replaced.
    data : bytes
        The file's whole content.
    """
    with atomic_file(path) as fh:
        fh.write(data)
    return Path(path)


def _sync_and_rename(fh, tmp: str, path: Path) -> None:
    """The last step of an atomic write: the written temporary file to the disk, then to its name."""
    try:
        os.fsync(fh.fileno())
        fh.close()
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the usual permissions
        os.replace(tmp, path)
    except BaseException:
        _discard(fh, tmp)
        raise


def _discard(fh, tmp: str) -> None:
    fh.close()
    try:
        os.unlink(tmp)
    except FileNotFoundError:
        pass


@contextlib.contextmanager
def synced_in_background():
    """Atomic writes inside the ``with`` block (of this thread) hand their wait for the disk and their
    rename to a second thread, which runs while the block goes on (the wait holds no lock of
    Python's); the block's end waits for all of them, also when it fails, and raises the first of
    their errors: the wait for the disk of a run's large exports, out of the run's way."""
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(1, thread_name_prefix="afm-twin-sync") as pool:
        jobs: list = []
        token = _BACKGROUND.set((pool, jobs))
        try:
            yield
        finally:
            _BACKGROUND.reset(token)
            errors = [e for e in (j.exception() for j in jobs) if e is not None]  # waits for each
        if errors:  # (the block's own error, if any, has gone up already)
            raise errors[0]


def _json_default(obj: Any):
    import numpy as np

    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


#: significant digits a float keeps in the JSON files: a float64 prints with up to 17, of which the
#: last one or two are the rounding of the arithmetic that made it (29.999999999999996 for 30);
#: 15 drop those and keep everything else (a summary value still matches its closed form to 1e-14)
JSON_DIGITS = 15


def _clean(obj: Any):
    """Replace non-finite floats by None so the JSON stays standard, and round the others to
    :data:`JSON_DIGITS` significant digits."""
    if isinstance(obj, float):
        return float(f"{obj:.{JSON_DIGITS}g}") if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    return obj


def atomic_write_json(path: str | os.PathLike, obj: Any) -> Path:
    """Write ``obj`` as indented JSON atomically (numpy scalars/arrays allowed).

    Parameters
    ----------
    path : path-like
        Output file (conventionally ``*.json``).
    obj : object
        JSON-serialisable data; numpy scalars and arrays and ``Path`` objects are converted,
        non-finite floats are written as ``null``, the others with :data:`JSON_DIGITS`
        significant digits.
    """
    text = json.dumps(_clean(json.loads(json.dumps(obj, default=_json_default))), indent=2, sort_keys=False)
    return atomic_write_bytes(path, (text + "\n").encode())


def atomic_save_figure(fig, path: str | os.PathLike, dpi: int = 120, tight: bool = True) -> Path:
    """Save a matplotlib figure as PNG atomically.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure.
    path : path-like
        Output file (conventionally ``*.png``).
    dpi : int
        Resolution, dots per inch.
    tight : bool
        Crop to the drawn content (``bbox_inches="tight"``, one more layout pass); ``False`` for a
        figure laid out at fixed margins.
    """
    import io

    buf = io.BytesIO()
    # zlib level 1: a third of the default level's encoding time for ~15 % larger PNGs (lossless either way)
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight" if tight else None, pil_kwargs={"compress_level": 1})
    return atomic_write_bytes(path, buf.getvalue())

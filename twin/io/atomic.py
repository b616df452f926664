"""Crash-safe file output: everything is written to a temporary file and renamed.

A run that is interrupted or diverges never leaves a half-written file behind and never
corrupts a file that was already complete.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temporary file in the same folder, then rename).

    Parameters
    ----------
    path : path-like
        Output file; missing parent folders are created, an existing file is replaced.
    data : bytes
        The file's whole content.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the usual permissions
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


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

"""The header of a ``.npy`` array, read before the array: its shape and type, so that a file can be
bounded and a pickle refused without loading anything (NumPy's own ``numpy.lib.format`` readers)."""

from __future__ import annotations

import numpy as np


def read_npy_header(fh) -> tuple[tuple, np.dtype]:
    """(shape, dtype) of the ``.npy`` array that ``fh`` is positioned at (the file or a zip member).

    Parameters
    ----------
    fh : binary file object
        Open at the start of the ``.npy`` data.

    Raises
    ------
    ValueError
        Not a ``.npy`` array (NumPy's message).
    """
    major, _ = np.lib.format.read_magic(fh)
    read = np.lib.format.read_array_header_1_0 if major == 1 else np.lib.format.read_array_header_2_0
    shape, _, dtype = read(fh)
    return tuple(shape), dtype

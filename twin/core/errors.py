"""Exceptions raised by the twin.

Every check on user input raises :class:`ConfigError` (a ``ValueError``) *before* any
simulation starts, with a message that names the parameter and the allowed range.
Problems found while stepping (MuJoCo warnings, non-finite state, divergence) raise
:class:`SimulationError`, which carries the partial result recorded so far.
"""

from __future__ import annotations


class ConfigError(ValueError):
    """A parameter is outside its allowed range (raised before stepping)."""


class SimulationError(RuntimeError):
    """The simulation became invalid mid-run.

    Parameters
    ----------
    message : str
        What went wrong, including the simulated time in seconds.
    time_s : float
        Simulated time at which the problem was detected.
    partial : object, optional
        The result recorded up to the failure (flagged incomplete), if any.
    """

    def __init__(self, message: str, time_s: float = float("nan"), partial=None):
        super().__init__(message)
        self.time_s = time_s
        self.partial = partial


def require(condition: bool, message: str) -> None:
    """Raise :class:`ConfigError` with ``message`` unless ``condition`` holds.

    Parameters
    ----------
    condition : bool
        The check that must hold.
    message : str
        The error message, naming the parameter and its allowed range.
    """
    if not condition:
        raise ConfigError(message)


def require_finite(name: str, value, unit: str = "") -> float:
    """Check ``value`` is a finite number (not a bool); return it as float. The error names
    ``name``, the unit and the value.

    Parameters
    ----------
    name : str
        The parameter's name.
    value : float
        Its value.
    unit : str
        Its unit, for the message.
    """
    import math

    u = f" ({unit})" if unit else ""
    if isinstance(value, bool):
        raise ConfigError(f"{name} must be a finite number{u}, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a finite number{u}, got {value!r}") from None
    if not math.isfinite(v):
        raise ConfigError(f"{name} must be a finite number{u}, got {value!r}")
    return v


def require_finite_positive(name: str, value: float, unit: str = "") -> float:
    """Check ``value`` is a finite number > 0 (not a bool); return it as float. The one
    positive-number check of the project: the error names ``name``, the unit and the value.

    Parameters
    ----------
    name : str
        The parameter's name.
    value : float
        Its value.
    unit : str
        Its unit, for the message.
    """
    import math

    if isinstance(value, bool):
        raise ConfigError(f"{name} must be a number > 0{(' ' + unit) if unit else ''}, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a number > 0{(' ' + unit) if unit else ''}, got {value!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise ConfigError(f"{name} must be finite and > 0{(' ' + unit) if unit else ''}, got {value!r}")
    return v


def require_count(name: str, value, minimum: int = 2, maximum: int | None = None) -> int:
    """Check ``value`` is an integer >= ``minimum`` (and <= ``maximum`` if given; a whole float
    counts, a bool does not); return it as int.

    Parameters
    ----------
    name : str
        The parameter's name, for the message.
    value : int or float
        Its value.
    minimum : int
        Smallest allowed value.
    maximum : int, optional
        Largest allowed value (no bound by default).

    Returns
    -------
    int
    """
    import math

    bound = f">= {minimum}" if maximum is None else f"in [{minimum}, {maximum}]"
    message = f"{name} must be an integer {bound}, got {value!r}"
    if isinstance(value, bool):
        raise ConfigError(message)
    try:
        f = float(value)
    except (TypeError, ValueError):
        raise ConfigError(message) from None
    if not math.isfinite(f) or f != int(f) or f < minimum or (maximum is not None and f > maximum):
        raise ConfigError(message)
    return int(f)


def _shown(value) -> str:
    """``repr(value)``, a numpy scalar shown as the Python number it holds (``-1.0``, not ``np.float64(-1.0)``).

    Parameters
    ----------
    value : object
        What a message shows.

    Returns
    -------
    str
    """
    if getattr(value, "ndim", None) == 0 and callable(getattr(value, "item", None)):
        value = value.item()
    return repr(value)


def require_range(
    name: str,
    value,
    low: float | None = None,
    high: float | None = None,
    unit: str = "",
    *,
    low_open: bool = False,
    high_open: bool = False,
    note: str = "",
    fmt: str = "g",
) -> float:
    """Check ``value`` is a finite number (not a bool) between ``low`` and ``high``; return it as float.

    The error names ``name``, the range and the value: ``NAME must be in [LOW, HIGH] UNIT, got V``
    (``(`` / ``)`` for an open end), or ``NAME must be >= LOW UNIT, got V`` with one bound.

    Parameters
    ----------
    name : str
        The parameter's name.
    value : float
        Its value.
    low, high : float, optional
        The bounds (None: no bound on that side).
    unit : str
        Its unit, for the message.
    low_open, high_open : bool
        The bound itself is excluded (``>`` / ``<``).
    note : str
        Said after the range, e.g. ``" for n = 10 plays"``.
    fmt : str
        Format of the bounds in the message (``"g"``; ``".4g"`` for a computed bound).

    Returns
    -------
    float
    """
    import math

    if low is not None and high is not None:
        bound = f"in {'(' if low_open else '['}{low:{fmt}}, {high:{fmt}}{')' if high_open else ']'}"
    elif low is not None:
        bound = f"{'>' if low_open else '>='} {low:{fmt}}"
    else:
        bound = f"{'<' if high_open else '<='} {high:{fmt}}"
    message = f"{name} must be {bound}{(' ' + unit) if unit else ''}{note}, got {_shown(value)}"
    if isinstance(value, bool):
        raise ConfigError(message)
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(message) from None
    above = low is None or (v > low if low_open else v >= low)
    below = high is None or (v < high if high_open else v <= high)
    if not (math.isfinite(v) and above and below):
        raise ConfigError(message)
    return v


def require_vector(name: str, values, unit: str = "", *, min_size: int = 1, size: int | None = None, finite=True):
    """``values`` as a 1-D float64 array of at least ``min_size`` values (exactly ``size`` if given),
    finite unless ``finite`` is False, or :class:`ConfigError` naming ``name``.

    Parameters
    ----------
    name : str
        The parameter's name, for the message.
    values : array_like
        Its values.
    unit : str
        Their unit, for the message.
    min_size : int
        Fewest values (0 allows an empty array).
    size : int, optional
        The number of values it must have.
    finite : bool
        Refuse NaN and infinite values.

    Returns
    -------
    numpy.ndarray
    """
    import numpy as np

    u = f" ({unit})" if unit else ""
    try:
        a = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a 1-D array of numbers{u}, got {type(values).__name__}") from None
    if a.ndim != 1:
        raise ConfigError(f"{name} must be a 1-D array{u}, got shape {a.shape}")
    if size is not None and a.size != size:
        raise ConfigError(f"{name} must have {size} values, got {a.size}")
    if a.size < min_size:
        fewest = "be a non-empty 1-D array" if min_size == 1 else f"have at least {min_size} values"
        raise ConfigError(f"{name} must {fewest}, got shape {a.shape}")
    if finite and not np.all(np.isfinite(a)):
        raise ConfigError(f"{name} must be finite{u}, got {int(np.count_nonzero(~np.isfinite(a)))} non-finite values")
    return a


def require_shape(name: str, shape, expected, of: str = "the image") -> None:
    """Raise :class:`ConfigError` unless ``shape`` is ``expected``: ``NAME must have the image's shape E, got S``.

    Parameters
    ----------
    name : str
        The parameter's name.
    shape : tuple of int
        Its shape (``np.shape(value)``).
    expected : tuple of int
        The shape it must have.
    of : str
        Whose shape it must have, for the message.
    """
    if tuple(shape) != tuple(expected):
        raise ConfigError(f"{name} must have {of}'s shape {tuple(expected)}, got {tuple(shape)}")


def require_image(name: str, image_nm):
    """``image_nm`` as a non-empty 2-D float64 array (nm), or :class:`ConfigError` naming ``name``.

    Parameters
    ----------
    name : str
        The parameter's name, for the message.
    image_nm : array_like
        Height image (rows, columns), nm.
    """
    import numpy as np

    try:
        a = np.asarray(image_nm, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a 2-D array of numbers (nm)") from None
    if a.ndim != 2 or a.size == 0:
        raise ConfigError(f"{name} must be a non-empty 2-D array (rows, columns), got shape {a.shape}")
    return a


def suggestion(value: str, choices) -> str:
    """`` (did you mean 'X'?)`` naming the closest of ``choices`` to a misspelt ``value`` (difflib),
    or ``""`` when none is close.

    Parameters
    ----------
    value : str
        What the user gave.
    choices : iterable of str
        The valid names.
    """
    import difflib

    close = difflib.get_close_matches(str(value), list(choices), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def require_choice(name: str, value, choices) -> None:
    """Raise :class:`ConfigError` unless ``value`` is one of ``choices``: ``NAME must be one of A, B,
    got 'X'`` with the closest choice (:func:`suggestion`).

    Parameters
    ----------
    name : str
        The parameter's dotted name, e.g. ``"scanner.drive"``.
    value : object
        What the user gave.
    choices : sequence
        The valid values (named by ``str``).
    """
    if value not in choices:
        names = [str(c) for c in choices]
        raise ConfigError(f"{name} must be one of {', '.join(names)}, got {value!r}" + suggestion(str(value), names))

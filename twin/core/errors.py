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


def require_count(name: str, value, minimum: int = 2) -> int:
    """Check ``value`` is an integer >= ``minimum`` (a whole float counts; a bool does not); return it as int.

    Parameters
    ----------
    name : str
        The parameter's name, for the message.
    value : int or float
        Its value.
    minimum : int
        Smallest allowed value.
    """
    import math

    if isinstance(value, bool):
        raise ConfigError(f"{name} must be an integer >= {minimum}, got {value!r}")
    try:
        f = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be an integer >= {minimum}, got {value!r}") from None
    if not math.isfinite(f) or f != int(f) or f < minimum:
        raise ConfigError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(f)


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
    choices : sequence of str
        The valid values.
    """
    if value not in choices:
        raise ConfigError(
            f"{name} must be one of {', '.join(choices)}, got {value!r}" + suggestion(str(value), choices)
        )

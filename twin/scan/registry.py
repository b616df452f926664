"""The scan-pattern registry: named trajectory factories (a :class:`twin.core.registry.Registry`).

A pattern is a factory ``(*, radius_um, curves, fs_hz, **params) -> Trajectory``: the scan
radius (µm; half the side for a raster), the number of curves or lines N (the image's
resolution, pitch ``2 r / (N - 1)``), the controller rate (Hz) at which the set-points are
sampled, and its own keyword parameters with their defaults. Register it with
:func:`register_pattern` (in a module that ``--plugin MODULE`` imports), or publish it as an
entry point of the group ``afm_twin.patterns`` in your package's metadata::

    [project.entry-points."afm_twin.patterns"]
    my_spiral = "my_package.patterns:my_spiral"

Then ``run_scan`` and ``scenarios/imaging.py --mode NAME`` accept the name, and
``--set pattern.NAME=value`` sets the factory's own parameters. CAV, CLV and raster (the
paper's), Lissajous, cycloid and rosette (the later literature, :mod:`twin.scan.lissajous`,
:mod:`twin.scan.cycloid`, :mod:`twin.scan.rosette`) are registered here the same way
(:data:`BUILTIN`). A factory builds its :class:`Trajectory`
with :func:`twin.scan.patterns.make_trajectory` at :func:`twin.scan.patterns.sample_times`.
"""

from __future__ import annotations

import inspect
import math
from dataclasses import dataclass
from typing import Callable

from twin.core.errors import ConfigError, require, require_choice, require_finite_positive
from twin.core.registry import Registry, first_doc_line
from twin.scan import patterns as laws
from twin.scan.cycloid import DEFAULT_LINES, cycloid as cycloid_law
from twin.scan.lissajous import DEFAULT_PHASE_RAD, lissajous as lissajous_law
from twin.scan.patterns import Trajectory
from twin.scan.rosette import rosette as rosette_law

#: entry-point group searched for patterns of installed packages
ENTRY_POINT_GROUP = "afm_twin.patterns"
#: keyword arguments every factory receives
COMMON_ARGS = ("radius_um", "curves", "fs_hz")
#: shapings a pattern may ask for when ``imaging.shaping = "auto"`` (closed loop)
AUTO_SHAPINGS = ("none", "phase+amplitude", "inversion")


@dataclass(frozen=True)
class Pattern:
    """A registered scan pattern.

    Attributes
    ----------
    name : str
        The name ``--mode`` takes.
    factory : callable
        ``(*, radius_um, curves, fs_hz, **params) -> Trajectory``.
    params : dict
        The factory's own keyword parameters and their defaults (``inspect.Parameter.empty``
        for required ones), read from its signature.
    accepts_any : bool
        The factory takes ``**kwargs`` (any parameter name is passed on).
    auto_shaping : str
        What ``imaging.shaping = "auto"`` uses in closed loop: ``"phase+amplitude"`` for a
        constant scan frequency (CAV), ``"inversion"`` (CLV), ``"none"`` (raster, and the
        default for a new pattern; any pattern can be run with ``imaging.shaping =
        "inversion"``).
    description : str
        First line of the factory's docstring.
    """

    name: str
    factory: Callable[..., Trajectory]
    params: dict
    accepts_any: bool
    auto_shaping: str
    description: str

    def check_params(self, params: dict) -> None:
        """Raise :class:`ConfigError` for parameters the factory does not take, or required ones missing.

        Parameters
        ----------
        params : dict
            The pattern's own keyword parameters (name -> value), without the common three.
        """
        unknown = sorted(k for k in params if k not in self.params) if not self.accepts_any else []
        if unknown:
            known = ", ".join(sorted(self.params)) or "none"
            raise ConfigError(
                f"pattern {self.name!r} has no parameter {', '.join(unknown)} "
                f"(--set pattern.NAME=value); its parameters: {known}"
            )
        missing = sorted(k for k, v in self.params.items() if v is inspect.Parameter.empty and k not in params)
        if missing:
            raise ConfigError(f"pattern {self.name!r} needs {', '.join(f'pattern.{k}' for k in missing)}")

    def make(self, *, radius_um: float, curves: int, fs_hz: float, **params) -> Trajectory:
        """The trajectory (parameters checked first; the factory checks their values).

        Parameters
        ----------
        radius_um : float
            Scan radius (µm; half the side for a raster).
        curves : int
            Number of curves or lines.
        fs_hz : float
            Sampling rate of the set-points (Hz).
        **params
            The pattern's own parameters.

        Returns
        -------
        Trajectory
        """
        self.check_params(params)
        traj = self.factory(radius_um=radius_um, curves=curves, fs_hz=fs_hz, **params)
        if not isinstance(traj, Trajectory):
            raise ConfigError(
                f"pattern {self.name!r} returned {type(traj).__name__}, not a twin.scan.Trajectory "
                f"(build it with twin.scan.make_trajectory)"
            )
        return traj


def register_pattern(
    name: str, factory: Callable[..., Trajectory], *, auto_shaping: str = "none", replace: bool = False
) -> Pattern:
    """Register a scan pattern under ``name`` (in :data:`PATTERNS`).

    Parameters
    ----------
    name : str
        Lower-case identifier (letters, digits, ``_``, ``-``), e.g. ``"lissajous"``.
    factory : callable
        ``(*, radius_um, curves, fs_hz, **params) -> Trajectory``; its keyword parameters
        beyond the common three, with their defaults, are the pattern's parameters.
    auto_shaping : {"none", "phase+amplitude", "inversion"}
        Input shaping that ``imaging.shaping = "auto"`` picks for this pattern in closed loop.
    replace : bool
        Allow replacing a registered pattern of the same name.

    Returns
    -------
    Pattern
        The registered entry.
    """
    PATTERNS.check_free(name, factory, replace=replace)
    require_choice("auto_shaping", auto_shaping, AUTO_SHAPINGS)
    try:
        sig = inspect.signature(factory)
    except (TypeError, ValueError):
        raise ConfigError(f"pattern {name!r}: the factory must be a callable with a signature") from None
    ps = sig.parameters
    missing = [a for a in COMMON_ARGS if a not in ps and not any(p.kind is p.VAR_KEYWORD for p in ps.values())]
    require(
        not missing,
        f"pattern {name!r}: the factory must take the keyword arguments "
        f"{', '.join(COMMON_ARGS)} (missing {', '.join(missing)})",
    )
    own = {
        k: p.default
        for k, p in ps.items()
        if k not in COMMON_ARGS and p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD)
    }
    entry = Pattern(
        name, factory, own, any(p.kind is p.VAR_KEYWORD for p in ps.values()), auto_shaping, first_doc_line(factory)
    )
    return PATTERNS.register(name, entry, replace=replace)


def _register_entry_point(ep, factory) -> None:
    """Register the factory of an entry point of :data:`ENTRY_POINT_GROUP` under the entry point's name.

    Parameters
    ----------
    ep : importlib.metadata.EntryPoint
        The entry point.
    factory : callable
        The object it names: a pattern factory.
    """
    register_pattern(ep.name, factory)


#: the registry of scan patterns: built-in, ``--plugin`` modules', and entry points' (on first need)
PATTERNS: Registry[Pattern] = Registry(
    "scan pattern", ENTRY_POINT_GROUP, _register_entry_point, "twin.scan.register_pattern"
)


def unregister_pattern(name: str) -> None:
    """Remove a registered pattern (the built-in ones cannot be removed).

    Parameters
    ----------
    name : str
        The registered name.
    """
    PATTERNS.unregister(name)


def get_pattern(name: str) -> Pattern:
    """The registered pattern ``name`` (entry points are looked up on first use).

    Parameters
    ----------
    name : str
        A registered name (:func:`pattern_names`).

    Returns
    -------
    Pattern
    """
    return PATTERNS.get(name)


def pattern_names() -> list[str]:
    """Names of all registered patterns (built-in, ``--plugin`` modules, entry points), sorted."""
    return PATTERNS.names()


def make_pattern(name: str, *, radius_um: float, curves: int, fs_hz: float, **params) -> Trajectory:
    """The trajectory of the registered pattern ``name`` (see :meth:`Pattern.make`).

    Parameters
    ----------
    name : str
        A registered name.
    radius_um : float
        Scan radius (µm; half the side for a raster).
    curves : int
        Number of curves or lines.
    fs_hz : float
        Sampling rate of the set-points (Hz).
    **params
        The pattern's own parameters.

    Returns
    -------
    Trajectory
    """
    return get_pattern(name).make(radius_um=radius_um, curves=curves, fs_hz=fs_hz, **params)


# -- the built-in patterns, registered in the same registry ---------------------------------
def cav(*, radius_um: float, curves: int, fs_hz: float, freq_hz: float) -> Trajectory:
    """Constant-angular-velocity spiral at ``freq_hz`` revolutions per second (paper eqs. 1-8).

    Parameters
    ----------
    radius_um : float
        End radius of the spiral; half the side for a raster (µm).
    curves : int
        Number of curves (spiral) or lines (raster), >= 2.
    fs_hz : float
        Sampling (controller) rate of the set-points (Hz).
    freq_hz : float
        Revolutions per second (Hz).
    """
    return laws.cav_spiral(
        radius_um, curves, 2 * math.pi * require_finite_positive("pattern.freq_hz", freq_hz, "Hz"), fs_hz
    )


def clv(
    *, radius_um: float, curves: int, fs_hz: float, v_mm_s: float, min_first_revolution_samples: float = 1.0
) -> Trajectory:
    """Constant-linear-velocity spiral at ``v_mm_s``, played from the outside in (eqs. 11-19).

    The paper's 1.13 mm/s CLV at 20 kHz leaves 1.3 samples in the innermost revolution
    (played last); the loop cannot follow it anyway (that is Fig. 15 (i)'s hole), so imaging
    accepts one sample per revolution there instead of :func:`twin.scan.patterns.clv_spiral`'s two.

    Parameters
    ----------
    radius_um : float
        End radius of the spiral; half the side for a raster (µm).
    curves : int
        Number of curves (spiral) or lines (raster), >= 2.
    fs_hz : float
        Sampling (controller) rate of the set-points (Hz).
    v_mm_s : float
        Linear speed (mm/s).
    min_first_revolution_samples : float
        Fewest samples allowed in the innermost revolution.
    """
    return laws.clv_spiral(
        radius_um,
        curves,
        require_finite_positive("pattern.v_mm_s", v_mm_s, "mm/s") * 1e3,
        fs_hz,
        reverse=True,
        min_first_revolution_samples=min_first_revolution_samples,
    )


def raster(*, radius_um: float, curves: int, fs_hz: float, freq_hz: float) -> Trajectory:
    """Raster of ``curves`` lines over the square of side 2 ``radius_um`` at ``freq_hz`` lines per second.

    Parameters
    ----------
    radius_um : float
        End radius of the spiral; half the side for a raster (µm).
    curves : int
        Number of curves (spiral) or lines (raster), >= 2.
    fs_hz : float
        Sampling (controller) rate of the set-points (Hz).
    freq_hz : float
        Line rate (Hz).
    """
    return laws.raster(2 * radius_um, curves, require_finite_positive("pattern.freq_hz", freq_hz, "Hz"), fs_hz)


#: frame time of the later patterns when none is given (s): a choice, near the paper's
#: default CAV frame (30 Hz, 512 curves, r = 6 µm: 8.5 s)
DEFAULT_FRAME_TIME_S = 10.0


def lissajous(
    *,
    radius_um: float,
    curves: int,
    fs_hz: float,
    frame_time_s: float = DEFAULT_FRAME_TIME_S,
    phase_rad: float = DEFAULT_PHASE_RAD,
    lead_in_s: float = 0.0,
) -> Trajectory:
    """Lissajous figure over the square of half-side ``radius_um``, repeating every ``frame_time_s`` (Tuma 2012; Bazaei 2012).

    Parameters
    ----------
    radius_um : float
        Amplitude A = half the side of the square (µm).
    curves : int
        Image lines N over the side; f_x = n / T, f_y = (n − 1) / T with n the smallest even
        integer >= π (N − 1) / (2 √2).
    fs_hz : float
        Sampling (controller) rate (Hz), >= 8 f_x.
    frame_time_s : float
        Frame time T (s): the figure's repeat period.
    phase_rad : float
        Relative phase of y (rad).
    lead_in_s : float
        Lead-in before the frame (s): the figure with its amplitude rising from 0.
    """
    return lissajous_law(radius_um, curves, frame_time_s, fs_hz, phase_rad=phase_rad, lead_in_s=lead_in_s)


def cycloid(
    *,
    radius_um: float,
    curves: int,
    fs_hz: float,
    frame_time_s: float = DEFAULT_FRAME_TIME_S,
    lines: int = DEFAULT_LINES,
    lead_in_s: float = 0.0,
) -> Trajectory:
    """Cycloid over the square of half-side ``radius_um``: a circle moving along x in line pairs (Yong 2010).

    Parameters
    ----------
    radius_um : float
        Half the side of the square (µm).
    curves : int
        Image lines N over the side: the centre advances 2 radius / (N − 1) per revolution.
    fs_hz : float
        Sampling (controller) rate (Hz), >= 8 f_c.
    frame_time_s : float
        Frame time T (s).
    lines : int
        Lines of circles (even), circle radius = radius_um / lines.
    lead_in_s : float
        Lead-in before the frame (s): the circle's radius rising from 0.
    """
    return cycloid_law(radius_um, curves, frame_time_s, fs_hz, lines=lines, lead_in_s=lead_in_s)


def rosette(
    *, radius_um: float, curves: int, fs_hz: float, frame_time_s: float = DEFAULT_FRAME_TIME_S, lead_in_s: float = 0.0
) -> Trajectory:
    """Rosette over the disc of radius ``radius_um``: two counter-rotating circles (Nikooienejad 2019).

    Parameters
    ----------
    radius_um : float
        Radius of the disc (µm).
    curves : int
        Image lines N over the diameter; f_1 + f_2 = M / T with M the smallest odd integer
        >= π (N − 1), f_1 − f_2 = 1 / T.
    fs_hz : float
        Sampling (controller) rate (Hz), >= 8 f_1.
    frame_time_s : float
        Frame time T (s): the figure's repeat period.
    lead_in_s : float
        Lead-in before the frame (s): the figure with its radius rising from 0.
    """
    return rosette_law(radius_um, curves, frame_time_s, fs_hz, lead_in_s=lead_in_s)


#: the patterns of the paper (Sec. II) and of the later literature, registered like any other.
#: Closed-loop auto shaping: phase + amplitude for CAV's one frequency, the closed loop's
#: inverse for the others that it can follow (CLV, Lissajous, cycloid, rosette), none for
#: the raster, whose triangle's corners an inverse turns into voltage spikes.
BUILTIN = {
    "cav": register_pattern("cav", cav, auto_shaping="phase+amplitude"),
    "clv": register_pattern("clv", clv, auto_shaping="inversion"),
    "raster": register_pattern("raster", raster),
    "lissajous": register_pattern("lissajous", lissajous, auto_shaping="inversion"),
    "cycloid": register_pattern("cycloid", cycloid, auto_shaping="inversion"),
    "rosette": register_pattern("rosette", rosette, auto_shaping="inversion"),
}
PATTERNS.mark_builtin(BUILTIN)

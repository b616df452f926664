"""The per-axis control structure of the paper's Fig. 10 and its configuration.

Per axis, with r the (possibly shaped) reference and y the position sensor (µm)::

    u = I(s) (r - y) + K_PPF(s) y          mode "closed": inner PPF loop (positive
                                            feedback), outer integral tracking loop
    u = r / G(0)                            mode "open": feed-forward only (the charge
                                            drive makes this usable, paper Fig. 17)

The damped plant seen by the integrator is T_d = G / (1 - K_PPF G); the closed loop is
T = I T_d / (1 + I T_d).

Defaults: the paper lost every controller coefficient, so the defaults below are **this
project's design** (``python -m scenarios.controller_design``: :func:`controllers.design.design`
on the reference models at 20 kHz, rounded). ``tests/test_ppf_design.py`` checks that they
still agree with what the design routine gives. In scenario scripts change them with
``--set controller.x.integrator.ki_per_s=1500`` etc.
"""

from __future__ import annotations

from dataclasses import dataclass

from twin.core.config import param, section
from twin.core.errors import require

from .integral import METHODS, IntegratorConfig
from .ppf import PPFConfig

MODES = ("closed", "open")


@dataclass
class AxisLoopConfig:
    """PPF + integrator of one axis (default: x of this project's design).

    Attributes
    ----------
    ppf : PPFConfig
        The inner PPF damping filter K_PPF (positive feedback of the sensor, mode "closed").
    integrator : IntegratorConfig
        The outer integral tracking controller I(s) = K_I / s (mode "closed").
    feedforward_v_per_um : float
        Feed-forward gain 1 / G(0) (V/µm), used in mode "open" only.
    """

    ppf: PPFConfig = section(PPFConfig)
    integrator: IntegratorConfig = section(IntegratorConfig)
    feedforward_v_per_um: float = param(
        1.0, "V/µm", "1/G(0): the paper normalises the DC gain to 0 dB (used in mode 'open' only)", "sure"
    )

    def validate(self, name: str) -> None:
        """Check the PPF, the integrator and the feed-forward gain (raises :class:`ConfigError`).

        Parameters
        ----------
        name : str
            How the error messages name this axis (e.g. ``"controller.x"``).
        """
        self.ppf.validate(f"{name}.ppf")
        self.integrator.validate(f"{name}.integrator")
        require(
            abs(self.feedforward_v_per_um) < 1e6,
            f"{name}.feedforward_v_per_um must be a finite gain (|.| < 1e6 V/µm), got {self.feedforward_v_per_um}",
        )


@dataclass
class YPPFConfig(PPFConfig):
    """The y axis' PPF filter: :class:`controllers.ppf.PPFConfig` with its own design and provenance.

    Attributes
    ----------
    gamma : float
        Filter gain Gamma (V/µm·(rad/s)^2).
    omega_f_rad_s : float
        Filter frequency omega_f (rad/s), > 0.
    zeta_f : float
        Filter damping ratio zeta_f (dimensionless), in (0, 10).
    """

    gamma: float = param(
        1.038e7,
        "V/µm·(rad/s)^2",
        "this project's design (controllers.design on the y axis' reference model at 20 kHz); the paper lost it",
        "choice",
    )
    omega_f_rad_s: float = param(
        4550.0,
        "rad/s",
        "this project's design (controllers.design on the y axis' reference model); the paper lost it",
        "choice",
    )
    zeta_f: float = param(
        0.627,
        "1",
        "this project's design (controllers.design on the y axis' reference model); the paper lost it",
        "choice",
    )


@dataclass
class YIntegratorConfig(IntegratorConfig):
    """The y axis' integrator: :class:`controllers.integral.IntegratorConfig` with its own design.

    Attributes
    ----------
    ki_per_s : float
        Integral gain K_I (V/(µm·s)), >= 0 (0 switches the integrator off).
    """

    ki_per_s: float = param(
        810.0,
        "V/(µm·s)",
        "this project's design (controllers.design: highest bandwidth with GM >= 6 dB, PM >= 45 deg on the "
        "PPF-damped reference model of the y axis at 20 kHz); the paper lost it",
        "choice",
    )


@dataclass
class YAxisLoopConfig(AxisLoopConfig):
    """PPF + integrator of the y axis (this project's design for y).

    Attributes
    ----------
    ppf : YPPFConfig
        The inner PPF damping filter of y.
    integrator : YIntegratorConfig
        The outer integral tracking controller of y.
    feedforward_v_per_um : float
        Feed-forward gain 1 / G(0) (V/µm), used in mode "open" only.
    """

    ppf: YPPFConfig = section(YPPFConfig)
    integrator: YIntegratorConfig = section(YIntegratorConfig)


@dataclass
class LoopConfig:
    """Both axes' controllers and the run mode.

    Attributes
    ----------
    mode : {"closed", "open"}
        ``"closed"``: PPF + integral loop (paper Fig. 10); ``"open"``: feed-forward only.
    integrator_method : {"backward", "tustin"}
        Discretisation of K_I / s (``"backward"``: u_k uses e_k).
    x, y : AxisLoopConfig
        Controller of each axis (defaults: this project's design for that axis).
    """

    mode: str = param(
        "closed", "-", "'closed' = PPF + integral loop (paper Fig. 10), 'open' = feed-forward only", "choice"
    )
    integrator_method: str = param(
        "backward", "-", "discretisation of K_I/s: 'backward' (u_k uses e_k) or 'tustin'", "choice"
    )
    x: AxisLoopConfig = section(AxisLoopConfig)
    y: YAxisLoopConfig = section(YAxisLoopConfig)

    def validate(self) -> "LoopConfig":
        """Check the mode, the integrator method and both axes; returns ``self`` (raises :class:`ConfigError`)."""
        require(self.mode in MODES, f"controller.mode must be one of {MODES}, got {self.mode!r}")
        require(
            self.integrator_method in METHODS,
            f"controller.integrator_method must be one of {METHODS}, got {self.integrator_method!r}",
        )
        self.x.validate("controller.x")
        self.y.validate("controller.y")
        return self

    def axis(self, name: str) -> AxisLoopConfig:
        """The controller of one axis.

        Parameters
        ----------
        name : str
            ``"x"`` or ``"y"`` (anything else raises :class:`ConfigError`).
        """
        require(name in ("x", "y"), f"axis must be 'x' or 'y', got {name!r}")
        return getattr(self, name)


@dataclass
class ControllerSection:
    """Wrapper so scenario overrides read ``controller.<...>`` (see :meth:`twin.app.scenario.Run.config_for`).

    Attributes
    ----------
    controller : LoopConfig
        Both axes' controllers and the run mode.
    """

    controller: LoopConfig = section(LoopConfig)

    def validate(self) -> "ControllerSection":
        """Check the wrapped :class:`LoopConfig`; returns ``self``."""
        self.controller.validate()
        return self

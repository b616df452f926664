"""Input shaping of a CAV spiral from the closed-loop frequency response, eqs. (9)–(10).

A CAV spiral is two sinusoids at one frequency ω with a slowly growing amplitude r(t).
Through a closed loop T(jω) = |T| e^{jφ} the x output of ``r cos(θ + α)`` is, in steady
state, ``|T| r cos(θ + α + φ)``.

**Sign convention.** ``α = −angle(T(jω))`` (radians), so a lagging loop (φ < 0) gets a
*lead* α > 0 and the output lines up with the desired ``r cos θ``, ``r sin θ``:

    X_s = r cos(θ + α_x),   Y_s = r sin(θ + α_y)                      (paper eqs. 9–10)

Methods (``method=``):

* ``"phase"`` — the paper: phase constants only. The output radius is still |T| r.
* ``"phase+amplitude"`` — also divide by |T(jω)| per axis: ``X_s = r / |T_x| cos(θ + α_x)``.
* ``"envelope"`` — phase + amplitude + the first-order envelope term: for an input
  ``a(t) e^{jωt}`` the output is ``(T a + T' ȧ) e^{jωt} + …`` (T' = dT/ds at jω), so the input
  envelope ``a = (r − (T'/T) ṙ) / T`` reproduces a linearly growing radius exactly once the
  transient has died. Its real part advances the envelope by the group delay. It needs T as a
  system or callable (not a bare complex number) to get T'.

T may be given per axis as a complex number, a python-control SISO system (continuous:
evaluated at s = jω; discrete: at z = e^{jωdt}), a ``FrequencyResponseData`` that contains ω
(or is ``smooth``), or a callable ``omega_rad_s -> complex``.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field

import numpy as np

from twin.core.errors import ConfigError, require, require_choice
from twin.scan.patterns import Trajectory


@dataclass(frozen=True, eq=False)
class ShapedInput:
    """Commanded references (µm) that make the loop's output follow ``desired``.

    Attributes
    ----------
    t_s : ndarray
        Sample times (s), same as ``desired.t_s``.
    x_um, y_um : ndarray
        References to feed the closed loop (µm).
    desired : Trajectory
        The trajectory the output should follow.
    method : str
        How the references were computed.
    info : dict
        Scalars describing the shaping (α in rad, gains, zero locations, …).
    """

    t_s: np.ndarray
    x_um: np.ndarray
    y_um: np.ndarray
    desired: Trajectory
    method: str
    info: dict = field(default_factory=dict)

    @property
    def xy_um(self) -> np.ndarray:
        """The references as one (n, 2) array ``[x_um, y_um]`` (µm)."""
        return np.column_stack([self.x_um, self.y_um])

    def __len__(self) -> int:
        return int(self.t_s.shape[0])


def frequency_response_at(T, omega_rad_s: float) -> complex:
    """T(jω) of a complex number, python-control SISO system, FRD or callable.

    Parameters
    ----------
    T : complex, python-control SISO system, FrequencyResponseData or callable
        Closed-loop response of one axis (see the module docstring). A number is returned as it is; a
        continuous system is evaluated at s = jω, a discrete one at z = e^{jω dt}, a callable as
        ``T(omega_rad_s)``.
    omega_rad_s : float
        Angular frequency ω (rad/s).

    Returns
    -------
    complex
        T(jω), checked finite and non-zero (:class:`ConfigError` otherwise).
    """
    w = float(omega_rad_s)
    if isinstance(T, numbers.Complex) and not isinstance(T, bool):
        val = complex(T)
    else:
        import control

        if isinstance(T, control.LTI):
            require(
                T.ninputs == 1 and T.noutputs == 1,
                f"closed-loop response must be SISO per axis, got {T.noutputs}x{T.ninputs}",
            )
            try:
                if isinstance(T, control.FrequencyResponseData):
                    val = complex(np.asarray(T.eval(w)).ravel()[0])
                else:
                    val = complex(np.asarray(control.frequency_response(T, [w]).complex).ravel()[0])
            except (ValueError, TypeError) as exc:
                raise ConfigError(f"cannot evaluate the closed-loop response at {w:g} rad/s: {exc}") from None
        else:
            require(
                callable(T),
                f"closed-loop response must be a complex number, python-control system or callable, got {type(T).__name__}",
            )
            val = complex(T(w))
    require(
        math.isfinite(val.real) and math.isfinite(val.imag) and val != 0,
        f"closed-loop response at {w:g} rad/s must be finite and non-zero, got {val}",
    )
    return val


def log_derivative_at(T, omega_rad_s: float, rel_step: float = 1e-5) -> complex:
    """d ln T / ds at s = jω (s), by a central difference in ω (d/ds = −j d/dω).

    With T = |T| e^{jφ}: d ln T / ds = dφ/dω − j d ln|T| / dω, so the real part is minus the
    group delay τ_g = −dφ/dω.

    Parameters
    ----------
    T : python-control SISO system, FrequencyResponseData or callable
        Closed-loop response of one axis (not a bare complex number: it has no derivative).
    omega_rad_s : float
        Angular frequency ω (rad/s).
    rel_step : float
        Step of the central difference relative to ω (dimensionless; at least 1e-9 rad/s).
    """
    if isinstance(T, numbers.Complex):
        raise ConfigError("method 'envelope' needs the closed-loop response as a system or callable, not a number")
    w = float(omega_rad_s)
    h = max(abs(w) * rel_step, 1e-9)
    tp, tm, t0 = frequency_response_at(T, w + h), frequency_response_at(T, w - h), frequency_response_at(T, w)
    dT_dw = (tp - tm) / (2 * h)
    return complex(-1j * dT_dw / t0)


def phase_angles(T_x, T_y, omega_rad_s: float) -> tuple[float, float]:
    """Phase constants α_x, α_y = −angle(T(jω)) of eqs. (9)–(10) (rad).

    Parameters
    ----------
    T_x, T_y : complex, python-control SISO system, FrequencyResponseData or callable
        Closed-loop response of one axis (see the module docstring).
    omega_rad_s : float
        Scan frequency ω (rad/s).
    """
    return (
        -float(np.angle(frequency_response_at(T_x, omega_rad_s))),
        -float(np.angle(frequency_response_at(T_y, omega_rad_s))),
    )


_METHODS = ("phase", "phase+amplitude", "envelope")


def shape_cav(traj: Trajectory, T_x, T_y=None, method: str = "phase+amplitude") -> ShapedInput:
    """Shaped x/y references for a CAV spiral through closed loops T_x, T_y.

    Parameters
    ----------
    traj : Trajectory
        A CAV spiral (``mode == "cav"``).
    T_x, T_y : complex, python-control SISO system, FrequencyResponseData or callable
        Closed-loop response per axis (see the module docstring); ``T_y`` defaults to ``T_x``.
    method : {"phase", "phase+amplitude", "envelope"}
        ``"phase"`` is the paper's eqs. (9)–(10); the others also correct the amplitude
        (and the envelope lag).

    Returns
    -------
    ShapedInput
        ``info`` holds ``alpha_x_rad``, ``alpha_y_rad`` (α = −angle T), ``gain_x``,
        ``gain_y`` (|T|) and the scan frequency.
    """
    require_choice("method", method, _METHODS)
    if traj.mode != "cav" or traj.omega_rad_s is None:
        raise ConfigError(f"shape_cav needs a CAV spiral (single scan frequency), got mode {traj.mode!r}")
    T_y = T_x if T_y is None else T_y
    w = traj.omega_rad_s
    tx, ty = frequency_response_at(T_x, w), frequency_response_at(T_y, w)
    ax, ay = -float(np.angle(tx)), -float(np.angle(ty))
    info = {
        "omega_rad_s": w,
        "f_hz": w / (2 * math.pi),
        "alpha_x_rad": ax,
        "alpha_y_rad": ay,
        "alpha_x_deg": math.degrees(ax),
        "alpha_y_deg": math.degrees(ay),
        "gain_x": abs(tx),
        "gain_y": abs(ty),
    }
    r, th = traj.r_um, traj.theta_rad
    if method == "phase":
        x = r * np.cos(th + ax)
        y = r * np.sin(th + ay)
    elif method == "phase+amplitude":
        x = r / abs(tx) * np.cos(th + ax)
        y = r / abs(ty) * np.sin(th + ay)
    else:
        # envelope: a = (r - (T'/T) rdot) / T, then X = Re(a_x e^{jθ}), Y = Im(a_y e^{jθ})
        rdot = np.where(traj.t_s < traj.t_total_s, traj.pitch_um * w / (2 * math.pi), 0.0)
        lx, ly = log_derivative_at(T_x, w), log_derivative_at(T_y, w)
        e = np.exp(1j * th)
        x = np.real((r - lx * rdot) / tx * e)
        y = np.imag((r - ly * rdot) / ty * e)
        info.update({"group_delay_x_s": -lx.real, "group_delay_y_s": -ly.real})
    return ShapedInput(traj.t_s, x, y, traj, method, info)

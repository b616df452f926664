"""Your own scan pattern: a spiral from CAV to CLV
===============================================

Example: your own scan pattern — a spiral that switches from constant angular to constant
linear velocity (CAV inside, CLV outside).

A CAV spiral's linear speed grows with the radius (v = ω r), so its outer curves set the
speed the stage must follow; a CLV spiral's angular velocity grows without bound towards the
centre. A hybrid keeps ω constant until the speed reaches ``v_max_mm_s`` at
r_c = v_max / ω and keeps that speed outside (a scheme of the spiral-scanning literature,
e.g. Ziegler et al., "Ideal scan path for high-speed atomic force microscopy", IEEE/ASME
Trans. Mechatronics 22(1), 2017). With the Archimedean law r = P θ / 2π (P the pitch)::

    θ(t) = ω t                                    for t <= t_c = θ_c / ω,  θ_c = 2π r_c / P
    θ(t) = sqrt(θ_c² + 4π v (t - t_c) / P)        after (r dθ/dt = v)
    t_total = t_c + (θ_end² - θ_c²) P / (4π v),   θ_end = 2π r_end / P

A pattern is a factory ``(*, radius_um, curves, fs_hz, **params) -> twin.scan.Trajectory``
registered with :func:`twin.scan.register_pattern`. This one takes ``freq_hz`` (the inner
CAV's revolutions per second; the imaging scenario passes ``--freq-hz`` / ``imaging.freq_hz``)
and ``v_max_mm_s`` (``--set pattern.v_max_mm_s=...``). Use it with any imaging option::

    python examples/custom_pattern.py --quick
    afm-twin imaging --plugin examples/custom_pattern.py --mode cav-clv --freq-hz 30 --set pattern.v_max_mm_s=0.6
"""

from __future__ import annotations

import math
import sys

import numpy as np

from twin.core.errors import ConfigError, require_finite_positive  # noqa: E402
from twin.scan import Trajectory, make_trajectory, register_pattern, sample_times  # noqa: E402

#: fewest samples per revolution of the outermost curve (as the built-in patterns)
MIN_SAMPLES_PER_REVOLUTION = 8


def scan_time_s(radius_um: float, pitch_um: float, omega_rad_s: float, v_um_s: float) -> float:
    """Closed-form duration of the hybrid spiral (s)."""
    r_c = min(v_um_s / omega_rad_s, radius_um)
    theta_c, theta_end = 2 * math.pi * r_c / pitch_um, 2 * math.pi * radius_um / pitch_um
    return theta_c / omega_rad_s + (theta_end**2 - theta_c**2) * pitch_um / (4 * math.pi * v_um_s)


def cav_clv(*, radius_um: float, curves: int, fs_hz: float, freq_hz: float, v_max_mm_s: float = 1.13) -> Trajectory:
    """CAV spiral at ``freq_hz`` inside, CLV at ``v_max_mm_s`` outside (default: the paper's fastest CLV)."""
    r_end = require_finite_positive("radius_um", radius_um, "µm")
    omega = 2 * math.pi * require_finite_positive("pattern.freq_hz", freq_hz, "Hz")
    v = require_finite_positive("pattern.v_max_mm_s", v_max_mm_s, "mm/s") * 1e3  # µm/s
    if not (isinstance(curves, int) and curves >= 2):
        raise ConfigError(f"curves must be an integer >= 2, got {curves!r}")
    pitch = 2 * r_end / (curves - 1)
    outer_rev_s = 2 * math.pi * r_end / max(v, omega * r_end) if v < omega * r_end else 2 * math.pi / omega
    if outer_rev_s * fs_hz < MIN_SAMPLES_PER_REVOLUTION:
        raise ConfigError(
            f"the outer revolution lasts {outer_rev_s * 1e3:.3g} ms: {outer_rev_s * fs_hz:.1f} samples "
            f"at {fs_hz:g} Hz, fewer than {MIN_SAMPLES_PER_REVOLUTION}; lower pattern.v_max_mm_s or "
            f"raise physics.fs_hz"
        )
    r_c = min(v / omega, r_end)
    theta_c = 2 * math.pi * r_c / pitch
    t_c = theta_c / omega
    t_total = scan_time_s(r_end, pitch, omega, v)
    t_s, tau = sample_times(t_total, fs_hz)
    theta = np.where(
        tau <= t_c, omega * tau, np.sqrt(theta_c**2 + 4 * math.pi * v * np.maximum(tau - t_c, 0.0) / pitch)
    )
    r = pitch * theta / (2 * math.pi)
    return make_trajectory(
        "cav-clv",
        t_s,
        r * np.cos(theta),
        r * np.sin(theta),
        pitch_um=pitch,
        t_total_s=t_total,
        curves=curves,
        radius_um=r_end,
        fs_hz=fs_hz,
        r_um=r,
        theta_rad=theta,
        omega_rad_s=omega,
        v_um_s=v,
        f_hz=omega / (2 * math.pi),
        r_switch_um=r_c,
    )


# registered like the built-in patterns: a varying scan frequency is shaped by inverting the closed loop (as CLV)
register_pattern("cav-clv", cav_clv, auto_shaping="inversion")


def main(argv=None) -> int:
    from twin.app.cli import main as afm_twin

    return afm_twin(["imaging", "--mode", "cav-clv", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    raise SystemExit(main())

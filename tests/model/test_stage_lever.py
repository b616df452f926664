"""Cantilever and contact, measured in simulation."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from twin.core.parameters import StageConfig
from twin.model.samples import height_under_tip_nm
from twin.model.stage import Stage


@pytest.fixture(scope="module")
def free_lever():
    """Full stage with contact disabled: the lever is free."""
    st = Stage(StageConfig(), scene="lever")
    st.model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    return st


def _run_lever(stage, force_nn, n_steps, q0_um=0.0):
    m, d = stage.model, stage.data
    mujoco.mj_resetData(m, d)
    d.qpos[stage.lever_qadr] = q0_um
    d.ctrl[stage.lever_act] = force_nn
    q = np.empty(n_steps)
    for i in range(n_steps):
        mujoco.mj_step(m, d)
        q[i] = d.qpos[stage.lever_qadr]
    return q


def test_lever_static_stiffness_is_0p2_n_per_m(free_lever):
    """Apply 2 nN and let it settle: k = F / deflection."""
    st = free_lever
    f_nn = 2.0
    # settle with a critically damped start: begin at the expected static deflection's
    # neighbourhood is cheating, so start at 0 and wait ~40 ring-down time constants
    tau_steps = int(1 / (st.config.lever.zeta * 2 * np.pi * st.config.lever.f0_hz) / 1e-6)
    q = _run_lever(st, f_nn, 40 * tau_steps)
    k_n_per_m = (f_nn * 1e-9) / (q[-1] * 1e-6)
    assert abs(k_n_per_m / 0.2 - 1) < 0.02, k_n_per_m


def test_lever_free_resonance_is_13khz(free_lever):
    st = free_lever
    q = _run_lever(st, 0.0, 4000, q0_um=0.01)  # 4 ms ring-down from 10 nm
    # frequency from zero crossings (linear interpolation), dt = 1 µs
    s = np.sign(q)
    idx = np.nonzero(s[:-1] * s[1:] < 0)[0]
    tz = idx + q[idx] / (q[idx] - q[idx + 1])
    period_us = 2 * np.mean(np.diff(tz))
    f_damped = 1e6 / period_us
    # damped frequency of a zeta = 0.01 mode is 0.99995 f0
    assert abs(f_damped / 13_000.0 - 1) < 0.02, f_damped


def test_lever_damping_gives_light_ringdown(free_lever):
    """Log decrement of the free ring-down gives the configured zeta (light damping)."""
    st = free_lever
    q = _run_lever(st, 0.0, 3000, q0_um=0.01)
    peaks = [i for i in range(1, len(q) - 1) if q[i] > q[i - 1] and q[i] >= q[i + 1]]
    n = len(peaks) - 1
    delta = np.log(q[peaks[0]] / q[peaks[-1]]) / n
    zeta = delta / np.sqrt(4 * np.pi**2 + delta**2)
    assert abs(zeta / st.config.lever.zeta - 1) < 0.1


def _rest_deflection(xy_um):
    st = Stage(StageConfig(), scene="lever")
    u = np.tile(st.static_voltage(xy_um), (60, 1))  # 3 ms at rest
    res = st.simulate_open_loop(u, start_xy_um=xy_um)
    return res.deflection_nm[-1], st


def test_step_height_under_parked_tip_is_20nm():
    on, st = _rest_deflection((0.0, 0.0))  # tip over the pillar centred at the origin
    off, _ = _rest_deflection((1.5, 0.0))  # tip over the floor between pillars
    assert abs(height_under_tip_nm(st.sample, 0.0, 0.0) - 20.0) < 1e-9
    assert abs(height_under_tip_nm(st.sample, 1.5, 0.0)) < 1e-9
    assert abs((on - off) - 20.0) < 0.2, (on, off)
    # constant height: over the floor the lever bends by the preload (minus the contact dent)
    assert abs(off - st.config.lever.preload_nm) < 0.5

"""The lever's second flexural mode (``lever.second_mode``): the two-body chain against the beam's
modes, in MuJoCo, through the lever passes."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from scipy.linalg import expm

from twin.core.config import apply_overrides
from twin.core.errors import ConfigError
from twin.core.parameters import StageConfig
from twin.model.lever_modes import BETA_L, F2_OVER_F1, K2_OVER_K1, tip_slope_ratio, two_mode_chain
from twin.model.stage import Stage
from twin.sim.lever import lever_pass, reduced_contact_stage
from twin.sim.lever.events import FLOOR, TOP, rest_states
from twin.sim.lever.quasistatic import equilibrium_table

CFG = apply_overrides(StageConfig(), {"lever.second_mode": True})
K, F0, ZETA = 200.0, 13.0, 0.01  # nN/µm, kHz: the default lever


def test_the_beam_constants():
    """Clamped-free Euler-Bernoulli beam: beta_n L roots of cos cosh = -1, f2/f1 = 6.267, k2/k1 = 39.27,
    tip slope per tip deflection 1.3765 and 4.7808."""
    for b in BETA_L:
        assert abs(math.cos(b) * math.cosh(b) + 1) < 1e-9
    assert F2_OVER_F1 == pytest.approx(6.2669, abs=1e-4) and K2_OVER_K1 == pytest.approx(39.274, abs=1e-3)
    assert tip_slope_ratio(BETA_L[0]) == pytest.approx(1.3765, abs=1e-4)
    assert tip_slope_ratio(BETA_L[1]) == pytest.approx(4.7808, abs=1e-4)


def test_the_chain_has_the_two_modes_and_the_static_stiffness():
    ch = two_mode_chain(K, 2 * math.pi * F0, ZETA, zeta2=0.02)
    w, z = ch.modes()
    assert w / (2 * math.pi) == pytest.approx([F0, F0 * F2_OVER_F1], rel=1e-4)
    assert z == pytest.approx([ZETA, 0.02], rel=1e-6)
    M, C, Kc = ch.matrices()
    # a static tip force F bends the chain by F / K at the tip, split as static_split
    q = np.linalg.solve(Kc, [1.0, 1.0])
    assert q.sum() == pytest.approx(1 / K, rel=1e-9) and q * K == pytest.approx(ch.static_split, rel=1e-9)
    # the optical lever reads a static load as the tip's deflection, and weighs the modes by their tip slopes
    assert ch.readout @ ch.static_split == pytest.approx(1.0, rel=1e-12)
    assert ch.modal_readout[1] / ch.modal_readout[0] == pytest.approx(4.7808 / 1.3765, rel=1e-4)
    # the tip's high-frequency mass is the two modal masses (m / 4 each) in parallel: half of one
    m1 = K * (1 + 1 / K2_OVER_K1) / (2 * math.pi * F0) ** 2
    assert ch.m_b == pytest.approx(m1 / 2, rel=1e-3)
    with pytest.raises(ConfigError, match="lever.f2_over_f1 must be in"):
        apply_overrides(StageConfig(), {"lever.f2_over_f1": 1.0})


def test_the_default_stage_has_one_lever_joint():
    st = Stage(StageConfig(), scene="lever")
    assert st.lever_chain is None and len(st.lever_qadrs) == 1 and st.model.sensor("deflection") is not None
    with pytest.raises(KeyError):
        st.model.joint("deflection2")
    two = Stage(CFG, scene="lever")
    assert len(two.lever_qadrs) == 2 and two.model.geom("tip").bodyid == two.model.body("lever_tip").id
    with pytest.raises(KeyError):  # q1 alone is not the deflection: no sensor claims it
        two.model.sensor("deflection")


def test_mujoco_steps_the_chain_as_the_linear_model_and_reads_a_static_load_as_the_tip():
    st = Stage(CFG, scene="lever")
    st.reset((1.0, 0.5))
    m, d = st.model, st.data
    m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    # a 4 nN push at the tip's site: 20 nm on the reading and on the tip (k = 0.2 N/m)
    d.ctrl[st.lever_act] = 4.0
    mujoco.mj_step(m, d, nstep=30000)
    assert st.deflection_nm() == pytest.approx(20.0, abs=1e-6)
    assert st.tip_deflection_um(d.qpos) * 1e3 == pytest.approx(20.0, abs=1e-6)
    # free ring-down from a kick of the tip's body: MuJoCo's 1 µs steps against the exact linear chain
    d.ctrl[st.lever_act] = 0.0
    st.set_tip_deflection(d, 0.0)
    d.qvel[st.lever_dadrs] = [0.0, 0.05]
    x = np.concatenate([d.qpos[st.lever_qadrs], d.qvel[st.lever_dadrs]])
    M, C, Kc = st.lever_chain.matrices()
    Mi = np.linalg.inv(M)
    E = expm(np.block([[np.zeros((2, 2)), np.eye(2)], [-Mi @ Kc, -Mi @ C]]) * m.opt.timestep)
    n = 20  # 1.6 periods of the second mode
    got, ref = np.empty((n, 2)), np.empty((n, 2))
    for i in range(n):
        mujoco.mj_step(m, d)
        x = E @ x
        got[i], ref[i] = d.qpos[st.lever_qadrs], x[:2]
    amp = np.max(np.abs(ref))
    assert np.max(np.abs(got - ref)) < 0.03 * amp  # the 81.5 kHz mode's phase error at 1 µs (0.9 % a period)
    # the second mode's frequency in MuJoCo's ring-down: 81.5 kHz designed, +0.9 % from the step
    n = 400
    r = np.empty(n)
    for i in range(n):
        mujoco.mj_step(m, d)
        r[i] = st.deflection_nm()
    r -= np.polyval(np.polyfit(np.arange(n), r, 3), np.arange(n))  # the slow first mode out
    spec = np.abs(np.fft.rfft(r * np.hanning(n), 1 << 16))
    f = np.fft.rfftfreq(1 << 16, 1e-6)
    band = (f > 50e3) & (f < 120e3)
    assert f[band][np.argmax(spec[band])] == pytest.approx(F0 * 1e3 * F2_OVER_F1, rel=0.015)


def test_in_contact_the_lever_rings_at_its_pinned_mode():
    """The tip held by the contact: the chain's base rings against both springs at
    sqrt((k_a + k_b) / m_a) / 2 pi = 58 kHz, the lever's contact resonance."""
    st = Stage(CFG, scene="lever")
    st.reset(-st.pillars.rest_points_um()[1])
    m, d = st.model, st.data
    mujoco.mj_step(m, d, nstep=3000)
    d.qvel[st.lever_dadrs[0]] += 0.02
    n = 2000
    r = np.empty(n)
    for i in range(n):
        mujoco.mj_step(m, d)
        r[i] = st.deflection_nm()
    spec = np.abs(np.fft.rfft((r - r.mean()) * np.hanning(n), 1 << 17))
    f = np.fft.rfftfreq(1 << 17, 1e-6)
    ch = st.lever_chain
    pinned_hz = math.sqrt((ch.k_a + ch.k_b) / ch.m_a) / (2 * math.pi) * 1e3
    assert f[np.argmax(spec)] == pytest.approx(pinned_hz, rel=0.02) and 50e3 < pinned_hz < 65e3


def test_the_passes_with_the_second_mode(spiral_drive):
    """Events equal dense on a 90 Hz spiral (the reading and the tip); auto steps densely (the in-contact mode keeps every
    window open); the quasi-static table's ends are the stepped rest states."""
    u = spiral_drive(0.05, 90.0, 0.9, 3.0)
    start = Stage(CFG, "scanner")._static_position(u[0])
    dense = lever_pass(CFG, u, start_xy_um=start)
    ev = lever_pass(CFG, u, start_xy_um=start, stepping="events", threads=2)
    assert np.max(np.abs(ev.deflection_nm - dense.deflection_nm)) < 0.005
    # the tip's own deflection too, which the optical (slope) reading is not while the lever rings
    assert np.max(np.abs(ev.tip_deflection_nm - dense.tip_deflection_nm)) < 0.005
    assert np.max(np.abs(ev.tip_deflection_nm - ev.deflection_nm)) > 1.0
    auto = lever_pass(CFG, u, start_xy_um=start, stepping="auto", threads=2)
    assert auto.stepping == "dense" and "second_mode" in auto.auto.reason
    assert np.array_equal(auto.deflection_nm, dense.deflection_nm)
    st = reduced_contact_stage(CFG, 4.0)
    d_nm, q_nm = equilibrium_table(st)
    rest, drift = rest_states(st)
    # (the 2 ms rest still carries ~1e-5 nm of the in-contact mode, which decays in 0.19 ms)
    assert abs(q_nm[0] - rest[TOP][0] * 1e3) < 1e-4 and abs(q_nm[-1] - rest[FLOOR][0] * 1e3) < 1e-4
    assert abs((rest[TOP][0] - rest[FLOOR][0]) * 1e3 - 20.0) < 0.1 and drift < 1e-4

"""The z axis and its loop: the MuJoCo z mode against its parameters, the PI design's margins."""

from __future__ import annotations

import math

import control
import mujoco
import numpy as np
import pytest
from mujoco import rollout

from controllers.z_loop import ZLoopConfig, design_z_loop, load_z_controller, z_plant
from twin.core.config import apply_overrides
from twin.core.errors import ConfigError
from twin.core.parameters import StageConfig
from twin.model.stage import Stage, zoh_blend


@pytest.fixture(scope="module")
def lifted_stage():
    """A z-axis stage whose tip hangs 2 µm above the sample: the z mode alone."""
    cfg = apply_overrides(StageConfig(), {"lever.start_gap_nm": 2000.0})
    return Stage(cfg, scene="lever", z_axis=True)


def _drive_z(st, u_ticks_v):
    """z (nm) after every tick for z voltages held over the ticks (MuJoCo rollout at 1 µs; the first
    substep of a tick holds the mean of the old and the new voltage, as Stage.tick)."""
    m, ns = st.model, st.substeps
    st.reset()
    s0 = np.empty(mujoco.mj_stateSize(m, st.state_spec))
    mujoco.mj_getState(m, st.data, s0, st.state_spec)
    u = np.asarray(u_ticks_v, dtype=float)
    held = np.repeat(u, ns)
    held[::ns] = zoh_blend(np.concatenate([[0.0], u[:-1]]), u)
    ctrl = np.tile(st.data.ctrl, (len(u) * ns, 1))
    ctrl[:, st.z_act] = held
    states, _ = rollout.rollout(
        m, mujoco.MjData(m), s0[None], ctrl[None], control_spec=mujoco.mjtState.mjSTATE_CTRL.value
    )
    return states[0, ns - 1 :: ns, st.state_q["z"]] * 1e3


def test_constant_height_model_has_no_z_axis():
    st = Stage(StageConfig(), scene="lever")
    assert st.model.nq == 3 and "z" not in st.qadr  # x, y, the lever: z fixed (the paper's mode)
    with pytest.raises(ConfigError, match="scene=.lever."):
        Stage(StageConfig(), scene="scanner", z_axis=True)


def test_z_mode_ring_down_matches_its_parameters(lifted_stage):
    """Free ring-down after a voltage step: frequency within 0.2 %, damping within 2 %, gain within 0.1 %."""
    st = lifted_stage
    zc = st.config.scanner.z
    n = 400  # 20 ms
    z = _drive_z(st, np.full(n, 1.0))
    fs = st.fs_hz
    assert z[-1] == pytest.approx(zc.gain_nm_per_v, rel=1e-3)  # static gain nm/V
    # the ring-down is sampled at 20 kHz (above 2 f_n = 16 kHz): fit it at 1 µs instead
    m, ns = st.model, st.substeps
    st.reset()
    st.data.qpos[st.qadr["z"]] = 0.01  # 10 nm, free
    mujoco.mj_forward(m, st.data)
    steps = 2000
    trace = np.empty(steps)
    for i in range(steps):
        mujoco.mj_step(m, st.data)
        trace[i] = st.data.qpos[st.qadr["z"]]
    t = np.arange(1, steps + 1) * m.opt.timestep * 1e-3  # s
    up = np.flatnonzero((trace[:-1] < 0) & (trace[1:] >= 0))
    tz = t[up] - trace[up] / (trace[up + 1] - trace[up]) * (t[1] - t[0])
    f_meas = (len(tz) - 1) / (tz[-1] - tz[0])
    peaks = np.array([np.max(trace[a:b]) for a, b in zip(up[:-1], up[1:])])
    zeta_meas = np.log(peaks[0] / peaks[-1]) / (len(peaks) - 1) / (2 * math.pi)
    fd = zc.f_n_hz * math.sqrt(1 - zc.zeta**2)
    assert f_meas == pytest.approx(fd, rel=2e-3)
    assert zeta_meas == pytest.approx(zc.zeta, rel=0.02)
    del fs, ns


@pytest.mark.parametrize("f_hz", [200.0, 2000.0, 6000.0, 7900.0, 8000.0, 8100.0, 9500.0])
def test_z_plant_frf_against_mujoco(lifted_stage, f_hz):
    """Sine dwell through MuJoCo against the ZOH-sampled z plant the design uses (python-control):
    within 0.3 dB and 2 deg, at the resonance too."""
    st = lifted_stage
    fs = st.fs_hz
    n = int(0.03 * fs)
    t = np.arange(n) / fs
    z = _drive_z(st, np.sin(2 * np.pi * f_hz * t))  # z after tick k, i.e. at t_{k+1}
    tail = slice(n // 2, n)
    tk = t[tail] + 1 / fs
    basis = np.column_stack([np.sin(2 * np.pi * f_hz * tk), np.cos(2 * np.pi * f_hz * tk)])
    a, b = np.linalg.lstsq(basis, z[tail], rcond=None)[0]
    measured = complex(a, b)  # z = Re(G e^{jwt}) with u = sin: a = Re G, b = Im G
    model = complex(np.squeeze(control.frequency_response(z_plant(st.config), 2 * np.pi * f_hz).complex))
    assert 20 * np.log10(abs(measured) / abs(model)) == pytest.approx(0.0, abs=0.3)
    assert np.degrees(np.angle(measured / model)) == pytest.approx(0.0, abs=2.0)


def test_design_margins_and_bandwidth():
    cfg = StageConfig()
    d = design_z_loop(cfg)
    assert isinstance(d.controller, control.StateSpace) and d.controller.dt == pytest.approx(1 / cfg.physics.fs_hz)
    assert d.gm_db >= 6.0 - 1e-3 and d.pm_deg >= 45.0
    assert 1000 < d.crossover_hz < 2500  # the notch lets the loop cross well above zeta f_n
    # without the notch the mode's gain margin limits an integral loop to ~zeta f_n (GM 6 dB: ki g <= zeta wn)
    pi = design_z_loop(cfg, ZLoopConfig(notch=False))
    zc = cfg.scanner.z
    assert pi.crossover_hz == pytest.approx(zc.zeta * zc.f_n_hz, rel=0.05)
    assert pi.gm_db == pytest.approx(6.0, abs=0.01)
    # closed-loop stability of the designed loop (eigenvalues), computed independently
    L = -d.controller * z_plant(cfg)
    assert np.all(np.abs(control.poles(control.feedback(L, 1))) < 1)


def test_design_at_a_bandwidth_and_refusal():
    cfg = StageConfig()
    d = design_z_loop(cfg, ZLoopConfig(bandwidth_hz=300.0))
    assert d.crossover_hz == pytest.approx(300.0, rel=0.01)
    with pytest.raises(ConfigError, match=r"z.bandwidth_hz = 5000 Hz breaks .* largest crossover allowed is \d+ Hz"):
        design_z_loop(cfg, ZLoopConfig(bandwidth_hz=5000.0))
    with pytest.raises(ConfigError, match="without the notch"):
        design_z_loop(cfg, ZLoopConfig(bandwidth_hz=500.0, notch=False))


@pytest.mark.parametrize(
    "field,value,match",
    [
        ("setpoint_nm", 0.0, "z.setpoint_nm"),
        ("bandwidth_hz", -1.0, "z.bandwidth_hz"),
        ("kp_v_per_nm", -1.0, "z.kp_v_per_nm"),
        ("notch_zeta", 0.0, "z.notch_zeta"),
        ("min_phase_margin_deg", 95.0, "z.min_phase_margin_deg"),
        ("controller", "nocolon", "z.controller"),
    ],
)
def test_bad_z_settings_are_refused(field, value, match):
    with pytest.raises(ConfigError, match=match):
        ZLoopConfig(**{field: value}).validate()


def test_bad_z_axis_parameters_are_refused():
    with pytest.raises(ConfigError, match="scanner.z.mass_g"):
        apply_overrides(StageConfig(), {"scanner.z.mass_g": 0.6}).validate()
    with pytest.raises(ConfigError, match="scanner.z.zeta"):
        apply_overrides(StageConfig(), {"scanner.z.zeta": 1.5}).validate()


def test_a_user_z_controller_is_refused_when_it_cannot_run(tmp_path):
    bad = tmp_path / "zbad.py"
    bad.write_text(
        "import control\ndef tf(cfg, z, fs):\n    return control.tf([1], [1, 1], 1 / fs)\n"
        "def few(cfg, fs):\n    return None\n"
    )
    cfg = StageConfig()
    with pytest.raises(ConfigError, match="not a TransferFunction"):
        load_z_controller(cfg, ZLoopConfig(controller=f"{bad}:tf"), cfg.physics.fs_hz)
    with pytest.raises(ConfigError, match=r"\(stage_config, z_config, fs_hz\)"):
        load_z_controller(cfg, ZLoopConfig(controller=f"{bad}:few"), cfg.physics.fs_hz)

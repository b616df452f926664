"""Menagerie-style model test: every scene compiles and steps bounded random input with
no MuJoCo warning, both as raw XML and as configured by twin.model.stage."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from twin.core.parameters import StageConfig
from twin.model.paths import models_dir
from twin.model.stage import Stage

pytestmark = pytest.mark.smoke  # also run on the oldest allowed dependency set (CI)

SCENES = sorted(p.name for p in models_dir().glob("*scene.xml"))


def _assert_no_warnings(data):
    bad = {
        mujoco.mjtWarning(i).name: data.warning[i].number for i in range(len(data.warning)) if data.warning[i].number
    }
    assert not bad, f"MuJoCo warnings: {bad}"


def test_scene_list_is_complete():
    assert SCENES == ["scanner_scene.xml", "stage_scene.xml"]


@pytest.mark.parametrize("scene", SCENES)
def test_raw_scene_compiles_and_steps(scene):
    m = mujoco.MjModel.from_xml_path(str(models_dir() / scene))
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    for _ in range(200):
        d.ctrl[:] = rng.uniform(-1, 1, m.nu)
        mujoco.mj_step(m, d, nstep=10)
    _assert_no_warnings(d)
    assert np.all(np.isfinite(d.qpos))


@pytest.mark.parametrize("scene", ["scanner", "lever"])
def test_configured_stage_runs_one_second_of_random_input(scene):
    """1 s of ±1 V random voltages (ZOH at 20 kHz): bounded, finite, no warning."""
    stage = Stage(StageConfig(), scene=scene)
    n = int(stage.fs_hz)  # 1 s
    rng = np.random.default_rng(1)
    u = rng.uniform(-1.0, 1.0, (n, 2))
    res = stage.simulate_open_loop(u, start_xy_um=(0.0, 0.0))
    assert res.complete and len(res.t_s) == n
    _assert_no_warnings(stage.data)
    assert np.all(np.isfinite(res.true_um))
    # a random ±1 V drive through a Q ~ 100 mode stays within a few µm, far inside the range
    assert np.max(np.abs(res.true_um)) < 20.0
    if scene == "lever":
        # white ±1 V rings the tube at mm/s speeds: the tip is launched off pillar edges
        # (hundreds of nm) and dents the soft contact on landing (~v * 2 µs), but it never
        # falls through the floor (apex below floor by the preload = deflection 0)
        assert np.all(np.isfinite(res.deflection_nm))
        assert 0.0 < res.deflection_nm.min() and res.deflection_nm.max() < 2000.0


def test_lever_and_scanner_scenes_move_the_scanner_alike():
    """Same voltage sequence, two scenes (RK4 @ 50 µs vs implicitfast @ 1 µs + lever): the
    tube is not moved by nN tip forces, so the trajectories agree to well under 1 nm."""
    fs = StageConfig().physics.fs_hz
    t = np.arange(int(0.05 * fs)) / fs
    u = np.column_stack([2 * np.sin(2 * np.pi * 90 * t), 2 * np.cos(2 * np.pi * 90 * t)])
    a = Stage(StageConfig(), scene="scanner").simulate_open_loop(u, start_xy_um=(0, 0))
    b = Stage(StageConfig(), scene="lever").simulate_open_loop(u, start_xy_um=(0, 0))
    diff_nm = np.max(np.abs(a.true_um - b.true_um)) * 1e3
    # implicitfast responds dt/2 = 0.5 µs early to a control change (docs/physics.md#integrators): 3.9 nm
    # here without correction. The lever scene holds the mean of old and new voltage over the
    # first substep of each tick, which brings it to ~0.5 nm (the cosine's 2 V step at
    # t = 0 rings the tube at 2 µm amplitude; 0.5 nm is 2.5e-4 of that).
    assert diff_nm < 1.0, diff_nm


def test_generated_pillars_carry_the_surface_class():
    """The pillars generated in code get the sample_surface class (frictionless condim 1,
    the contact time constant, collision bits) exactly like the substrate from the XML."""
    m = Stage(StageConfig(), scene="lever").model
    sub = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "substrate")
    for g in range(m.ngeom):
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
        if name.startswith("pillar_"):
            for attr in ("geom_condim", "geom_contype", "geom_conaffinity", "geom_solref", "geom_friction"):
                np.testing.assert_array_equal(getattr(m, attr)[g], getattr(m, attr)[sub], err_msg=f"{name} {attr}")


def test_contact_time_constant_reaches_every_contacting_geom():
    cfg = StageConfig()
    cfg.physics.contact_timeconst_us = 4.0
    m = Stage(cfg, scene="lever").model
    touching = [g for g in range(m.ngeom) if m.geom_contype[g] or m.geom_conaffinity[g]]
    assert len(touching) > 10
    np.testing.assert_allclose(m.geom_solref[touching, 0], 0.004)


def test_exported_xml_is_the_configured_model(tmp_path):
    """Stage.export_xml writes the configured model (stiffness, coupling, pillars, lever), to
    the 6 significant digits MuJoCo's XML writer keeps (a 570 Hz mode moves by < 0.01 Hz)."""
    st = Stage(StageConfig(), scene="lever")
    path = tmp_path / "configured.xml"
    st.export_xml(path)
    m = mujoco.MjModel.from_xml_path(str(path))
    for attr in ("jnt_stiffness", "dof_damping", "wrap_prm", "actuator_gear", "geom_size", "body_mass"):
        np.testing.assert_allclose(getattr(m, attr), getattr(st.model, attr), rtol=1e-5, atol=1e-12, err_msg=attr)

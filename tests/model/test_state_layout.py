"""State-vector columns come from MuJoCo (mj_extractState), not from counting by hand."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from twin.core.parameters import StageConfig
from twin.model.stage import Stage
from twin.model.state_layout import StateLayout

pytestmark = pytest.mark.smoke  # also run on the oldest allowed dependency set (CI)


@pytest.mark.parametrize("scene", ["scanner", "lever"])
def test_columns_hold_the_named_joint_coordinates(scene):
    st = Stage(StageConfig(), scene=scene)
    m, d = st.model, st.data
    layout = StateLayout(m)
    joints = ["scan_x", "scan_y"] + (["deflection"] if st.has_lever else [])
    for k, name in enumerate(joints):
        j = m.joint(name)
        d.qpos[j.qposadr[0]] = 100.0 + k
        d.qvel[j.dofadr[0]] = -100.0 - k
    d.time = 12.5
    state = layout.empty()
    mujoco.mj_getState(m, d, state, layout.signature)
    assert state.shape == (mujoco.mj_stateSize(m, layout.signature),)
    assert state[layout.time] == 12.5
    for k, name in enumerate(joints):
        assert state[layout.qpos(name)] == 100.0 + k
        assert state[layout.qvel(name)] == -100.0 - k
    # the stage's shortcuts are the same columns
    assert st.state_q["x"] == layout.qpos("scan_x") and st.state_v["y"] == layout.qvel("scan_y")


def test_rollout_rows_use_the_same_layout():
    """A rollout of the scanner from a displaced state keeps x in the column the layout names."""
    from mujoco import rollout

    st = Stage(StageConfig(), scene="scanner")
    st.reset((1.5, -0.5))
    s0 = st.layout.empty()
    mujoco.mj_getState(st.model, st.data, s0, st.state_spec)
    ctrl = np.tile(st.data.ctrl, (1, 1, 1))
    states, _ = rollout.rollout(st.model, st.data, s0[None], ctrl)
    # held by the static voltage: one step later it is still (to << 1 nm) where it started
    assert abs(states[0, 0, st.state_q["x"]] - 1.5) < 1e-6
    assert abs(states[0, 0, st.state_q["y"]] + 0.5) < 1e-6

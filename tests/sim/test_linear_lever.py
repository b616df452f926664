"""The lever on a face as a linear system (twin.sim.lever.linear_lever): MuJoCo's step against the
maps read from it, the rest found by Newton's method, a discretised contact's limit cycle refused,
and the event windows carried on in closed form against the same windows stepped in MuJoCo."""

from __future__ import annotations

import functools
import warnings

import mujoco
import numpy as np
import pytest
from mujoco import rollout

import twin.sim.lever.passes as passes
from twin.core.config import apply_overrides
from twin.core.parameters import StageConfig
from twin.model.stage import Stage
from twin.sim.lever import lever_pass
from twin.sim.lever.events import FLOOR, TOP, event_lever_pass, rest_states
from twin.sim.lever.linear_lever import LINEAR_NM

#: a ringing contact that the 1 µs step brings to rest (with air's adhesion) on both faces
RINGING = {"contact.restitution": 0.8}


def _stage(changes):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return Stage(apply_overrides(StageConfig(), changes), scene="lever")


def _stepped(st, lever_x, n):
    """MuJoCo's lever states (n, 2L) from the floor's rest point with the lever at ``lever_x``."""
    st.reset(-st.require_pillars("the test").rest_points_um()[1])
    s0 = np.empty(mujoco.mj_stateSize(st.model, st.state_spec))
    mujoco.mj_getState(st.model, st.data, s0, st.state_spec)
    nq = len(st.lever_state_q)
    s0[st.lever_state_q], s0[st.lever_state_v] = lever_x[:nq], lever_x[nq:]
    ctrl = np.tile(st.data.ctrl, (1, n, 1))
    states, _ = rollout.rollout(
        st.model, mujoco.MjData(st.model), s0[None], ctrl, control_spec=mujoco.mjtState.mjSTATE_CTRL.value
    )
    return np.concatenate([states[0][:, st.lever_state_q], states[0][:, st.lever_state_v]], axis=1)


def test_the_maps_follow_mujoco_in_flight_exactly_and_in_contact_to_its_linearity():
    st = _stage(RINGING)
    rest, _ = rest_states(st)
    face = rest[FLOOR].face
    # flight: 30 nm above the rest, rising; 10 steps stay clear of the floor
    x0 = face.rest + np.array([0.030, 0.05])
    mj, lin = _stepped(st, x0, 10), face.flight.states(x0, np.arange(1, 11))
    assert np.all(face.gap_um(mj) > 0)
    np.testing.assert_allclose(mj, lin, atol=1e-12)
    # contact: within LINEAR_NM of the rest, over 4 ms (4000 steps, the ring decays ~1e14 fold)
    x0 = face.rest + np.array([LINEAR_NM * 1e-3, 0.0])
    mj, lin = _stepped(st, x0, 4000), face.contact.states(x0, np.arange(1, 4001))
    assert np.all(face.gap_um(mj) < 0)
    err_nm = np.max(np.abs(mj[:, 0] - lin[:, 0])) * 1e3
    assert err_nm < 0.01 * LINEAR_NM
    # the rest is MuJoCo's fixed point; the free lever's rest is the preload below the face
    np.testing.assert_allclose(_stepped(st, face.rest, 1)[0], face.rest, atol=1e-12)
    preload_um = st.config.lever.preload_nm * 1e-3
    assert face.gap_um(face.flight.eq) == pytest.approx(-preload_um, rel=1e-6)
    assert face.contact.decay_per_step < 1 and rest[TOP].face.rest_gap_um < 0


@pytest.mark.parametrize(
    "changes",
    [
        {"contact.restitution": 0.9, "contact.surface_energy_j_per_m2": 0.0},  # ~0.4 nm on the floor
        {"contact.restitution": 0.95, "physics.contact_dt_us": 0.5},  # ~1.9 nm of bouncing on a top
    ],
)
def test_a_discretised_contact_that_never_rests_is_refused(changes):
    """A fixed point of the step that a dropped tip never reaches: it bounces on, losing and regaining
    the face, at constant amplitude over 20 ms (measured); the rest states report the chatter."""
    _, drift_nm = rest_states(_stage(changes))
    assert drift_nm > 0.1


def test_windows_carried_on_in_closed_form_equal_the_windows_stepped_through(spiral_drive, monkeypatch):
    """A ringing contact on a 30 Hz spiral: the windows that propagate their flights and rings
    give the samples of the windows that MuJoCo steps until the lever rests, for fewer steps."""
    cfg = apply_overrides(StageConfig(), RINGING)
    u = spiral_drive(0.08, 30.0, 1.0, 2.2)
    start = Stage(cfg, "scanner")._static_position(u[0])

    def run(propagate):
        monkeypatch.setattr(passes, "event_lever_pass", functools.partial(event_lever_pass, propagate=propagate))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            return lever_pass(cfg, u, start_xy_um=start, stepping="events")

    stepped, carried = run(False), run(True)
    assert carried.stepping == stepped.stepping == "events"
    assert carried.events.propagated_steps > 0 and stepped.events.propagated_steps == 0
    assert carried.events.stepped_steps < 0.8 * stepped.events.stepped_steps
    d = carried.deflection_nm - stepped.deflection_nm
    assert np.sqrt(np.mean(d**2)) < 0.01

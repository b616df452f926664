"""User controllers: StateSpace and Python-object controllers, the built-in design as a StateSpace."""

from __future__ import annotations

import control
import numpy as np
import pytest

from controllers.custom import (
    ObjectController,
    StateSpaceController,
    as_controller,
    builtin_statespace,
    load_controller,
)
from controllers.discrete import DiscreteController
from controllers.loops import ControllerSection
from twin.core.errors import ConfigError
from twin.core.parameters import StageConfig

FS = 20_000.0


def test_builtin_design_as_a_statespace_steps_like_the_builtin_controller():
    loop = ControllerSection().controller
    ss = builtin_statespace(loop, FS)
    assert isinstance(ss, control.StateSpace) and ss.dt == pytest.approx(1 / FS)
    assert (ss.ninputs, ss.noutputs, ss.nstates) == (4, 2, 6)
    a, b = DiscreteController(loop, FS), StateSpaceController(ss, FS)
    start, hold = np.array([1.0, -0.5]), np.array([1.02, -0.49])
    a.reset_steady(start, u_hold_v=hold)
    b.reset_steady(start, u_hold_v=hold)
    np.testing.assert_allclose(b.state, a.state.ravel(), atol=1e-12)
    rng = np.random.default_rng(0)
    ref, meas = rng.normal(size=(200, 2)), rng.normal(size=(200, 2))
    ua = np.array([a.step(r, y) for r, y in zip(ref, meas)])
    ub = np.array([b.step(r, y) for r, y in zip(ref, meas)])
    np.testing.assert_allclose(ub, ua, rtol=1e-10, atol=1e-12)
    b.reset_steady(start, u_hold_v=hold)
    np.testing.assert_allclose(b.simulate(ref, meas), ua, rtol=1e-10, atol=1e-12)
    # at rest: the output holds the voltage, the state does not move
    b.reset_steady(start, u_hold_v=hold)
    s0 = b.state.copy()
    np.testing.assert_allclose(b.step(start, start), hold, atol=1e-12)
    np.testing.assert_allclose(b.state, s0, atol=1e-12)


@pytest.mark.parametrize(
    "sys_,match",
    [
        (control.ss([[0.0]], [[1.0, 0, 0, 0]], [[1.0], [0.0]], np.zeros((2, 4))), "discrete with dt"),
        (control.ss([[0.5]], [[1.0, 0, 0, 0]], [[1.0], [0.0]], np.zeros((2, 4)), 1e-4), "discrete with dt"),
        (control.ss([[0.5]], [[1.0, 0]], [[1.0], [0.0]], np.zeros((2, 2)), 5e-5), "4 inputs"),
    ],
)
def test_bad_statespace_is_refused(sys_, match):
    with pytest.raises(ConfigError, match=match):
        StateSpaceController(sys_, FS)


def test_objects_are_wrapped_and_checked():
    class P:
        def __init__(self):
            self.k = 0

        def reset(self):
            self.k = 0

        def step(self, r, y):
            self.k += 1
            return 0.1 * (r - y)

    c = as_controller(P(), FS)
    assert isinstance(c, ObjectController) and not hasattr(c, "ss")
    np.testing.assert_allclose(c.step([1.0, 2.0], [0.0, 0.0]), [0.1, 0.2])
    c.reset_steady([0.0, 0.0])  # no reset_steady on the object: reset()
    assert c.obj.k == 0
    with pytest.raises(ConfigError, match=r"has no reset\(\) method \(it needs reset\(\) and step"):
        as_controller(object(), FS)

    class Bad(P):
        def step(self, r, y):
            return [1.0, 2.0, 3.0]

    with pytest.raises(ConfigError, match="must return 2 voltages"):
        as_controller(Bad(), FS).step([0, 0], [0, 0])
    assert isinstance(as_controller(builtin_statespace(fs_hz=FS), FS), StateSpaceController)


def test_load_controller_by_dotted_module_name(tmp_path, monkeypatch):
    (tmp_path / "my_dotted_controller.py").write_text(
        "import controllers.custom as c\ndef make(cfg, fs):\n    return c.builtin_statespace(fs_hz=fs)\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    assert isinstance(load_controller("my_dotted_controller:make", StageConfig(), FS), StateSpaceController)


def test_load_controller_names_what_is_wrong(tmp_path):
    cfg = StageConfig()
    with pytest.raises(ConfigError, match="MODULE:FACTORY"):
        load_controller("nocolon", cfg, FS)
    with pytest.raises(ConfigError, match="cannot import no_such_module_xyz: ModuleNotFoundError"):
        load_controller("no_such_module_xyz:make", cfg, FS)

    f = tmp_path / "mine.py"
    f.write_text(
        "import controllers.custom as c\n"
        "def make(cfg, fs):\n    return c.builtin_statespace(fs_hz=fs)\n"
        "def broken(cfg, fs):\n    raise RuntimeError('boom')\n"
    )
    ctrl = load_controller(f"{f}:make", cfg, FS)
    assert isinstance(ctrl, StateSpaceController)
    with pytest.raises(ConfigError, match="has no callable nope"):
        load_controller(f"{f}:nope", cfg, FS)
    with pytest.raises(ConfigError, match="the factory failed: RuntimeError: boom"):
        load_controller(f"{f}:broken", cfg, FS)


def test_a_statespace_controller_gives_the_builtin_image():
    """The built-in design handed in as a user controller's StateSpace: the same loop, the same
    image (the linear fast path both times)."""
    from twin.imaging import ImagingConfig, form_images, run_scan

    cfg, loop = StageConfig(), ControllerSection().controller
    s = ImagingConfig(curves=16, radius_um=2.0)
    ref = run_scan(cfg, loop, s, show_progress=False)
    got = run_scan(cfg, loop, s, show_progress=False, controller=builtin_statespace(loop, cfg.physics.fs_hz))
    assert got[3]["loop"]["method"] == "linear" and got[3]["controller"]["kind"] == "statespace"
    a = form_images(ref[2], ref[0], cfg)[0]["planned"]
    b = form_images(got[2], got[0], cfg)[0]["planned"]
    assert np.nanmax(np.abs(a - b)) < 1e-6

"""Imaging acceptance, measured on the twin (MuJoCo contact, closed loop).

* step height 20 +- 1 nm and period 3.00 +- 0.03 µm at 5 and 30 Hz;
* ringing after steps at >= 90 Hz at the lever resonance (+-10 %), absent at 5 Hz;
* the CLV centre defect at 1.13 mm/s >= 5x the one at 0.19 mm/s.
"""

from __future__ import annotations

import numpy as np
import pytest

from controllers.loops import LoopConfig
from twin.imaging.metrics import image_quality
from twin.imaging import ImagingConfig, form_images, run_scan
from twin.imaging.ringing import centre_error_nm, ringing_trace
from twin.core.parameters import StageConfig


def _image(**kw):
    cfg = StageConfig()
    s = ImagingConfig(**kw)
    traj, run, acq, info = run_scan(cfg, LoopConfig(), s, show_progress=False)
    images, rmaps, truth = form_images(acq, traj, cfg)
    return images["planned"], truth, rmaps["planned"], traj


@pytest.mark.parametrize("freq_hz", [5.0, 30.0])
def test_step_height_and_period_recovered(freq_hz):
    img, truth, rm, traj = _image(mode="cav", freq_hz=freq_hz, curves=48, radius_um=6.0)
    q = image_quality(img, traj.pitch_um, truth_nm=truth).summary()
    assert abs(q["step_height_nm"] - 20.0) < 1.0, q
    assert abs(q["period_um"] - 3.0) < 0.03, q


@pytest.fixture(scope="module")
def ringing():
    cfg = StageConfig()
    return {f: ringing_trace(cfg, LoopConfig(), f, 6.0, 1_000_000.0, False) for f in (5.0, 90.0, 180.0)}


@pytest.mark.parametrize("freq_hz", [90.0, 180.0])
def test_fast_scans_ring_at_the_lever_resonance(ringing, freq_hz):
    tr = ringing[freq_hz]
    assert tr["flight_fraction"] > 0.01  # the tip leaves the surface after up-steps
    assert abs(tr["ringing_hz"] / StageConfig().lever.f0_hz - 1) < 0.10
    assert tr["residual_rms_nm"] > 2.0  # a visible artefact


def test_slow_scan_does_not_ring(ringing):
    tr = ringing[5.0]
    assert tr["flight_fraction"] == 0.0
    assert not np.isfinite(tr["ringing_hz"])
    assert tr["residual_rms_nm"] < 0.2  # nm: only the contact dent, far below a 20 nm step


def test_clv_centre_defect_grows_with_speed():
    """Unshaped, as in the paper's Fig. 15 (g)-(i) (inversion removes the defect)."""
    slow = _image(mode="clv", v_mm_s=0.19, curves=32, radius_um=6.0, shaping="none")
    fast = _image(mode="clv", v_mm_s=1.13, curves=32, radius_um=6.0, shaping="none")
    e_slow = centre_error_nm(slow[0], slow[1], slow[2])
    e_fast = centre_error_nm(fast[0], fast[1], fast[2])
    assert e_fast > 5 * e_slow, (e_slow, e_fast)


@pytest.mark.parametrize("stepping", ["events", "dense"])
def test_live_image_ends_as_the_planned_image(stepping):
    """The progressive image handed out during the lever pass (event windows arrive out of time
    order, quiet stretches last) ends equal to the planned-position image of the run."""
    frames = []
    cfg = StageConfig()
    s = ImagingConfig(mode="cav", freq_hz=30.0, curves=24, radius_um=3.0, lever_stepping=stepping)
    traj, run, acq, info = run_scan(
        cfg, LoopConfig(), s, show_progress=False, on_image=lambda t, img: frames.append((t, img)), image_every_s=0.0
    )
    images, rmaps, truth = form_images(acq, traj, cfg)
    assert len(frames) >= 2
    t_last, last = frames[-1]
    assert t_last == pytest.approx(acq.t_s[-1])
    planned = images["planned"]
    np.testing.assert_array_equal(np.isnan(last), np.isnan(planned))
    np.testing.assert_allclose(last[~np.isnan(last)], planned[~np.isnan(planned)], rtol=0, atol=1e-9)
    # frames fill in: never fewer mapped pixels than the frame before
    counts = [int(np.count_nonzero(np.isfinite(img))) for _, img in frames]
    assert counts == sorted(counts) and counts[0] < counts[-1]


@pytest.mark.parametrize("prefix", [True, False])
def test_lever_pass_failure_keeps_the_scanner_run_and_a_prefix(monkeypatch, prefix):
    """A lever pass that stops (non-finite MuJoCo state) raises SimulationError whose partial holds
    the trajectory, the scanner run and, when what was computed is a prefix of the scan, its
    acquisition (scattered pieces of sliced or event-driven passes are not kept)."""
    import dataclasses

    import twin.sim.lever.passes as lp_mod
    from twin.core.errors import SimulationError

    real = lp_mod.lever_pass

    def failing(*a, **kw):
        res = real(*a, **kw)
        k = len(res.t_s) // 3
        t = res.t_s[:k] if prefix else res.t_s[::2][:k]
        part = dataclasses.replace(
            res,
            t_s=t,
            true_um=res.true_um[:k],
            deflection_nm=res.deflection_nm[:k],
            complete=False,
            message="non-finite lever-pass state in slice 0",
        )
        raise SimulationError(part.message, float(t[-1]), partial=part)

    monkeypatch.setattr(lp_mod, "lever_pass", failing)
    s = ImagingConfig(mode="cav", freq_hz=90.0, curves=16, radius_um=2.0, lever_stepping="dense")
    with pytest.raises(SimulationError, match="lever \\+ contact pass: non-finite") as ei:
        run_scan(StageConfig(), LoopConfig(), s, show_progress=False)
    traj, run, acq = ei.value.partial
    assert run is not None and len(run.t_s) == len(traj.t_s)
    if prefix:
        assert acq is not None and 1 < len(acq.t_s) < len(traj.t_s) and np.all(np.isfinite(acq.deflection_nm))
    else:
        assert acq is None


@pytest.mark.parametrize(
    "kw",
    [
        dict(mode="raster", freq_hz=30.0, curves=24, radius_um=2.0),
        dict(mode="clv", v_mm_s=1.13, curves=32, radius_um=2.0),
        dict(mode="cav", freq_hz=90.0, curves=32, radius_um=2.0, closed_loop=False),
    ],
    ids=["raster", "clv", "cav-open-loop"],
)
def test_event_driven_pass_equals_the_dense_pass_in_every_scan_mode(kw):
    """Raster turnarounds, CLV's slow centre, feed-forward drive: same samples as every-step stepping."""
    cfg = StageConfig()
    res = {}
    for stepping in ("dense", "events"):
        traj, run, acq, info = run_scan(
            cfg, LoopConfig(), ImagingConfig(lever_stepping=stepping, **kw), show_progress=False
        )
        res[stepping] = acq.deflection_nm, form_images(acq, traj, cfg)[0]["planned"], info
    d = np.abs(res["dense"][0] - res["events"][0])
    img = res["dense"][1] - res["events"][1]
    assert res["events"][2]["lever_events"]["stepped_fraction"] < 0.2
    assert d.max() < 0.05 and np.sqrt(np.mean(d**2)) < 1e-3
    assert np.sqrt(np.nanmean(img**2)) < 1e-3

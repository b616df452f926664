"""The piezo drive chain (twin.model.piezo): play and Prandtl-Ishlinskii hysteresis, its inverse,
the loop-width metric and calibration, creep.

The fast play algorithm (a blocked scan of clamps) is checked against the plain per-sample loop
below, bit for bit, on random walks, noisy sines, steps, constant and tiny inputs, with the
scan's block size varied so that every path of the scan (padding, recursion, direct loop) runs.
"""

from __future__ import annotations

import functools
import math
import time

import numpy as np
import pytest

import twin.model.piezo as piezo
from twin.core.errors import ConfigError
from twin.model.piezo import CREEP_LAW_TOLERANCE, Creep, PrandtlIshlinskii, loop_width_percent, play


# -- references -------------------------------------------------------------------------------
def ref_play(u, r, z0=0.0):
    """The play operator as written: one Python step per sample."""
    out = np.empty(len(u))
    z = float(z0)
    for k, x in enumerate(np.asarray(u, dtype=float)):
        z = max(x - r, min(x + r, z))
        out[k] = z
    return out


def ref_pi(u, thresholds, weights, state=None):
    state = np.zeros(len(thresholds)) if state is None else state
    plays = [ref_play(u, r, z0) for r, z0 in zip(thresholds, state)]
    y = sum(w * z for w, z in zip(weights, plays))
    return y, np.array([z[-1] for z in plays])


@functools.lru_cache(maxsize=None)
def signals(seed=0):
    rng = np.random.default_rng(seed)
    k = np.arange(6000)
    return {
        "random_walk": np.cumsum(rng.standard_normal(5003)),
        "sine_with_noise": 20 * np.sin(2 * np.pi * k / 700) + 0.5 * rng.standard_normal(k.size),
        "steps": np.repeat(rng.uniform(-30, 30, 41), 97),
        "constant": np.full(3001, 7.5),
        "alternating": 3.0 * (-1.0) ** k[:2000] + 0.01 * rng.standard_normal(2000),
        "noise_only": 0.2 * rng.standard_normal(4099),
        "three": np.array([1.0, -4.0, 2.5]),
        "one": np.array([4.0]),
    }


@functools.lru_cache(maxsize=None)
def ref_play_cached(name, r, z0):
    return ref_play(signals()[name], r, z0)


#: scan working sizes: with 9 thresholds 300 gives 33 blocks (their clamps scanned directly) and 1000
#: gives 111 (scanned recursively); a single play gets 300 or 1000 blocks, or with the default one
#: block per sample (the whole scan in the recursion, or direct for the shortest inputs)
@pytest.fixture(params=[300, 1000, piezo.SCAN_BLOCK_ELEMENTS], ids=lambda e: f"block{e}")
def block_elements(request, monkeypatch):
    """Run a test with several working sizes of the blocked scan (all of its paths)."""
    monkeypatch.setattr(piezo, "SCAN_BLOCK_ELEMENTS", request.param)
    return request.param


def triangle(amplitude_v, samples_per_cycle=4000, cycles=3, centre_v=0.0):
    """Symmetric triangle from -amplitude up to +amplitude and back; u = 0 is a sample."""
    p = np.arange(samples_per_cycle) / samples_per_cycle
    one = np.where(p < 0.5, -1 + 4 * p, 3 - 4 * p)
    return centre_v + amplitude_v * np.tile(one, cycles)


def last_cycle_width(op, drive, samples_per_cycle=4000):
    y, _ = op.apply(drive)
    return loop_width_percent(drive[-samples_per_cycle:], y[-samples_per_cycle:]), y[-samples_per_cycle:]


# -- play -------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", list(signals()))
def test_play_equals_the_reference_loop_bit_for_bit(name, block_elements):
    u = signals()[name]
    for r in (0.0, 0.05, 1.0, 7.0, 1e3):
        for z0 in (0.0, -2.0, 40.0):
            assert np.array_equal(play(u, r, z0), ref_play_cached(name, r, z0)), (r, z0)


def test_play_on_a_long_noisy_drive_equals_the_reference_loop():
    """Longer than one scan block row (the default layout's full path), reversing at most ticks."""
    rng = np.random.default_rng(3)
    u = 30 * np.sin(np.arange(140_000) / 900) + 0.3 * rng.standard_normal(140_000)
    for r in (0.1, 4.0):
        assert np.array_equal(play(u, r, 1.0), ref_play(u, r, 1.0))


def test_play_basic_shapes():
    u = np.array([0.0, 1.0, 2.0, 1.5, 0.0, -3.0, -2.9])
    assert play(u, 0.5).tolist() == [0.0, 0.5, 1.5, 1.5, 0.5, -2.5, -2.5]
    assert np.array_equal(play(u, 0.0, z0=9.0), u)
    assert play([], 1.0).size == 0
    assert np.all(play(np.full(50, 2.0), 0.5, z0=-5.0) == 1.5)


# -- Prandtl-Ishlinskii -------------------------------------------------------------------------
@functools.lru_cache(maxsize=None)
def _operators():
    return {
        "calibrated": PrandtlIshlinskii.from_loop_width(10, 100.0),
        "random_positive": PrandtlIshlinskii(
            np.r_[0, np.cumsum(np.random.default_rng(1).uniform(0.2, 5, 7))],
            np.r_[0.6, np.random.default_rng(2).uniform(0.01, 0.2, 7)],
        ),
        "mixed_signs": PrandtlIshlinskii([0, 1, 2.5, 4, 8], [1.0, 0.3, -0.2, 0.1, -0.4]),
        "linear_only": PrandtlIshlinskii([0.0], [1.3]),
    }


@functools.lru_cache(maxsize=None)
def ref_pi_cached(op_name, name, with_state):
    op = _operators()[op_name]
    state = np.random.default_rng(5).uniform(-20, 20, op.n) if with_state else None
    return state, ref_pi(5 * signals(4)[name], op.thresholds_v, op.weights, state)


@pytest.mark.parametrize("op_name", list(_operators()))
@pytest.mark.parametrize("name", ["random_walk", "sine_with_noise", "steps", "constant", "three", "one"])
def test_pi_equals_the_reference_sum_of_plays(op_name, name, block_elements):
    op = _operators()[op_name]
    u = 5 * signals(4)[name]
    for with_state in (False, True):
        state, (yr, sr) = ref_pi_cached(op_name, name, with_state)
        y, s = op.apply(u, state)
        np.testing.assert_allclose(y, yr, rtol=0, atol=1e-12 * max(1.0, np.abs(yr).max()))
        assert np.array_equal(s[1:], sr[1:]) and s[0] == u[-1]


@pytest.mark.parametrize("seed", [0, 1])
def test_pi_block_processing_with_state_equals_one_call(seed, block_elements):
    rng = np.random.default_rng(seed)
    op = PrandtlIshlinskii.from_loop_width(15, 80.0, n=8)
    u = np.clip(np.cumsum(rng.standard_normal(12_000)), -40, 40) + 0.3 * rng.standard_normal(12_000)
    y_one, s_one = op.apply(u)
    cuts = np.sort(rng.choice(np.arange(1, u.size), 9, replace=False))
    parts, s = [], None
    for block in np.split(u, cuts):
        yb, s = op.apply(block, s)
        parts.append(yb)
    np.testing.assert_allclose(np.concatenate(parts), y_one, rtol=0, atol=1e-12)
    assert np.array_equal(s, s_one)
    # an empty block changes nothing
    y_empty, s_empty = op.apply([], s_one)
    assert y_empty.size == 0 and np.array_equal(s_empty, s_one)


def test_play_block_processing_with_state_equals_one_call():
    rng = np.random.default_rng(8)
    u = np.cumsum(rng.standard_normal(9000))
    whole = play(u, 2.0)
    z, parts = 0.0, []
    for block in np.split(u, [1, 2, 500, 4321, 8999]):
        zb = play(block, 2.0, z)
        parts.append(zb)
        z = zb[-1]
    assert np.array_equal(np.concatenate(parts), whole)


def test_pi_inverse_formula_matches_krejci_kuhnen():
    op = _operators()["mixed_signs"]
    r, w = op.thresholds_v, op.weights
    inv = op.inverse()
    for j in range(op.n):
        assert inv.thresholds_v[j] == pytest.approx(sum(w[i] * (r[j] - r[i]) for i in range(j + 1)), abs=1e-14)
    assert inv.weights[0] == pytest.approx(1 / w[0])
    for j in range(1, op.n):
        expected = -w[j] / ((w[0] + sum(w[1:j])) * (w[0] + sum(w[1 : j + 1])))
        assert inv.weights[j] == pytest.approx(expected, rel=1e-14)
    back = inv.inverse()
    np.testing.assert_allclose(back.thresholds_v, r, atol=1e-13)
    np.testing.assert_allclose(back.weights, w, atol=1e-14)


@pytest.mark.parametrize("op_name", ["calibrated", "random_positive", "mixed_signs", "linear_only"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pi_inverse_undoes_the_operator(op_name, seed):
    """inverse(apply(u)) == u on bounded random drives with reversals of every size."""
    rng = np.random.default_rng(seed)
    op = _operators()[op_name]
    n = 30_000
    u = (
        np.clip(np.cumsum(rng.standard_normal(n)), -45, 45)
        + 8 * np.sin(np.arange(n) / rng.uniform(20, 400))
        + 0.2 * rng.standard_normal(n)
    )
    y, state = op.apply(u)
    inv = op.inverse()
    u_back, inv_state = inv.apply(y)
    np.testing.assert_allclose(u_back, u, rtol=0, atol=1e-9)
    np.testing.assert_allclose(inv_state, op.inverse_state(state), rtol=0, atol=1e-9)
    # and the other way round
    np.testing.assert_allclose(op.apply(inv.apply(u)[0])[0], u, rtol=0, atol=1e-9)


def test_pi_inverse_continues_from_a_mapped_state():
    rng = np.random.default_rng(11)
    op = _operators()["random_positive"]
    history = np.clip(np.cumsum(rng.standard_normal(5000)), -30, 30)
    _, state = op.apply(history)
    u = np.clip(history[-1] + np.cumsum(rng.standard_normal(5000)), -30, 30)
    y, _ = op.apply(u, state)
    u_back, _ = op.inverse().apply(y, op.inverse_state(state))
    np.testing.assert_allclose(u_back, u, rtol=0, atol=1e-9)
    assert np.array_equal(op.inverse_state(op.zero_state()), np.zeros(op.n))


def test_pi_first_loading_follows_the_loading_curve():
    op = _operators()["random_positive"]
    u = np.linspace(0, 60, 601)
    y, _ = op.apply(u)
    phi = sum(w * np.maximum(u - r, 0) for r, w in zip(op.thresholds_v, op.weights))
    np.testing.assert_allclose(y, phi, atol=1e-12)


# -- loop width: metric and calibration ---------------------------------------------------------
@pytest.mark.parametrize("phase_deg", [2.0, 10.0, 30.0])
def test_loop_width_of_an_ellipse(phase_deg):
    """u = cos(t), y = cos(t - phi): branches y = u cos(phi) +- sin(phi) sqrt(1 - u^2), widest at
    u = 0 with a gap of 2 sin(phi) on a travel of 2: 100 sin(phi) %."""
    t = 2 * np.pi * np.arange(20_000) / 20_000
    phi = math.radians(phase_deg)
    u, y = np.cos(t), np.cos(t - phi)
    expected = 100 * math.sin(phi)
    assert loop_width_percent(u, y) == pytest.approx(expected, rel=1e-4)
    # the cycle's start, the output's scale and offset do not matter
    assert loop_width_percent(np.roll(u, 6123), np.roll(y, 6123)) == pytest.approx(expected, rel=1e-4)
    assert loop_width_percent(3 + 2 * u, -1 + 7 * y) == pytest.approx(expected, rel=1e-4)


def test_loop_width_of_a_single_play_and_of_a_line():
    """One play r under +-A: gap min(2r, 2(A - r), A) at u = 0, travel 2 (A - r)."""
    amplitude, r = 10.0, 3.0
    drive = triangle(amplitude)
    z = play(drive, r)[-4000:]
    assert loop_width_percent(drive[-4000:], z) == pytest.approx(100 * 2 * r / (2 * (amplitude - r)), rel=1e-9)
    assert loop_width_percent(drive[-4000:], 2 * drive[-4000:]) == pytest.approx(0, abs=1e-12)


@pytest.mark.parametrize(("width", "n"), [(10.0, 10), (25.0, 10), (5.0, 6), (15.0, 20), (1.0, 2)])
def test_from_loop_width_gives_the_requested_major_loop(width, n):
    full = 120.0
    op = PrandtlIshlinskii.from_loop_width(width, full, n=n)
    measured, y = last_cycle_width(op, triangle(full / 2))
    assert abs(measured - width) <= 0.005 * width  # within 0.5 % of itself
    assert np.ptp(y) == pytest.approx(full, rel=1e-9)  # static gain 1 over the full range
    assert op.thresholds_v.tolist() == pytest.approx((np.arange(n) * full / 2 / n).tolist())


def test_minor_loops_are_narrower_and_grow_with_excursion():
    """Rayleigh-like: the width in % grows with the excursion; 12 % of the full range gives a thin loop."""
    full = 100.0
    op = PrandtlIshlinskii.from_loop_width(10, full)
    major, _ = last_cycle_width(op, triangle(full / 2))
    excursions = [0.12, 0.2, 0.3, 0.5, 0.75, 1.0]  # peak-to-peak, fraction of the full range
    widths = [last_cycle_width(op, triangle(e * full / 2))[0] for e in excursions]
    assert widths[-1] == pytest.approx(major)
    assert 0 < widths[0] < 0.2 * major
    assert widths[0] == pytest.approx(0.806, abs=0.005)  # gap c (0.04 A) on travel 2 w_0 a + 2 c (a - r_1)
    assert np.all(np.diff(widths) > 0)
    assert 0.4 < widths[3] / major < 0.65  # half the excursion, about half the width
    # minor loops are congruent: the same 12 % loop around another drive (after a major loop)
    drive = np.concatenate([triangle(full / 2, cycles=1), triangle(0.12 * full / 2, centre_v=20.0)])
    y, _ = op.apply(drive)
    assert loop_width_percent(drive[-4000:], y[-4000:]) == pytest.approx(widths[0], rel=1e-6)


def test_from_loop_width_zero_is_linear_and_the_upper_bound_is_refused():
    op = PrandtlIshlinskii.from_loop_width(0, 50.0)
    u = triangle(25.0)
    assert np.allclose(op.apply(u)[0], u, atol=1e-12)
    top = PrandtlIshlinskii.max_loop_width_percent(10)
    assert top == pytest.approx(500 / 9)
    with pytest.raises(ConfigError, match=r"width_percent must be in \[0, 55.56\) % for n = 10 plays, got 55.6"):
        PrandtlIshlinskii.from_loop_width(55.6, 50.0)


# -- input checks -------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("args", "message"),
    [
        (([0, 2, 1], [1, 0.1, 0.1]), r"thresholds_v must be >= 0 V and strictly increasing, got \[0.0, 2.0, 1.0\]"),
        (([0, -1], [1, 0.1]), r"thresholds_v must be >= 0 V and strictly increasing, got \[0.0, -1.0\]"),
        (([1, 2], [1, 0.1]), r"thresholds_v\[0\] must be 0 V \(the linear part\), got 1.0"),
        (([0, 1, 1], [1, 0.1, 0.1]), r"strictly increasing"),
        (([0, np.inf], [1, 0.1]), r"thresholds_v must be finite"),
        (([0, 1], [1, np.nan]), r"weights must be finite"),
        (([0, 1], [1, 0.1, 0.1]), r"weights must have 2 values \(one per threshold\), got 3"),
        (([0, 1], [0.0, 0.1]), r"weights\[0\] \(the linear part\) must be > 0, got 0.0"),
        (([0, 1, 2], [0.5, -0.2, -0.4]), r"partial sum .* must be > 0 \(invertibility\), got -0.1.* at j = 2"),
    ],
)
def test_pi_refuses_bad_parameters(args, message):
    with pytest.raises(ConfigError, match=message):
        PrandtlIshlinskii(*args)


def test_other_bad_inputs_are_refused():
    op = PrandtlIshlinskii.from_loop_width(10, 100.0)
    with pytest.raises(ConfigError, match=r"PI state must have 10 values"):
        op.apply([1.0, 2.0], np.zeros(3))
    with pytest.raises(ConfigError, match=r"PI u must be a 1-D array"):
        op.apply(np.zeros((4, 2)))
    with pytest.raises(ConfigError, match=r"PI u must be finite"):
        op.apply([1.0, np.nan])
    with pytest.raises(ConfigError, match=r"play threshold_v must be >= 0 V, got -1.0"):
        play([1.0], -1.0)
    with pytest.raises(ConfigError, match=r"full_range_v must be finite and > 0 V, got -3"):
        PrandtlIshlinskii.from_loop_width(10, -3)
    with pytest.raises(ConfigError, match=r"PI n must be an integer >= 2, got 1"):
        PrandtlIshlinskii.from_loop_width(10, 100.0, n=1)
    with pytest.raises(ConfigError, match=r"loop u and y must have the same length"):
        loop_width_percent([0, 1, 2, 1], [0, 1, 2])
    with pytest.raises(ConfigError, match=r"loop u must vary"):
        loop_width_percent(np.ones(10), np.arange(10.0))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"gamma_per_decade": 0.2}, r"gamma_per_decade must be in \[0, 0.1\], got 0.2"),
        ({"gamma_per_decade": -0.01}, r"gamma_per_decade must be in \[0, 0.1\], got -0.01"),
        ({"t0_s": 0.0}, r"t0_s must be finite and > 0 s, got 0.0"),
        ({"t0_s": -1.0}, r"t0_s must be finite and > 0 s, got -1.0"),
        ({"t_max_s": 5.0}, r"t_max_s must be >= 10 t0_s = 10.0 s, got 5.0"),
        ({"per_decade": 0}, r"per_decade must be an integer >= 1, got 0"),
        ({"per_decade": 11}, r"per_decade must be in \[1, 10\], got 11"),
    ],
)
def test_creep_refuses_bad_parameters(kwargs, message):
    args = {"gamma_per_decade": 0.02, "t0_s": 1.0, "t_max_s": 1e4} | kwargs
    with pytest.raises(ConfigError, match=message):
        Creep(**args)


def test_creep_refuses_bad_inputs():
    c = Creep(0.02, 0.1, 1e4)
    with pytest.raises(ConfigError, match=r"creep dt_s must be finite and > 0 s, got 0"):
        c.apply([1.0], 0)
    with pytest.raises(ConfigError, match=rf"creep state must have {c.gains.size} values"):
        c.apply([1.0], 1e-3, state=[0.0])


# -- creep --------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("gamma", "t0", "t_max", "per_decade"),
    [(0.02, 0.1, 1e4, 2), (0.05, 1e-3, 1e4, 1), (0.1, 1.0, 1e3, 3), (0.01, 1e-2, 10.0, 2)],
)
def test_creep_step_follows_the_log_law(gamma, t0, t_max, per_decade):
    c = Creep(gamma, t0, t_max, per_decade)
    t = np.logspace(math.log10(3 * t0), math.log10(t_max / 3), 3000)
    err = np.abs(c.step_response(t) - c.log_law(t))
    assert err.max() <= CREEP_LAW_TOLERANCE * gamma
    # equal bands over [t0 e^euler_gamma, 3 t_max], per_decade of them per decade, gain gamma per decade
    span_decades = math.log10(3 * t_max / (t0 * math.exp(0.5772156649015329)))
    assert c.gains.size == math.ceil(per_decade * span_decades - 1e-9)
    assert c.gains.sum() == pytest.approx(gamma * span_decades, rel=1e-12)
    assert np.all(np.diff(np.log10(c.time_constants_s)) == pytest.approx(span_decades / c.gains.size))
    assert c.static_gain == pytest.approx(1 + c.gains.sum())
    assert c.step_response(-1.0) == 0 and c.step_response(0.0) == pytest.approx(1.0)


def test_creep_sampled_step_is_the_exact_step_response():
    c = Creep(0.03, 1e-3, 100.0)
    dt = 1e-4
    y, _ = c.apply(np.ones(50_000), dt)
    np.testing.assert_allclose(y, c.step_response(np.arange(50_000) * dt), rtol=0, atol=1e-12)


def test_creep_block_processing_equals_one_call():
    rng = np.random.default_rng(2)
    c = Creep(0.02, 1e-3, 1e3)
    u = np.cumsum(rng.standard_normal(40_000)) * 0.1
    y_one, s_one = c.apply(u, 1e-4)
    parts, s = [], None
    for block in np.split(u, [1, 17, 9000, 25_000]):
        yb, s = c.apply(block, 1e-4, s)
        parts.append(yb)
    np.testing.assert_allclose(np.concatenate(parts), y_one, rtol=0, atol=1e-12)
    np.testing.assert_allclose(s, s_one, rtol=0, atol=1e-12)


def test_creep_state_space_is_the_same_operator():
    rng = np.random.default_rng(4)
    c = Creep(0.04, 1e-2, 1e2, per_decade=3)
    dt = 3e-3
    a, b, cc, d = c.state_space(dt)
    k = c.gains.size
    assert a.shape == (k, k) and b.shape == (k, 1) and cc.shape == (1, k) and d.shape == (1, 1)
    u = rng.standard_normal(3000)
    x = rng.standard_normal(k)
    y_ss = np.empty(u.size)
    xs = x.copy()
    for i, ui in enumerate(u):
        y_ss[i] = (cc @ xs)[0] + d[0, 0] * ui
        xs = a @ xs + b[:, 0] * ui
    y, state = c.apply(u, dt, state=x)
    np.testing.assert_allclose(y, y_ss, rtol=0, atol=1e-12)
    np.testing.assert_allclose(state, xs, rtol=0, atol=1e-12)  # the state is the elements' outputs
    # DC gain of the discrete model equals the operator's
    dc = (cc @ np.linalg.solve(np.eye(k) - a, b) + d)[0, 0]
    assert dc == pytest.approx(c.static_gain, rel=1e-9)


def test_creep_with_zero_gamma_is_the_identity():
    c = Creep(0.0, 1.0, 1e3)
    u = np.random.default_rng(0).standard_normal(1000)
    assert np.array_equal(c.apply(u, 1e-3)[0], u)


# -- speed --------------------------------------------------------------------------------------
def test_pi_speed_does_not_depend_on_a_per_sample_python_loop():
    """1.02 M noisy samples through a 10-threshold PI operator, against np.cumsum on the same
    array (this machine's speed drifts): ~15x cumsum measured; a per-sample (or per-reversal)
    Python loop would be > 1000x."""
    rng = np.random.default_rng(0)
    n = 1_020_000
    u = 45 * np.sin(np.arange(n) / 3000) + 0.2 * rng.standard_normal(n)
    op = PrandtlIshlinskii.from_loop_width(10, 100.0, n=11)

    def best(f, repeats=3):
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            f()
            times.append(time.perf_counter() - t0)
        return min(times)

    t_ref = best(lambda: np.cumsum(u), 5)
    t_pi = best(lambda: op.apply(u))
    assert t_pi < 60 * t_ref, f"PI {t_pi * 1e3:.1f} ms vs cumsum {t_ref * 1e3:.2f} ms"

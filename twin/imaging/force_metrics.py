"""What the tip did along a scan: its force, where it left the surface, how fast the image's edges rise.

Computed from an acquisition (:class:`twin.imaging.stages.Acquisition`) and the sample's
tip-convolved height under the tip (:func:`twin.model.samples.height_under_tip_nm`), for
constant height (z = 0) and constant force alike:

* **tip force** (nN): the lever's spring force k d, what the deflection signal measures (the
  lever's inertia is negligible in contact: its mode is at 13 kHz);
* **contact loss**: the apex above the surface under it (head + d - (h + z)) by more than
  :data:`OFF_SURFACE_NM`; an episode is a run of such samples, counted as *after a down-step*
  when the surface under the tip fell by more than half the step in the samples just before
  it (parachuting: the lever cannot follow the surface down until the z loop lifts it);
* **edge rise**: at each up-step of the surface under the tip (a rise through half the step
  height), the 10-90 % rise time of the image signal (the height in constant-force mode, the
  deflection at constant height) and the distance the tip travelled meanwhile, against the
  image's pixel pitch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: how many samples of the worn radius along a scan go into ``summary.json`` (all go to the recording)
WEAR_SUMMARY_POINTS = 101
#: the apex is off the surface when it is this far above it (nm): above the contact's sub-nm
#: penetration (~0.04 nm at 4 nN) and the noise of the twin's own integration
OFF_SURFACE_NM = 0.5


@dataclass
class TipRecord:
    """The tip along the scan, at the acquisition samples.

    Attributes
    ----------
    t_s : ndarray
        Sample times (s).
    height_nm : ndarray
        Tip-convolved sample height under the tip (nm), the sample's own (without z).
    z_nm : ndarray
        z extension (nm; zeros at constant height).
    apex_nm : ndarray
        Apex height (nm) in the frame of ``height_nm + z_nm``: head + deflection.
    signal_nm : ndarray
        The image signal (nm): the height (constant force) or the deflection (constant height).
    force_nN : ndarray
        Lever force k d (nN).
    speed_um_s : ndarray
        Tip speed over the sample (µm/s).
    step_nm : float
        The sample's step height (nm): the range of ``height_nm``.
    """

    t_s: np.ndarray
    height_nm: np.ndarray
    z_nm: np.ndarray
    apex_nm: np.ndarray
    signal_nm: np.ndarray
    force_nN: np.ndarray
    speed_um_s: np.ndarray
    step_nm: float

    @property
    def gap_nm(self) -> np.ndarray:
        """Apex above the surface under it (nm; <= 0 in contact)."""
        return self.apex_nm - (self.height_nm + self.z_nm)


def tip_record(acq, cfg, sample=None) -> TipRecord:
    """The :class:`TipRecord` of an acquisition.

    Parameters
    ----------
    acq : twin.imaging.stages.Acquisition
        The samples (the frame's, or all).
    cfg : twin.core.parameters.StageConfig
        The stage (the lever and the sample).
    sample : object, optional
        The built sample (default built from ``cfg``).
    """
    from twin.model.samples import build_sample, height_under_tip_nm
    from twin.model.tips import build_tip

    sample = sample if sample is not None else build_sample(cfg)
    xy = acq.true_um
    h = np.asarray(height_under_tip_nm(sample, -xy[:, 0], -xy[:, 1], build_tip(cfg.tip)), dtype=float)
    z = -np.asarray(acq.height_nm, dtype=float) if acq.height_nm is not None else np.zeros(len(h))
    defl = np.asarray(acq.tip_nm, dtype=float)  # the tip's own deflection (the reading's with one lever mode)
    signal = acq.height_nm if acq.height_nm is not None else np.asarray(acq.deflection_nm, dtype=float)
    v = np.gradient(xy, acq.t_s, axis=0) if len(acq.t_s) > 1 else np.zeros_like(xy)
    return TipRecord(
        t_s=np.asarray(acq.t_s, dtype=float),
        height_nm=h,
        z_nm=z,
        apex_nm=-cfg.lever.preload_nm + defl,
        signal_nm=np.asarray(signal, dtype=float),
        force_nN=cfg.lever.k_n_per_m * defl,
        speed_um_s=np.hypot(v[:, 0], v[:, 1]),
        step_nm=float(np.ptp(h)) if len(h) else 0.0,
    )


def tip_wear(acq, cfg, sample=None) -> tuple[np.ndarray, dict]:
    """The apex radius along the scan as ``tip.wear`` blunts it (:func:`twin.model.wear.radius_along_scan`),
    and its summary: the load is the lever's force plus the DMT adhesion where the apex touches
    (within :data:`OFF_SURFACE_NM`), the distance the tip's path over the sample. The frame is
    imaged with the tip it started with (the growth within a frame is reported, not fed back).

    Parameters
    ----------
    acq : twin.imaging.stages.Acquisition
        The samples.
    cfg : twin.core.parameters.StageConfig
        The stage (``tip.*``, ``contact.surface_energy_j_per_m2``).
    sample : object, optional
        The built sample.

    Returns
    -------
    (ndarray, dict)
        The radius (nm) at every sample, and ``along_scan`` (the radius at :data:`WEAR_SUMMARY_POINTS`
        times, ``t_s`` and ``radius_nm``), ``start_radius_nm``, ``end_radius_nm``,
        ``growth_nm``, ``sliding_distance_um``, ``load_work_nN_um``, ``mean_load_nN``,
        ``worn_volume_nm3``, ``wear_coefficient``, ``hardness_gpa``, ``frames_per_nm``.
    """

    from twin.model.contact import dmt_pull_off_nN
    from twin.model.tips import build_tip
    from twin.model.wear import archard_volume_nm3, radius_along_scan

    rec = tip_record(acq, cfg, sample)
    tip = build_tip(cfg.tip)
    c = cfg.tip.resolved()
    contact = rec.gap_nm <= OFF_SURFACE_NM
    adhesion = dmt_pull_off_nN(tip.apex_radius_nm, cfg.contact.surface_energy_j_per_m2)
    radius, slid, work = radius_along_scan(
        tip.apex_radius_nm,
        tip.half_angle_deg,
        rec.t_s,
        rec.force_nN + adhesion,
        rec.speed_um_s,
        contact,
        c.wear_coefficient,
        c.wear_hardness_gpa,
    )
    growth = float(radius[-1] - radius[0]) if len(radius) else 0.0
    pick = np.unique(np.linspace(0, max(len(radius) - 1, 0), min(len(radius), WEAR_SUMMARY_POINTS)).astype(int))
    return radius, {
        "along_scan": {"t_s": rec.t_s[pick].tolist(), "radius_nm": radius[pick].tolist()},
        "start_radius_nm": float(radius[0]) if len(radius) else tip.apex_radius_nm,
        "end_radius_nm": float(radius[-1]) if len(radius) else tip.apex_radius_nm,
        "growth_nm": growth,
        "sliding_distance_um": float(slid[-1]) if len(slid) else 0.0,
        "load_work_nN_um": float(work[-1]) if len(work) else 0.0,
        "mean_load_nN": float(work[-1] / slid[-1]) if len(slid) and slid[-1] > 0 else 0.0,
        "worn_volume_nm3": float(archard_volume_nm3(work[-1], c.wear_coefficient, c.wear_hardness_gpa))
        if len(work)
        else 0.0,
        "wear_coefficient": c.wear_coefficient,
        "hardness_gpa": c.wear_hardness_gpa,
        "frames_per_nm": 1.0 / growth if growth > 0 else None,
    }


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) index ranges of the True runs of ``mask``."""
    m = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]]).astype(np.int8)
    d = np.diff(m)
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def contact_loss(rec: TipRecord, look_back: int = 20) -> dict:
    """Where and how long the tip left the surface.

    Parameters
    ----------
    rec : TipRecord
        The tip along the scan.
    look_back : int
        Samples before an episode searched for a down-step.

    Returns
    -------
    dict
        ``off_surface_fraction`` (of the samples), ``lift_offs`` (episodes),
        ``lift_offs_after_down_steps``, ``longest_off_us`` and ``max_gap_nm``.
    """
    gap = rec.gap_nm
    off = gap > OFF_SURFACE_NM
    runs = _runs(off)
    after_down = sum(
        1
        for a, _ in runs
        if a > 0 and np.max(rec.height_nm[max(0, a - look_back) : a + 1]) - rec.height_nm[a] > 0.5 * rec.step_nm
    )
    dt = float(np.median(np.diff(rec.t_s))) if len(rec.t_s) > 1 else 0.0
    return {
        "off_surface_fraction": float(np.mean(off)) if len(off) else 0.0,
        "lift_offs": len(runs),
        "lift_offs_after_down_steps": int(after_down),
        "longest_off_us": max((b - a for a, b in runs), default=0) * dt * 1e6,
        "max_gap_nm": float(np.max(gap)) if len(gap) else 0.0,
    }


def up_steps(height_nm) -> np.ndarray:
    """Indices where the surface under the tip steps up: the tip-convolved height rising through
    half its range (the first sample at or above it).

    Parameters
    ----------
    height_nm : array_like, shape (n,)
        The tip-convolved height under the tip (nm) along the scan.
    """
    h = np.asarray(height_nm, dtype=float)
    if len(h) < 2:
        return np.empty(0, dtype=np.int64)
    half = np.min(h) + np.ptp(h) / 2
    return np.flatnonzero((h[:-1] < half) & (h[1:] >= half)) + 1


def _crossing(y: np.ndarray, level: float, start: int, stop: int) -> float:
    """First fractional index in [start, stop) where ``y`` reaches ``level`` from below (nan if none)."""
    seg = y[start:stop]
    idx = np.flatnonzero(seg >= level)
    if len(idx) == 0:
        return float("nan")
    i = start + int(idx[0])
    if i == 0 or y[i - 1] >= level:
        return float(i)
    return i - 1 + (level - y[i - 1]) / (y[i] - y[i - 1])


def edge_rise(rec: TipRecord, pixel_pitch_um: float, window: int = 400, before: int = 30) -> dict:
    """The image signal's 10-90 % rise at the up-steps of the surface under the tip.

    An up-step is a rise of the sample's own height under the tip through half the step; the
    signal's level before it is the median of the ``before`` samples ending 5 samples ahead of
    it, and the 10 % and 90 % levels are that plus 0.1 and 0.9 step. The rise is searched
    while the tip stays on the top (at most ``window`` samples); an edge whose signal does not
    reach 90 % before the tip leaves the top is *not reached* (slower than any pixel).

    Parameters
    ----------
    rec : TipRecord
        The tip along the scan.
    pixel_pitch_um : float
        The image's pixel pitch (µm).
    window : int
        Samples after an edge searched for the rise, at most.
    before : int
        Samples of the level before an edge.

    Returns
    -------
    dict
        ``edges`` (up-steps measured), ``edges_not_reached`` (of them, the fraction whose
        signal never reached 90 % on the top), ``rise_time_us`` and ``rise_distance_nm``
        (medians over the reached ones), ``truth_rise_distance_nm`` (the same of the
        tip-convolved truth: the tip's own rounding), ``rise_pixels`` (median rise distance
        over the pixel pitch) and ``edges_slower_than_a_pixel`` (fraction of all edges whose
        rise distance exceeds one pixel, the not reached included).
    """
    h, y, step = rec.height_nm, rec.signal_nm, rec.step_nm
    nan = float("nan")
    out = {
        "edges": 0,
        "edges_not_reached": nan,
        "rise_time_us": nan,
        "rise_distance_nm": nan,
        "truth_rise_distance_nm": nan,
        "rise_pixels": nan,
        "edges_slower_than_a_pixel": nan,
    }
    if step <= 0 or len(h) < before + 10:
        return out
    half = np.min(h) + step / 2
    ups = up_steps(h)
    dt = float(np.median(np.diff(rec.t_s)))
    times, dists, truth, missed = [], [], [], 0
    for i in ups:
        a0, a1 = i - 5 - before, i - 5
        if a0 < 0:
            continue
        below = np.flatnonzero(h[i : min(len(h), i + window)] < half)
        stop = i + int(below[0]) if len(below) else min(len(h), i + window)  # the tip leaves the top here
        rise = {}
        for key, series in (("signal", y), ("truth", h)):
            base = float(np.median(series[a0:a1]))
            j10 = _crossing(series, base + 0.1 * step, a1, stop)
            j90 = _crossing(series, base + 0.9 * step, a1, stop)
            if np.isfinite(j10) and np.isfinite(j90):
                rise[key] = (j90 - j10) * dt
        if "truth" not in rise:
            continue  # the top is too narrow here for the truth itself to rise: not an edge to measure
        truth.append(rise["truth"] * rec.speed_um_s[i] * 1e3)
        if "signal" in rise:
            times.append(rise["signal"])
            dists.append(rise["signal"] * rec.speed_um_s[i] * 1e3)
        else:
            missed += 1
    n = len(truth)
    if n == 0:
        return out
    pixel_nm = pixel_pitch_um * 1e3
    slower = (int(np.count_nonzero(np.array(dists) > pixel_nm)) + missed) / n
    out.update(
        edges=n,
        edges_not_reached=missed / n,
        truth_rise_distance_nm=float(np.median(truth)),
        edges_slower_than_a_pixel=slower,
    )
    if times:
        out.update(
            rise_time_us=float(np.median(times)) * 1e6,
            rise_distance_nm=float(np.median(dists)),
            rise_pixels=float(np.median(dists)) / pixel_nm,
        )
    return out

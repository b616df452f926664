"""Benchmark: a user's own fine height map against the box grating, and the probe collision against the sphere.

The map is made here, by code independent of the twin: 14 worm-like chains (a persistence of ~50
nm, Gaussian cross-section) 2 nm high on a flat floor, 512 x 512 pixels of 0.85 nm (435 nm), as
an AFM image of DNA on mica. Measured in one run:

- the paper-size scan of it (CAV 5 Hz, 512 curves, r = 0.18 µm: 51.1 s simulated) with the
  default lever pass (``auto``: the quasi-static pass on the map's surface, checked in MuJoCo)
  against the box grating's paper-size image (CAV 5 Hz, 512 curves, r = 6 µm), as real-time
  factors (simulated s per wall s), and the same for a shorter scan of each (CAV 10 Hz, 64
  curves: 6.4 s simulated);
- a short scan of it (CAV 10 Hz, 3 curves: 0.1 s) with every microsecond stepped, the tip's
  sphere on the map's prisms (``sample.collision = "sphere"``, run once: it is the slow one)
  against the one-pixel probe on the dilated map (``"probe"``), and the quasi-static pass on the
  same scan against the probe's dense one;
- the same short scan, the 10 Hz 64-curve scan and the guide's quick example (below) with every
  microsecond stepped and the tip on one face, the tangent plane of the tip-convolved surface
  (``imaging.lever_contact = "one"``: no prisms sharing the load), against the default pass:
  images and SSIM;
- the guide's quick height-map example (``docs/guide/samples.md``: ``bumps.npy``, 10 nm bumps at
  11.7 nm pixels, ``--quick``) as it ran before the collision and the pass for any sample (the
  sphere on the map's prisms, every microsecond stepped) against the default (``auto``), and
  their images against each other.

    python benchmarks/bench_heightmap.py
"""

from __future__ import annotations

import dataclasses
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np

import _common  # noqa: F401  (puts the source checkout on sys.path)
from _common import Bench, best_of, interleaved

#: the map: pixels a side, pixel (nm), chains, steps per chain, height (nm)
PIXELS, PIXEL_NM, CHAINS, STEPS, HEIGHT_NM = 512, 0.85, 14, 900, 2.0


def dna_like_map(seed: int = 7) -> np.ndarray:
    """Worm-like chains on a flat floor (nm), row 0 at the lowest y: random walks of 0.5-pixel steps
    whose direction diffuses, drawn into the grid and blurred to a ~2.4 nm wide cross-section."""
    from scipy.ndimage import gaussian_filter

    rng = np.random.default_rng(seed)
    img = np.zeros((PIXELS, PIXELS))
    for _ in range(CHAINS):
        p = rng.uniform(0, PIXELS, 2)
        a = rng.uniform(0, 2 * np.pi)
        for _ in range(STEPS):
            a += rng.normal(0, 0.08)
            p = p + 0.5 * np.array([np.cos(a), np.sin(a)])
            img[int(p[1]) % PIXELS, int(p[0]) % PIXELS] = 1.0
    img = gaussian_filter(img, 1.2)
    return HEIGHT_NM * img / img.max()


def main(argv=None) -> int:
    from twin.core.parameters import StageConfig
    from twin.imaging import ImagingConfig
    from twin.imaging.entry import image
    from twin.imaging.settings import QUICK
    from twin.model.samples import with_sample

    b = Bench("bench_heightmap", __doc__)
    a = b.parse(argv)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "chains.npy"
        np.save(path, dna_like_map())
        bumps = Path(tmp) / "bumps.npy"
        y, x = np.mgrid[0:600, 0:600]  # the guide's own line (docs/guide/samples.md)
        np.save(bumps, 10 * (np.sin(x / 30) * np.sin(y / 30) > 0.5))
        size_um = PIXELS * PIXEL_NM * 1e-3

        def map_cfg(collision):
            return with_sample(
                StageConfig(), "heightmap", {"path": str(path), "size_um": size_um, "collision": collision}
            )

        s_short = ImagingConfig(freq_hz=10.0, curves=3, radius_um=0.18)
        s_paper = ImagingConfig(freq_hz=5.0, curves=512, radius_um=0.18)
        s_box = ImagingConfig(freq_hz=5.0, curves=512)
        s_map_10 = ImagingConfig(freq_hz=10.0, curves=64, radius_um=0.18)
        s_box_10 = ImagingConfig(freq_hz=10.0, curves=64)
        dense = dataclasses.replace(s_short, lever_stepping="dense")
        s_quick = dataclasses.replace(ImagingConfig(), **QUICK)
        bumps_cfg = with_sample(StageConfig(), "heightmap", {"path": str(bumps), "size_um": 7.0})
        bumps_before = with_sample(
            StageConfig(), "heightmap", {"path": str(bumps), "size_um": 7.0, "collision": "sphere"}
        )

        def scan(cfg, s):
            return lambda: image(stage=cfg, settings=s)

        m = interleaved(
            {
                "map, paper-size, auto": scan(map_cfg("auto"), s_paper),
                "box grating, paper-size": scan(StageConfig(), s_box),
                "map, 10 Hz 64 curves, auto": scan(map_cfg("auto"), s_map_10),
                "box grating, 10 Hz 64 curves": scan(StageConfig(), s_box_10),
                "map, short, probe, dense": scan(map_cfg("probe"), dense),
                "map, short, auto": scan(map_cfg("probe"), s_short),
                "guide's bumps, quick, auto": scan(bumps_cfg, s_quick),
                "guide's bumps, quick, sphere, dense": scan(
                    bumps_before, dataclasses.replace(s_quick, lever_stepping="dense")
                ),
            },
            a.repeat,
        )
        m["map, short, sphere, dense"] = best_of("map, short, sphere, dense", scan(map_cfg("sphere"), dense), 1)
        one = {"lever_stepping": "dense", "lever_contact": "one"}
        m["map, short, one contact, dense"] = best_of(
            "map, short, one contact, dense", scan(map_cfg("probe"), dataclasses.replace(s_short, **one)), 1
        )
        m["guide's bumps, quick, one contact, dense"] = best_of(
            "guide's bumps, quick, one contact, dense", scan(bumps_cfg, dataclasses.replace(s_quick, **one)), 1
        )
        m["map, 10 Hz 64 curves, one contact, dense"] = best_of(
            "map, 10 Hz 64 curves, one contact, dense", scan(map_cfg("auto"), dataclasses.replace(s_map_10, **one)), 1
        )
        # the images' SSIM against the truth, while the maps' files are there
        ssims = {
            name: float(m[name].value.quality()["planned"]["ssim"])
            for name in (
                "guide's bumps, quick, auto",
                "guide's bumps, quick, one contact, dense",
                "guide's bumps, quick, sphere, dense",
                "map, 10 Hz 64 curves, auto",
                "map, 10 Hz 64 curves, one contact, dense",
            )
        }
    for meas in m.values():
        b.add(meas)

    def rtf(name):
        return float(m[name].value[0].t_total_s) / m[name].wall_s

    physics = StageConfig().physics
    per_tick = round(1e6 / (physics.fs_hz * physics.contact_dt_us))  # the lever pass's physics steps a tick

    def lever_us_per_step(name):
        traj, _, _, info = m[name].value
        return info["lever_wall_s"] / (len(traj.t_s) * per_tick) * 1e6

    used = m["map, paper-size, auto"].value[3]
    ratio = rtf("map, paper-size, auto") / rtf("box grating, paper-size")
    b.target(
        "real-time factor, map (paper-size) / box grating (paper-size)",
        ">= 1/3",
        f"{ratio:.3g}",
        ratio >= 1 / 3,
        f"{rtf('map, paper-size, auto'):.3g} / {rtf('box grating, paper-size'):.3g}; the map's pass: "
        f"{used.get('lever_stepping_used')}",
    )
    short_ratio = rtf("map, 10 Hz 64 curves, auto") / rtf("box grating, 10 Hz 64 curves")
    b.target(
        "real-time factor, map / box grating, CAV 10 Hz, 64 curves",
        ">= 1/3",
        f"{short_ratio:.3g}",
        short_ratio >= 1 / 3,
        f"{rtf('map, 10 Hz 64 curves, auto'):.3g} / {rtf('box grating, 10 Hz 64 curves'):.3g}; the map's pass: "
        f"{m['map, 10 Hz 64 curves, auto'].value[3].get('lever_stepping_used')}",
    )
    before = rtf("map, short, sphere, dense") / rtf("box grating, 10 Hz 64 curves")
    b.target(
        "real-time factor before: the map, the sphere on the field, every step / box grating (10 Hz, 64 curves)",
        "information",
        f"{before:.2g}",
        None,
        f"{rtf('map, short, sphere, dense'):.3g} / {rtf('box grating, 10 Hz 64 curves'):.3g}: the map's short scan "
        "(CAV 10 Hz, 3 curves) as it ran before the probe and the surface passes",
    )
    probe, sphere = lever_us_per_step("map, short, probe, dense"), lever_us_per_step("map, short, sphere, dense")
    b.target(
        "dense lever pass per physics step, sphere / probe",
        "information",
        f"{sphere / probe:.1f}x",
        None,
        f"{sphere:.0f} / {probe:.0f} µs; one contact: {lever_us_per_step('map, short, one contact, dense'):.0f} µs "
        "(one thread, in Python)",
    )

    def diff_nm(x, y):
        dx, dy = m[x].value[2].deflection_nm, m[y].value[2].deflection_nm
        d = (dx - dy)[len(dx) // 10 :]  # after the landing
        return float(d.mean()), float(np.sqrt(np.mean(d**2)))

    def diff(x, y):
        return "{:.3g} / {:.3g} nm".format(*diff_nm(x, y))

    b.target(
        "image, probe - sphere (dense): mean / rms",
        "information",
        diff("map, short, probe, dense", "map, short, sphere, dense"),
        None,
    )
    short = m["map, short, auto"].value[3]
    b.target(
        "image, dense - quasi-static (probe): mean / rms",
        "information",
        diff("map, short, probe, dense", "map, short, auto"),
        None,
        f"the pass: {short.get('lever_stepping_used')}; its check's contact sharing "
        f"{(short.get('quasi_static') or {}).get('contact_sharing_nm', float('nan')):.3g} nm",
    )
    quick_now, quick_before = m["guide's bumps, quick, auto"], m["guide's bumps, quick, sphere, dense"]
    quick_speedup = quick_before.wall_s / quick_now.wall_s
    b.target(
        "the guide's quick height-map scan, before / now (wall)",
        ">= 5x",
        f"{quick_speedup:.2g}x",
        quick_speedup >= 5,
        f"the scan itself (twin.image), imports excluded; now: {quick_now.value[3].get('lever_stepping_used')}",
    )
    one_rms = diff_nm("map, short, one contact, dense", "map, short, auto")[1]
    b.target(
        "image, one contact (dense) - quasi-static: mean / rms",
        "rms <= 0.05 nm",
        diff("map, short, one contact, dense", "map, short, auto"),
        one_rms <= 0.05,
        "the short scan; the height field's prisms (probe, dense) against one contact: "
        + diff("map, short, probe, dense", "map, short, one contact, dense"),
    )

    map_ssim, map_ssim_one = ssims["map, 10 Hz 64 curves, auto"], ssims["map, 10 Hz 64 curves, one contact, dense"]
    map_rms = diff_nm("map, 10 Hz 64 curves, one contact, dense", "map, 10 Hz 64 curves, auto")[1]
    b.target(
        "the chain map, CAV 10 Hz 64 curves: image, one contact (dense) - the default pass: rms",
        "rms <= 0.05 nm",
        diff("map, 10 Hz 64 curves, one contact, dense", "map, 10 Hz 64 curves, auto"),
        map_rms <= 0.05,
        f"the default: {m['map, 10 Hz 64 curves, auto'].value[3].get('lever_stepping_used')}; the whole scan",
    )
    b.target(
        "the chain map, CAV 10 Hz 64 curves: SSIM, the default pass - one contact (dense)",
        "|difference| <= 0.01",
        f"{map_ssim - map_ssim_one:+.2g}",
        abs(map_ssim - map_ssim_one) <= 0.01,
        f"{map_ssim:.4f} / {map_ssim_one:.4f} against the truth",
    )
    ssim_before = ssims["guide's bumps, quick, sphere, dense"]
    ssim_now, ssim_one = ssims["guide's bumps, quick, auto"], ssims["guide's bumps, quick, one contact, dense"]
    b.target(
        "the guide's quick image: SSIM, quasi-static - one contact (dense)",
        "|difference| <= 0.01",
        f"{ssim_now - ssim_one:+.2g}",
        abs(ssim_now - ssim_one) <= 0.01,
        f"{ssim_now:.4f} / {ssim_one:.4f}; before (the sphere on the prisms, dense): "
        f"{ssim_before:.4f}; images, quasi-static - one contact: "
        + diff("guide's bumps, quick, auto", "guide's bumps, quick, one contact, dense"),
    )
    quick_rms = diff_nm("guide's bumps, quick, auto", "guide's bumps, quick, sphere, dense")[1]
    b.target(
        "the guide's quick height-map image, now - before: mean / rms",
        "rms <= 0.05 nm",
        diff("guide's bumps, quick, auto", "guide's bumps, quick, sphere, dense"),
        quick_rms <= 0.05,
        "the samples after the landing; the quasi-static pass's check: "
        f"{(quick_now.value[3].get('quasi_static') or {}).get('contact_sharing_max_nm', float('nan')):.3g} nm "
        "largest contact sharing",
    )
    b.numbers = {
        "sphere_over_probe": sphere / probe,
        "rtf_ratio": ratio,
        "rtf_ratio_short": short_ratio,
        "rtf_ratio_before": before,
        "quick_speedup": quick_speedup,
        "one_contact_minus_quasi_static_rms_nm": one_rms,
        "map_one_contact_minus_default_rms_nm": map_rms,
    }
    return b.finish()


if __name__ == "__main__":
    raise SystemExit(main())

"""Benchmark: the 13 reference images in two venvs, image by image, and the speed ratio.

The reference images are the default image (``scenarios/imaging.py``: CAV 30 Hz, 512 curves)
and the paper-size images of Figs. 15 (a)-(i) and 17 (a)-(c) (``scenarios/paper_figures.py``).
Give it the Python of two virtual environments that differ in a dependency (MuJoCo, say; both
run this source checkout):

    python benchmarks/bench_reference_images.py --python /tmp/mj41/bin/python --python .venv/bin/python

Each interpreter runs every scan once in a child process, through the public pipeline
(``twin.imaging.run_scan`` and ``form_images``), and saves its planned- and measured-position
images and the raw deflection samples. The report gives, per scan, the largest difference
between the two interpreters (0 is bit-identical) and the wall time of each. Rounds alternate
A, B, A, B, ... (``--repeat``), so a drift of the machine's speed hits both alike; the best
round per scan is kept and the speed ratio comes from these. ``--quick`` uses 32 curves.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _common  # noqa: F401  (puts the source checkout on sys.path)
from _common import Bench, load1, two_interpreters


def reference_scans(curves: int) -> dict:
    """``{name: ImagingConfig}`` of the 13 reference scans, as the scenarios configure them."""
    from scenarios.paper_figures import FIG15_CAV_HZ, FIG15_CLV_MM_S, FIG17_OPEN_HZ
    from twin.imaging import ImagingConfig

    scans = {"default": ImagingConfig(curves=curves)}
    for i, f in enumerate(FIG15_CAV_HZ):
        scans[f"fig15{'abcdef'[i]}"] = ImagingConfig(mode="cav", freq_hz=f, curves=curves)
    for i, v in enumerate(FIG15_CLV_MM_S):
        scans[f"fig15{'ghi'[i]}"] = ImagingConfig(mode="clv", v_mm_s=v, shaping="none", curves=curves)
    for i, f in enumerate(FIG17_OPEN_HZ):
        scans[f"fig17{'abc'[i]}"] = ImagingConfig(mode="cav", freq_hz=f, closed_loop=False, curves=curves)
    return scans


def child(curves: int, out_dir: str) -> dict:
    """Run every reference scan in this interpreter (``--child``); images to ``out_dir``."""
    import importlib.metadata as md
    import time

    import numpy as np

    from controllers.loops import ControllerSection
    from twin.core.parameters import StageConfig
    from twin.imaging import form_images, run_scan

    cfg = StageConfig()
    res = {
        "versions": {p: md.version(p) for p in ("mujoco", "rerun-sdk", "numpy", "scipy", "control")},
        "load1": load1(),
        "wall_s": {},
    }
    for name, s in reference_scans(curves).items():
        t0 = time.perf_counter()
        traj, _, acq, _ = run_scan(cfg, ControllerSection().controller, s, show_progress=False)
        res["wall_s"][name] = time.perf_counter() - t0
        images, _, _ = form_images(acq, traj, cfg)
        np.savez(
            Path(out_dir) / f"{name}.npz",
            planned=images["planned"],
            measured=images["measured"],
            deflection=acq.deflection_nm,
        )
    return res


def largest_difference(a: Path, b: Path) -> dict[str, float]:
    """Per array of two saved scans: the largest absolute difference (NaN where both are NaN)."""
    import numpy as np

    with np.load(a) as x, np.load(b) as y:
        out = {}
        for k in x.files:
            if x[k].shape != y[k].shape:
                out[k] = float("inf")
                continue
            d = np.abs(x[k] - y[k])
            both_nan = np.isnan(x[k]) & np.isnan(y[k])
            one_nan = np.isnan(x[k]) ^ np.isnan(y[k])
            out[k] = float("inf") if one_nan.any() else float(np.max(np.where(both_nan, 0.0, d), initial=0.0))
        return out


def main(argv=None) -> int:
    if argv is None:
        argv = sys.argv[1:]
    if argv[:1] == ["--child"]:
        print(json.dumps(child(int(argv[1]), argv[2])))
        return 0
    b = Bench("bench_reference_images", __doc__)
    a = two_interpreters(b, argv, "32 curves instead of the paper's 512")
    curves = 32 if a.quick else 512
    names = list(reference_scans(curves))
    runs: list[list[dict]] = [[], []]
    with tempfile.TemporaryDirectory() as tmp:
        dirs = [Path(tmp) / f"v{k}" for k in range(2)]
        for d in dirs:
            d.mkdir()
        for r in range(a.repeat):
            for k, exe in enumerate(a.python):
                p = subprocess.run(
                    [exe, __file__, "--child", str(curves), str(dirs[k])], capture_output=True, text=True
                )
                if p.returncode != 0:
                    print(p.stderr[-2000:], file=sys.stderr)
                    raise SystemExit(f"bench_reference_images: the child of {exe} failed")
                res = json.loads(p.stdout.strip().splitlines()[-1])
                runs[k].append(res)
                b.say(
                    f"round {r + 1}, {res['versions']} (load {res['load1']:.2f}): "
                    f"{sum(res['wall_s'].values()):.1f} s for {len(names)} scans"
                )
        diffs = {n: largest_difference(dirs[0] / f"{n}.npz", dirs[1] / f"{n}.npz") for n in names}
    best = [{n: min(x["wall_s"][n] for x in rs) for n in names} for rs in runs]
    va, vb = runs[0][0]["versions"], runs[1][0]["versions"]
    changed = {p: f"{va[p]} -> {vb[p]}" for p in va if va[p] != vb[p]}
    for n in names:
        d = diffs[n]
        b.target(
            f"{n}: largest difference (nm) planned / measured / samples",
            "information",
            " / ".join(f"{d[k]:.3g}" for k in ("planned", "measured", "deflection")),
            None,
            f"wall {best[0][n]:.2f} / {best[1][n]:.2f} s",
        )
    total = [sum(x.values()) for x in best]
    b.target(
        "all 13 scans: wall time A / B",
        "information",
        f"{total[0]:.2f} / {total[1]:.2f} s = {total[0] / total[1]:.3f}x",
        None,
        "> 1: B is faster",
    )
    identical = [n for n in names if all(v == 0.0 for v in diffs[n].values())]
    b.note(
        f"{', '.join(f'{p} {c}' for p, c in changed.items()) or 'same versions'}; {curves} curves; "
        f"bit-identical: {len(identical)} of {len(names)}; best of {a.repeat} rounds, alternated"
    )
    b.numbers = {"versions": [va, vb], "curves": curves, "differences_nm": diffs, "best_wall_s": best, "runs": runs}
    return b.finish()


if __name__ == "__main__":
    raise SystemExit(main())

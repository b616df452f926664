"""Benchmark: what a MuJoCo release gives this model, two installed versions in one run.

MuJoCo's release notes quote speed-ups averaged over *their* benchmark suite (4.1.0: ~1.4x on
x86-64). This script measures what they give afm-twin's models. Give it the Python of two
virtual environments that differ in their MuJoCo (both run this source checkout), e.g.

    python3 -m venv /tmp/mj401 && /tmp/mj401/bin/pip install -c constraints/tested.txt \\
        ".[imaging]" "mujoco==4.0.1" "mujoco-core==4.0.1" "mujoco-studio==4.0.1" \\
        "mujoco-studio-wasm==4.0.1"
    python benchmarks/bench_mujoco_versions.py --python /tmp/mj401/bin/python --python .venv/bin/python

Each round runs every workload once in each interpreter, one after the other in a child
process (A, B, A, B, ...), so a drift of the machine's speed hits both versions alike; the
best of ``--repeat`` rounds is kept per version and the ratios come from these. Workloads:

1. ``mj_step`` of the lever pass's model (reduced contact, tip resting on the floor; µs/step,
   best of 3 bursts of 50 000 steps);
2. ``mj_step`` of the scanner tier (RK4, one step per 50 µs tick; µs/step, likewise);
3. the paper-size Fig. 15 (a) scan through the public pipeline ``twin.imaging.run_scan``
   (CAV 5 Hz, 512 curves, event-driven lever pass on 2 threads): scanner loop and lever pass
   wall times. ``--quick`` uses 64 curves.

Each child also reports the largest difference of its image from the first interpreter's,
so the speed comparison states what changed in the numbers.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _common  # noqa: F401  (puts the source checkout on sys.path)
from _common import Bench, load1, two_interpreters

WORKLOADS = ("lever_step_us", "scanner_step_us", "scanner_loop_s", "lever_pass_s", "run_scan_s")


def child(curves: int, image_out: str) -> dict:
    """Measure every workload once in this interpreter (run as ``--child``)."""
    import mujoco
    import numpy as np

    from controllers.loops import ControllerSection
    from twin.imaging import ImagingConfig, form_images, run_scan
    from twin.sim.lever import reduced_contact_stage
    from twin.core.parameters import StageConfig
    from twin.model.stage import Stage

    cfg = StageConfig()
    out = {"mujoco": mujoco.__version__, "load1": load1()}
    lever = reduced_contact_stage(cfg, reach_um=6.1)
    lever.reset((1.0, 0.5))  # tip on the floor beside the centre pillar: one contact
    scanner = Stage(cfg, scene="scanner")
    scanner.reset((1.0, 0.5))
    for key, st, n in (("lever_step_us", lever, 50_000), ("scanner_step_us", scanner, 50_000)):
        mujoco.mj_step(st.model, st.data, nstep=1000)  # warm-up
        best = float("inf")
        for _ in range(3):  # best of 3 bursts
            t0 = time.perf_counter()
            mujoco.mj_step(st.model, st.data, nstep=n)
            best = min(best, (time.perf_counter() - t0) / n * 1e6)
        out[key] = best
    s = ImagingConfig(mode="cav", freq_hz=5.0, curves=curves, lever_stepping="events")
    t0 = time.perf_counter()
    traj, run, acq, info = run_scan(cfg, ControllerSection().controller, s, show_progress=False)
    out["run_scan_s"] = time.perf_counter() - t0
    out["scanner_loop_s"], out["lever_pass_s"] = info["scanner_wall_s"], info["lever_wall_s"]
    out["simulated_s"] = float(traj.t_total_s)
    images, _, _ = form_images(acq, traj, cfg)
    np.save(image_out, images["planned"])
    return out


def main(argv=None) -> int:
    if argv is None:
        argv = sys.argv[1:]
    if argv[:1] == ["--child"]:
        print(json.dumps(child(int(argv[1]), argv[2])))
        return 0
    b = Bench("bench_mujoco_versions", __doc__)
    a = two_interpreters(b, argv, "64 curves instead of the paper's 512")
    import numpy as np

    curves = 64 if a.quick else 512
    runs: list[list[dict]] = [[], []]
    with tempfile.TemporaryDirectory() as tmp:
        images = [str(Path(tmp) / f"image_{k}.npy") for k in range(2)]
        for r in range(a.repeat):
            for k, exe in enumerate(a.python):
                p = subprocess.run([exe, __file__, "--child", str(curves), images[k]], capture_output=True, text=True)
                if p.returncode != 0:
                    print(p.stderr[-2000:], file=sys.stderr)
                    raise SystemExit(f"bench_mujoco_versions: the child of {exe} failed")
                res = json.loads(p.stdout.strip().splitlines()[-1])
                runs[k].append(res)
                b.say(
                    f"round {r + 1}, MuJoCo {res['mujoco']} (load {res['load1']:.2f}): "
                    + ", ".join(f"{w} {res[w]:.3g}" for w in WORKLOADS)
                )
        diff = np.nanmax(np.abs(np.load(images[0]) - np.load(images[1])))
    best = [{w: min(x[w] for x in rs) for w in WORKLOADS} for rs in runs]
    va, vb = runs[0][0]["mujoco"], runs[1][0]["mujoco"]
    b.numbers = {"versions": [va, vb], "best": best, "runs": runs, "image_max_diff_nm": float(diff), "curves": curves}
    for w in WORKLOADS:
        ratio = best[0][w] / best[1][w]
        b.target(
            f"{w}: MuJoCo {va} / {vb}",
            "information",
            f"{best[0][w]:.4g} / {best[1][w]:.4g} = {ratio:.3f}x",
            None,
            "> 1: the second version is faster",
        )
    b.target("image difference (planned positions)", "information", f"{diff:.3g} nm", None)
    b.note(
        f"{curves} curves, {runs[0][0]['simulated_s']:.1f} s simulated; best of {a.repeat} rounds, "
        "run alternately in child processes"
    )
    return b.finish()


if __name__ == "__main__":
    raise SystemExit(main())

"""Run every benchmark one after the other, each with --json into one folder, and print a digest.

    python benchmarks/run_all.py                  # every benchmark (~5 min on 2 cores)
    python benchmarks/run_all.py --out bench-results --only mapping,sweep

Each benchmark's own output (target vs measured) is shown as it runs; the digest at the end
repeats every target row with its benchmark. The scaling table is also written as Markdown
(``scaling.md``); docs/make_results.py keeps the JSON for the validation page.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ORDER = [
    "step_cost",
    "mapping",
    "full_tier",
    "constant_force",
    "fast_tier",
    "scaling",
    "memory",
    "sweep",
    "piezo",
    "wait",
    "heightmap",
    "instrument",
    "tips",
    "physical_contact",
]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("bench-results"), help="folder for the JSON files")
    p.add_argument("--only", default=None, help=f"comma-separated subset of {','.join(ORDER)}")
    a = p.parse_args(argv)
    names = ORDER if not a.only else [n.strip() for n in a.only.split(",") if n.strip()]
    bad = set(names) - set(ORDER)
    if bad:
        p.error(f"unknown benchmark(s): {', '.join(sorted(bad))}")
    a.out.mkdir(parents=True, exist_ok=True)
    failed = []
    for name in names:
        cmd = [sys.executable, str(HERE / f"bench_{name}.py"), "--json", str(a.out / f"{name}.json")]
        if name == "scaling":
            cmd += ["--markdown", str(a.out / "scaling.md")]
        print(f"\n$ {' '.join(cmd)}", flush=True)
        t0 = time.perf_counter()
        r = subprocess.run(cmd)
        print(f"({name}: {time.perf_counter() - t0:.0f} s, exit {r.returncode})", flush=True)
        if r.returncode != 0:
            failed.append(name)
    print("\ndigest (target vs measured):")
    for name in names:
        f = a.out / f"{name}.json"
        if not f.exists():
            continue
        d = json.loads(f.read_text())
        for t in d["targets"]:
            met = {True: "yes", False: "NO", None: "-"}[t["met"]]
            print(f"  {name:10s} {t['name'][:60]:60s} {t['target'][:22]:22s} {t['measured'][:70]:70s} {met}")
    if failed:
        print(f"failed: {', '.join(failed)}")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Benchmark 3: spiral -> raster mapping (twin.imaging.mapping).

Targets: a 2.5 M-sample spiral -> 512 x 512 index in <= 0.5 s; applying the index to
a sample stream at >= 50 M samples/s.

The spiral is the paper's CAV scan (r = 6 µm, 512 curves, 5 Hz) sampled at 50 kHz: 2.56 M
samples. Measured (best of ``--repeat``, load average recorded):

* ``raster_map``: building the nearest-sample index of the 512 x 512 grid (cKDTree);
* ``RasterMap.apply`` on the whole stream (one channel, and 4 channels at once): samples of the
  stream per second of apply;
* streaming: the image refreshed after every block of ``--block`` samples while the scan runs,
  (a) by ``apply`` on the growing prefix and (b) by :class:`twin.imaging.mapping.StreamImage`
  (``RasterMap.stream()``: writes only the pixels whose sample arrived in the block; what the
  imaging run's progressive image uses), with the two final images compared.

Examples:
    python benchmarks/bench_mapping.py
    python benchmarks/bench_mapping.py --fs-hz 100000 --repeat 5
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np

import _common  # noqa: F401  (puts the source checkout on sys.path)
from _common import Bench, best_of


def main(argv=None) -> int:
    b = Bench("bench_mapping", __doc__)
    p = b.parser
    p.add_argument("--fs-hz", type=float, default=50_000.0, help="sampling rate (Hz, default 50000: 2.56 M samples)")
    p.add_argument("--curves", type=int, default=512, help="curves = image lines (default 512)")
    p.add_argument("--freq-hz", type=float, default=5.0, help="CAV frequency (Hz, default 5)")
    p.add_argument("--block", type=int, default=20_000, help="streaming block (samples, default 20000)")
    b.parser.set_defaults(repeat=5)
    a = b.parse(argv)

    from twin.scan import patterns as scan
    from twin.imaging.mapping import raster_map

    traj = scan.cav_spiral(6.0, a.curves, 2 * math.pi * a.freq_hz, a.fs_hz)
    n = len(traj.x_um)
    b.say(
        f"CAV spiral r = 6 µm, {a.curves} curves, {a.freq_hz:g} Hz at {a.fs_hz:g} Hz: {n} samples, grid "
        f"{a.curves} x {a.curves}"
    )
    m_map = b.add(
        best_of(
            "raster_map (index of the grid)",
            lambda: raster_map(traj.x_um, traj.y_um, traj.radius_um, traj.pitch_um),
            a.repeat,
        )
    )
    rm = m_map.value
    rng = np.random.default_rng(0)
    samples = rng.normal(size=n)
    four = rng.normal(size=(n, 4))
    m_apply = b.add(best_of("apply, 1 channel, whole stream", lambda: rm.apply(samples), max(a.repeat, 5)))
    m_apply4 = b.add(best_of("apply, 4 channels, whole stream", lambda: rm.apply(four), max(a.repeat, 5)))
    blocks = [(k, min(n, k + a.block)) for k in range(0, n, a.block)]

    def prefix_stream():
        img = None
        for _, hi in blocks:
            img = rm.apply(samples[:hi])
        return img

    def incremental_stream():
        st = rm.stream()
        for lo, hi in blocks:
            st.extend(samples[lo:hi])
        return st.image

    m_pre = b.add(
        best_of(
            f"streaming, apply on the prefix after each of {len(blocks)} blocks", prefix_stream, max(1, a.repeat // 2)
        )
    )
    m_inc = b.add(best_of("streaming, StreamImage.extend per block", incremental_stream, a.repeat))
    same = np.array_equal(np.nan_to_num(m_pre.value, nan=-1e300), np.nan_to_num(m_inc.value, nan=-1e300))
    b.say(
        f"incremental image == prefix-apply image: {same}; mapped pixels {rm.n_pixels_inside}; "
        f"E_maprms {rm.error_rms_nm:.1f} nm (pitch {traj.pitch_um * 1e3:.1f} nm)"
    )
    thr = n / m_apply.wall_s
    thr4 = n / m_apply4.wall_s
    thr_pre = n / m_pre.wall_s
    thr_inc = n / m_inc.wall_s
    b.numbers.update(
        {
            "n_samples": n,
            "index_s": m_map.wall_s,
            "apply_s": m_apply.wall_s,
            "apply_samples_per_s": thr,
            "apply4_samples_per_s": thr4,
            "stream_prefix_samples_per_s": thr_pre,
            "stream_incremental_samples_per_s": thr_inc,
            "incremental_equal": bool(same),
            "blocks": len(blocks),
        }
    )
    b.target(
        f"index of {n / 1e6:.2f} M samples -> {a.curves}x{a.curves}",
        "<= 0.5 s",
        f"{m_map.wall_s:.3f} s (CPU {m_map.cpu_s:.3f} s)",
        m_map.wall_s <= 0.5,
    )
    b.target(
        "apply to the stream (1 channel)",
        ">= 50 M samples/s",
        f"{thr / 1e6:.0f} M samples/s ({m_apply.wall_s * 1e3:.2f} ms)",
        thr >= 50e6,
    )
    b.target("apply to the stream (4 channels)", ">= 50 M samples/s", f"{thr4 / 1e6:.0f} M samples/s", thr4 >= 50e6)
    b.target(
        f"streaming: image refreshed after every {a.block} samples (StreamImage)",
        ">= 50 M samples/s",
        f"{thr_inc / 1e6:.0f} M samples/s",
        thr_inc >= 50e6 and same,
        "same final image as apply" if same else "IMAGES DIFFER from apply",
    )
    b.target(
        "  same by apply on the growing prefix",
        "(reference)",
        f"{thr_pre / 1e6:.1f} M samples/s",
        None,
        "every pixel redrawn after every block",
    )
    b.note(
        f"load average during the timings: {min(r.load1 for m in b.measurements for r in m.runs):.2f}-"
        f"{max(r.load1 for m in b.measurements for r in m.runs):.2f} on {b.machine['nproc']} CPUs"
    )
    return b.finish()


if __name__ == "__main__":
    raise SystemExit(main())

"""Demo recording for docs/viewer.png: an open-loop CAV spiral on the full stage tier.

Usage: python docs/viewer_demo.py OUT_DIR   (writes OUT_DIR/recording.rrd in ~10 s), then
docs/viewer_screenshot.sh OUT_DIR/recording.rrd docs/viewer.png

The reconstructed image is the lever deflection (minus its minimum) binned at the sensor
positions -- an open-loop, constant-height picture, good enough to show the layout.
"""
import sys
import time

import numpy as np

from twin.parameters import StageConfig
from twin.stage import Stage
from twin.grating import Grating
from twin.scan import cav_spiral
from twin.recording import Recorder
out = sys.argv[1]
cfg = StageConfig()
fs = cfg.physics.fs_hz
traj = cav_spiral(radius_um=5.0, curves=60, omega_rad_s=2*np.pi*30, fs_hz=fs)
ref = traj.xy_um
stage = Stage(cfg, tier="full")
u = ref / np.array([cfg.scanner.x.gain_um_per_v, cfg.scanner.y.gain_um_per_v])
t0 = time.perf_counter()
res = stage.simulate_open_loop(u)
print("sim", time.perf_counter()-t0, len(res.t_s))
g = Grating(cfg.grating)
h = res.deflection_nm - np.nanmin(res.deflection_nm)
rec = Recorder.for_run("afm-twin-demo", out)
rec.log_config({"demo": "open-loop CAV spiral, full tier; image = deflection - min", "radius_um": 5.0, "curves": 60, "f_hz": 30, "fs_hz": fs})
rec.log_trajectory("trajectory/planned", ref)
N = 64; ext = 5.0
def grid(xy, v):
    ix = np.clip(((xy[:,0] + ext) / (2*ext) * N).astype(int), 0, N-1)
    iy = np.clip(((ext - xy[:,1]) / (2*ext) * N).astype(int), 0, N-1)
    s = np.zeros((N,N)); c = np.zeros((N,N))
    np.add.at(s, (iy, ix), v); np.add.at(c, (iy, ix), 1)
    with np.errstate(invalid="ignore"): return s / c
xs = np.linspace(-ext, ext, N); X, Y = np.meshgrid(xs, -xs)
rec.log_image("image/truth", g.height_under_tip_nm(X, Y))
n = len(res.t_s); blk = 2000
S = np.zeros((N,N)); C = np.zeros((N,N))
err = np.hypot(*(ref[:n] - res.true_um).T)
for k, a in enumerate(range(0, n, blk)):
    b = min(n, a+blk)
    ch = {"scanner/reference/x": ref[a:b,0], "scanner/reference/y": ref[a:b,1],
          "scanner/sensor/x": res.sensor_um[a:b,0], "scanner/sensor/y": res.sensor_um[a:b,1],
          "scanner/true/x": res.true_um[a:b,0], "scanner/true/y": res.true_um[a:b,1],
          "scanner/voltage/x": res.u_v[a:b,0], "scanner/voltage/y": res.u_v[a:b,1],
          "scanner/error/radial": err[a:b], "probe/deflection": res.deflection_nm[a:b]}
    rec.stream_block(res.t_s[a:b], np.arange(a,b), ch, paths={"trajectory/measured": res.sensor_um[a:b]})
    xy = res.sensor_um[a:b]
    ix = np.clip(((xy[:,0] + ext) / (2*ext) * N).astype(int), 0, N-1)
    iy = np.clip(((ext - xy[:,1]) / (2*ext) * N).astype(int), 0, N-1)
    np.add.at(S, (iy, ix), h[a:b]); np.add.at(C, (iy, ix), 1)
    if k % 2 == 0 or b == n:
        with np.errstate(invalid="ignore"): img = S / C
        rec.log_image("image/reconstructed", img, res.t_s[b-1], sample=b-1, value_range=(0, cfg.grating.height_nm))
rec.close()
print("done", rec.path, n)

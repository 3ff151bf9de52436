# The device under 240 linear samples of 1/60 s, joined against restarting, vs the matrix exponential.
# Columns: case rtol | joined: steps restarts joined error error/rtol | restarting: the same.
# PYTHONPATH=src:tests python benchmarks/results/solve-join/device_series.py
import numpy as np, kelvinnet as kn, sys
sys.path.insert(0, "tests")
import kelvinnet.solvers.ida as ida
from test_stepper_dynamic import _device_system, _exact_frames, DEVICES, _spec
from references import rel_err
dt = 1/60; n = 240
tk = np.arange(n+1)*dt; fk = 0.5*(1-np.cos(np.pi*tk)) + 0.2*np.sin(7*tk)
frames = list(zip(fk[:-1], fk[1:]))
for case,(m,c) in DEVICES.items():
    A,B = _device_system(m,c); z = _exact_frames(A,B,frames,dt)
    sc = kn.Scene(kn.device(), _spec(), kn.Table(tk, fk), t_end=tk[-1], mass=m, damping=c)
    for r in (1e-5,1e-6,1e-7,1e-8,1e-9):
        row=[case,r]
        for j in (True, False):
            ida.JOIN_CONTINUOUS = j
            s = kn.solve(sc, rtol=r, t_eval=tk[1:])
            e = rel_err(s.response, z[:,0])
            if m: e = max(e, rel_err(s.velocity[:,1,0], z[:,1]))
            row += [s.stats.steps, s.stats.restarts, s.stats.extra.get("joined"), f"{e:.2e}", f"{e/r:.1f}"]
        print(*row, flush=True)

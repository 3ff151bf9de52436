"""CPU per solve of M2/M3 with a new scene object for every solve (no assembly reuse), best of N."""
import time
import numpy as np
import kelvinnet as kn
def scene(strain):
    return kn.Scene(kn.lattice(20, 20), kn.Prony.paper(), kn.OnOff(0.02, 0.0, 40.0), strain=strain, t_end=80.0)
t = np.linspace(0, 80, 401)
out = []
for key, strain in (("M2", "linear"), ("M3", "green")):
    kn.solve(scene(strain), rtol=1e-4, t_eval=t)
    for rtol in (1e-4, 1e-6, 1e-8):
        best = bw = 1e9
        for _ in range(7):
            sc = scene(strain)
            t0, c0 = time.perf_counter(), time.process_time()
            s = kn.solve(sc, rtol=rtol, t_eval=t)
            bw = min(bw, time.perf_counter() - t0); best = min(best, time.process_time() - c0)
        out.append(f"{key} {rtol:g} steps {s.stats.steps} cpu {best*1e3:.1f} ms wall {bw*1e3:.1f} ms")
print(kn.__file__); print("\n".join(out))

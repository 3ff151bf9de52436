import time, resource, sys
import numpy as np
sys.path.insert(0, ".")
from benchmarks.floor import build
import kelvinnet as kn
sc = build("green")
t_eval = np.linspace(0, 80, 401)
for _ in range(4): s = kn.solve(sc, rtol=1e-6, t_eval=t_eval)
for _ in range(6):
    r0 = resource.getrusage(resource.RUSAGE_SELF); t0 = time.perf_counter()
    s = kn.solve(sc, rtol=1e-6, t_eval=t_eval)
    t1 = time.perf_counter(); r1 = resource.getrusage(resource.RUSAGE_SELF)
    print(f"{(t1-t0)*1e3:.1f} ms  minflt {r1.ru_minflt-r0.ru_minflt}  cpu {(r1.ru_utime-r0.ru_utime)*1e3:.1f}+{(r1.ru_stime-r0.ru_stime)*1e3:.1f}")

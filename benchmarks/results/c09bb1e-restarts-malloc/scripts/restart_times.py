import time, sys, functools, statistics
import numpy as np
sys.path.insert(0, ".")
from benchmarks.floor import build
import kelvinnet as kn
from kelvinnet.solvers import ida
acc = {}
def wrap(mod, name):
    real = getattr(mod, name)
    def w(*a, **k):
        t0 = time.perf_counter()
        try: return real(*a, **k)
        finally: acc[name] = acc.get(name, 0) + time.perf_counter() - t0
    setattr(mod, name, w)
for n in ("_restart", "_equilibrium_and_rates", "_consistent_rates", "equilibrium", "_first_step", "_jump_guess"): wrap(ida, n)
sc = build("green"); t_eval = np.linspace(0, 80, 401)
for _ in range(4): s = kn.solve(sc, rtol=1e-6, t_eval=t_eval)
rows = []
for _ in range(60):
    acc.clear(); s = kn.solve(sc, rtol=1e-6, t_eval=t_eval); rows.append(dict(acc))
print(" ".join(f"{k} {statistics.median(r.get(k,0) for r in rows)*1e3:.2f}/{min(r.get(k,0) for r in rows)*1e3:.2f}" for k in rows[0]), "| restart iters", s.stats.extra["restart_newton_iterations"], "fact", s.stats.factorizations, "steps", s.stats.steps)

import sys, time, statistics
import numpy as np
import kelvinnet as kn
from kelvinnet.solvers import ida as I
rtol = float(sys.argv[1]); n = int(sys.argv[2])
sc = kn.Scene(kn.lattice(20, 20), kn.Prony.paper(), kn.OnOff(0.02, 0.0, 40.0), strain="green", t_end=80.0)
t_eval = np.linspace(0, 80, 401)
kn.solve(sc, rtol=rtol, t_eval=t_eval)
acc = {}
real = I._restart
def r(asm, x, Q, piece, *a, **k):
    t0 = time.perf_counter()
    try: return real(asm, x, Q, piece, *a, **k)
    finally: acc.setdefault(piece.start, []).append(time.perf_counter() - t0)
I._restart = r
tot = []
for _ in range(n):
    t0 = time.process_time(); s = kn.solve(sc, rtol=rtol, t_eval=t_eval); tot.append(time.process_time() - t0)
print(kn.__file__.split('/')[2], f"rtol {rtol} steps {s.stats.steps} fact {s.stats.factorizations} restart-newton {s.stats.extra['restart_newton_iterations']}",
      " ".join(f"R{k:g}: med {1e3*statistics.median(v):.2f} min {1e3*min(v):.2f} ms" for k, v in acc.items()),
      f"solve med {1e3*statistics.median(tot):.1f} min {1e3*min(tot):.1f}")

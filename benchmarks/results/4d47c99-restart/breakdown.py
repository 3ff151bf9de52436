"""Per-solve time breakdown by wrapping functions (min over solves of each part's sum)."""
import sys, time, collections
import numpy as np
import kelvinnet as kn
from kelvinnet.solvers import ida as I, driver as D
from kelvinnet.solvers.sundials import embedded as E
from kelvinnet.assembly import system as S, outputs as O
from kelvinnet.solvers import schur as SC, newton as NW, common as CM
strain = sys.argv[1]; rtol = float(sys.argv[2]); n = int(sys.argv[3])
acc = collections.defaultdict(float)
def wrap(obj, name, label=None):
    f = getattr(obj, name); label = label or f"{getattr(obj,'__name__',obj)}.{name}"
    def w(*a, **k):
        t0 = time.perf_counter()
        try: return f(*a, **k)
        finally: acc[label] += time.perf_counter() - t0
    setattr(obj, name, w)
def wrap_cached(cls, name):
    cp = cls.__dict__[name]; f = cp.func
    def w(self):
        t0 = time.perf_counter()
        try: return f(self)
        finally: acc[f"{cls.__name__}.{name}"] += time.perf_counter() - t0
    cp.func = w
wrap(S.Assembly, "__init__"); wrap(D.Driver, "__init__")
wrap(I, "_atol_vector"); wrap(I, "_choose_path"); wrap(I, "release_free_memory", "release(solve_ida)")
wrap(S, "release_free_memory", "release(displacement_map)")
wrap_cached(S.Assembly, "_displacement_map"); wrap_cached(S.Assembly, "_factorizer"); wrap_cached(S.Assembly, "constant_tangent_lu")
wrap_cached(S.Assembly, "_held_links"); wrap_cached(S.Assembly, "scatter_full")
wrap(S.Assembly, "factorize")
wrap(E.EmbeddedIDA, "__init__"); wrap(E.EmbeddedIDA, "run_piece"); wrap(E.EmbeddedIDA, "close")
wrap(I, "_restart"); wrap(O.OutputPlan, "fields"); wrap(S.Assembly, "fields_of"); wrap(S.Assembly, "reactions_of")
wrap(S.Assembly, "_link_fields"); wrap(O, "output_array"); wrap(S, "output_array", "output_array(system)")
wrap(SC.SchurPreconditioner, "__init__"); wrap(I, "embedded_unavailable")
wrap(D.Driver, "keep")
wrap(I, "_consistent_rates"); wrap(I, "_first_step"); wrap(I, "equilibrium"); wrap(I, "_refined_solve")
wrap(NW, "stiffness"); wrap(CM, "tolerance_scales"); wrap(I, "tolerance_scales", "tolerance_scales(ida)")
wrap(I, "restart_keep"); wrap(I, "Driver", "Driver(ida)")
wrap(E.EmbeddedIDA, "_setup") if hasattr(E.EmbeddedIDA, "_setup") else None
wrap(D.Driver, "run")
from kelvinnet.model import scene as MS

wrap(MS.Scene, "summary"); wrap(I._Embedded, "finish"); wrap(I._Embedded, "advance"); wrap(O.OutputPlan, "release")
wrap(D.Span, "local_times"); wrap(I._Embedded, "begin"); wrap(I._Embedded, "close")
wrap(D, "Solution", "Solution(driver)")


sc = kn.Scene(kn.lattice(20, 20), kn.Prony.paper(), kn.OnOff(0.02, 0.0, 40.0), strain=strain, t_end=80.0)
t_eval = np.linspace(0, 80, 401)
for _ in range(2): kn.solve(sc, rtol=rtol, t_eval=t_eval)
rows = []
for _ in range(n):
    acc.clear(); t0 = time.perf_counter(); s = kn.solve(sc, rtol=rtol, t_eval=t_eval)
    acc["TOTAL"] = time.perf_counter() - t0; rows.append(dict(acc))
print(f"{strain} rtol {rtol} steps {s.stats.steps} path {s.stats.extra.get('linsolver')}/{s.stats.extra.get('embedded_linear_solver')}")
keys = sorted(rows[0], key=lambda k: -np.median([r.get(k,0) for r in rows]))
for k in keys:
    v = [r.get(k, 0.0) for r in rows]
    print(f"  {k:40s} median {1e3*np.median(v):8.2f} ms  min {1e3*min(v):8.2f}")

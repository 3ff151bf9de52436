# Joining forced (join_unavailable bypassed) on a 5 x 5 Green lattice with algebraic, massed and damped nodes.
# PYTHONPATH=src:tests python benchmarks/results/solve-join/algebraic_forced.py
import sys, numpy as np
sys.path.insert(0, "tests")
import kelvinnet as kn
import kelvinnet.solvers.ida as ida
from test_stepper_dynamic import _lattice_inertia
from test_stepper import FAST, _smooth_frames
ida.join_unavailable = lambda asm: None   # let the algebraic scene join, to measure
tk, fk, frames = _smooth_frames(120)
net, spec = kn.lattice(5, 5), kn.Prony(**FAST)
mass, damping = _lattice_inertia(net.n_nodes)
sc = kn.Scene(net, spec, kn.Table(tk, fk), t_end=tk[-1], strain="green", mass=mass, damping=damping)
def run(r, j):
    ida.JOIN_CONTINUOUS = j
    return kn.solve(sc, rtol=r, t_eval=tk[1:])
ref = run(1e-11, False).response
sc_ = np.max(np.abs(ref))
for r in (1e-5, 1e-6, 1e-7, 1e-8, 1e-9):
    row = [r]
    for j in (False, True):
        s = run(r, j)
        row += [("J" if j else "R"), s.stats.steps, s.stats.extra.get("error_test_failures"), f"{np.max(np.abs(s.response-ref))/sc_:.2e}"]
    print(*row, flush=True)

"""Python-driven paths (linsolver='schur'): per tree, 3 fresh processes in turn with the
trees alternating, each the best CPU time of 5 solves after a warm-up; the best over the
processes.  ``python schur_path.py TREE_A TREE_B``."""
import json, subprocess, sys, os, tempfile
CHILD = r"""
import sys, time, json
sys.path.insert(0, sys.argv[1] + "/src")
import kelvinnet as kn
out = {}
for name, n, strain in (("6x6 green", 6, "green"), ("M3", 20, "green"), ("M2", 20, "linear")):
    sc = kn.Scene(kn.lattice(n, n), kn.Prony.paper(), kn.OnOff(0.02, 0.0, 40.0), strain=strain, t_end=80.0)
    kn.solve(sc, rtol=1e-6, linsolver="schur")
    best = 1e9
    for _ in range(5):
        t = time.process_time(); sol = kn.solve(sc, rtol=1e-6, linsolver="schur"); best = min(best, time.process_time() - t)
    out[name] = [best, int(sol.stats.steps), float(sol.response[-1]).hex()]
print(json.dumps(out))
"""
res = {}
caches = {tree: tempfile.mkdtemp(prefix="kelvinnet-cache-") for tree in sys.argv[1:]}
for r in range(3):
    for tree in sys.argv[1:]:
        p = subprocess.run([sys.executable, "-c", CHILD, tree], capture_output=True, text=True,
                           env=dict(os.environ, KELVINNET_CACHE_DIR=caches[tree]))
        d = json.loads(p.stdout.strip().splitlines()[-1])
        for k, v in d.items():
            cur = res.setdefault(tree, {}).setdefault(k, v)
            if v[0] < cur[0]: res[tree][k] = v
for tree, d in res.items():
    print(tree, {k: (round(v[0]*1000, 1), v[1], v[2]) for k, v in d.items()})

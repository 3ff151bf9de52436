"""The paper's creep-recovery scene on the 20 x 20 lattice, with timing and errors.

Force on every top node from 0 to 40 s, off until 80 s, paper spectrum (tau_n = 3^n s).
The amplitude gives the paper's instantaneous elastic deformation of 6e-4: with one
spectrum on every link the linear lattice responds as ``F c K~ J(t)`` (``c`` its static
compliance per unit force per node), so ``F = 6e-4 / c``.

- linear strain: error against that exact response (``Prony.creep_compliance``),
- green strain: error against IDA at rtol = 1e-12.

Prints wall time, steps and error for each and writes ``results/creep_<strain>.{npz,csv}``.
Usage: ``python examples/creep_recovery.py [--size N] [--out DIR]``.
"""

import argparse
import time
from pathlib import Path

import numpy as np

import kelvinnet as kn


def static_compliance(net) -> float:
    """Mean top-row displacement per unit force per node, elastic, linear strain."""
    spec = kn.Prony([], gamma0=1.0)  # purely elastic: static solve only
    sol = kn.solve(kn.Scene(net, spec, kn.Step(1.0), t_end=1.0), t_eval=[1.0])
    return float(sol.response[0])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", type=int, default=20)
    p.add_argument("--out", type=Path, default=Path("results"))
    p.add_argument("--repeats", type=int, default=3, help="best-of wall time")
    args = p.parse_args(argv)

    net = kn.lattice(args.size, args.size)
    spec = kn.Prony.paper()
    c = static_compliance(net)
    force = 6e-4 / c
    t = np.linspace(0.0, 80.0, 321)
    exact = force * c * spec.modulus * (spec.creep_compliance(t)
                                        - np.where(t >= 40, spec.creep_compliance(np.maximum(t - 40, 0)), 0))
    print(f"{net!r}; force per top node {force:.6g} (static compliance {c:.6g})")
    for strain in ("linear", "green"):
        scene = kn.Scene(net, spec, kn.OnOff(force, 0.0, 40.0), strain=strain, t_end=80.0)
        kn.solve(scene, rtol=1e-8, t_eval=t)  # warm-up: sympy kernels, numba compilation, imports
        best, sol = np.inf, None
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            sol = kn.solve(scene, rtol=1e-8, t_eval=t)
            best = min(best, time.perf_counter() - t0)
        ref = exact if strain == "linear" else kn.solve(scene, rtol=1e-12, t_eval=t).response
        err = np.max(np.abs(sol.response - ref)) / np.max(np.abs(ref))
        what = "exact" if strain == "linear" else "IDA rtol=1e-12"
        print(f"{strain:7s} rtol=1e-8: wall {best:.3f} s (best of {args.repeats}), "
              f"{sol.stats.steps} steps, {sol.stats.residual_evals} residuals, "
              f"{sol.stats.factorizations} factorizations, error vs {what} {err:.2e}; "
              f"u(0+) = {sol.response[0]:.4e}, u(39.75) = {sol.response[159]:.4e}, "
              f"u(40+) = {sol.response[160]:.4e}")
        npz, csv = sol.save(args.out / f"creep_{strain}")
        print(f"        wrote {npz} and {csv}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

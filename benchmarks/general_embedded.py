"""The embedded driver on the general model against ``"schur"``: several materials and
load groups on a 20 x 20 lattice.

``python -m benchmarks.general_embedded [--rtols 1e-6,1e-8] [--repeat 3]``

Scenes (linear strain, 0-80 s, 401 outputs):

- ``two-material``: the left half of the links on the paper spectrum at modulus 1, the
  right half on a three-arm spectrum (one arm of weight zero) at modulus 3; the arms
  differ, so the embedded setup refactorizes the Schur complement (``beta(cj)`` per
  link), under GMRES, as ``"schur"`` does; ``OnOff(0.02, 0, 40)`` force on the top row.
- ``two-material-shared``: the same halves, both on the paper spectrum (moduli 1 and 3):
  every block affine with shared arms, the factorize-once mode.
- ``two-group``: the paper spectrum; a force group on the left half of the top row
  (``OnOff(0.02, 0, 40)`` along +y) and a displacement group on its right half
  (``Table([0, 20, 40, 60], [0, 0.01, 0.01, 0])`` along +y).

Each scene and path is solved once to compile and warm up, then ``--repeat`` times; the
fastest wall time is reported, with the steps and the largest difference of the
responses between the two paths (relative to the largest response).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import kelvinnet as kn

__all__ = ["scenes", "main"]

SOFT = kn.Prony([0.5, 5.0, 50.0], gamma0=0.45, gammas=[0.3, 0.0, 0.25])


def scenes() -> dict:
    net = kn.lattice(20, 20)
    paper = kn.Prony.paper()
    mid = net.positions[net.links].mean(axis=1)[:, 0]
    left = mid < 0.5 * (net.positions[:, 0].min() + net.positions[:, 0].max())
    load = kn.OnOff(0.02, 0.0, 40.0)
    top = np.flatnonzero(net.positions[:, 1] == net.positions[:, 1].max())
    half = top[net.positions[top, 0] < 10]
    rest = top[net.positions[top, 0] >= 10]
    groups = [kn.LoadGroup(half, load, direction=(0.0, 1.0)),
              kn.LoadGroup(rest, kn.Table([0.0, 20.0, 40.0, 60.0], [0.0, 0.01, 0.01, 0.0]),
                           direction=(0.0, 1.0), control="displacement")]
    return {
        "two-material": kn.Scene(net, [(np.flatnonzero(left), kn.Material(paper, modulus=1.0)),
                                       (~left, kn.Material(SOFT, modulus=3.0))], load,
                                 t_end=80.0),
        "two-material-shared": kn.Scene(
            net, [(np.flatnonzero(left), kn.Material(paper, modulus=1.0)),
                  (~left, kn.Material(paper, modulus=3.0))], load, t_end=80.0),
        "two-group": kn.Scene(net, paper, groups, t_end=80.0),
    }


def run(scene, linsolver: str, rtol: float, repeat: int) -> tuple[float, object]:
    t = np.linspace(0.0, 80.0, 401)
    sol = kn.solve(scene, rtol=rtol, t_eval=t, linsolver=linsolver)  # compile, warm up
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        sol = kn.solve(scene, rtol=rtol, t_eval=t, linsolver=linsolver)
        best = min(best, time.perf_counter() - t0)
    return best, sol


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rtols", default="1e-6,1e-8")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    print("| scene | rtol | embedded (s) | schur (s) | schur / embedded | steps embedded | "
          "steps schur | response difference |")
    print("|---|---|---|---|---|---|---|---|")
    for name, scene in scenes().items():
        for rtol in (float(r) for r in args.rtols.split(",")):
            (we, a), (ws, b) = (run(scene, ls, rtol, args.repeat) for ls in ("embedded", "schur"))
            assert a.stats.method == "ida/embedded" and b.stats.method == "ida/schur"
            diff = np.max(np.abs(a.responses - b.responses)) / np.max(np.abs(b.responses))
            print(f"| {name} | {rtol:g} | {we:.3f} | {ws:.3f} | {ws / we:.1f} | "
                  f"{a.stats.steps} | {b.stats.steps} | {diff:.1e} |", flush=True)


if __name__ == "__main__":
    main()

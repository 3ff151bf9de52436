"""A user energy written in the user's own sympy symbols, and a light ``import kelvinnet``."""

import subprocess
import sys

import numpy as np
import pytest
import sympy

import kelvinnet as kn


def test_energy_in_plain_sympy_symbol_matches_quadratic():
    # sympy.Symbol("e") carries no assumptions: a different object from the package's
    # real e, matched by name.
    e, K = sympy.Symbol("e"), sympy.Symbol("K")
    law = kn.Energy(K * e**2 / 2)
    spec = kn.Prony([3.0, 9.0], gamma0=0.25)
    t = np.linspace(0.0, 10.0, 11)
    runs = [kn.solve(kn.Scene(kn.chain(2), spec, kn.OnOff(0.5, 0.0, 5.0), energy=w,
                              t_end=10.0), t_eval=t, rtol=1e-10).response
            for w in (law, "quadratic")]
    assert np.array_equal(runs[0], runs[1])


def test_energy_symbol_with_other_assumptions_and_foreign_symbol():
    e = sympy.Symbol("e", positive=True)
    law = kn.Energy(e**2 / 2)
    assert law.stress() == kn.model.elastic.E  # d/de (e^2/2) in the package's e
    with pytest.raises(ValueError, match=r"symbols named e .* found \['x'\]"):
        kn.Energy(sympy.Symbol("x") * e**2)


def test_import_is_light():
    """``import kelvinnet`` loads none of the heavy modules (sympy, scipy's optimizers
    and sparse algebra, numba, matplotlib: together most of a second); checked by the
    modules, not the clock (the time is in BENCHMARKS.md's first-solve figures)."""
    heavy = ("sympy", "scipy.optimize", "scipy.sparse", "numba", "matplotlib")
    code = ("import sys; import kelvinnet; "
            f"print(*[m in sys.modules for m in {heavy!r}])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == ["False"] * len(heavy), dict(zip(heavy, out))

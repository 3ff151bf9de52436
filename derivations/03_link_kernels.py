"""The generated per-link residual and Jacobian are what the equations say.

For every strain measure x energy x dimension, the expressions that kelvinnet derives
(kelvinnet.symbolic.link_expressions) are compared, by sympy simplification to zero,
with the hand-derived closed forms

    e_linear  = D.d / L^2,                 de/dd = D / L^2,            d2e/dd2 = 0
    e_green   = (|x|^2 - L^2) / (2 L^2),   de/dd = x / L^2,            d2e/dd2 = I / L^2
    e_stretch = |x| / L - 1,               de/dd = x / (L |x|),        d2e/dd2 = (I - x x^T/|x|^2) / (L |x|)

with x = D + d, and

    r = (sigma_e(e) - S) de/dd
    dr/dd = sigma_e'(e) de/dd de/dd^T + (sigma_e(e) - S) d2e/dd2   (material + geometric)
    dr/dS = -de/dd,   d sigma_e / dd = sigma_e'(e) de/dd.

Then the emitted numpy kernels are evaluated at random states and compared with the
symbolic expressions evaluated exactly (to 1e-12), so the code run is the code proved.
Exits non-zero on the first failure.
"""

import sys

import numpy as np
import sympy as sp

from kelvinnet.model.elastic import E, Fung, Quadratic
from kelvinnet.model.strain import link_symbols
from kelvinnet.symbolic.expressions import S, link_expressions, link_kernels

failures = 0


def is_zero(expr, d, D) -> bool:
    """Decide ``expr == 0`` exactly, as an identity in d, D.

    exp() atoms (with identical arguments on both sides) become symbols; the two roots,
    |x| = sqrt(|D + d|^2) and L = sqrt(|D|^2), become positive symbols l, m; the
    numerator of the combined fraction is then a polynomial, and it vanishes on the
    variety l^2 = |D + d|^2, m^2 = |D|^2 iff its remainder modulo those relations
    (a Groebner basis: the leading terms l^2, m^2 are coprime) is zero."""
    expr = sp.sympify(expr)
    if expr == 0:
        return True
    exps = sorted(expr.atoms(sp.exp), key=str)
    atoms = sp.symbols(f"E0:{len(exps)}")
    expr = expr.xreplace(dict(zip(exps, atoms)))
    l, m = sp.symbols("l m", positive=True)
    c2 = sp.expand(sum((Di + di) ** 2 for Di, di in zip(D, d)))
    L2 = sum(Di**2 for Di in D)
    expr = expr.subs({sp.sqrt(c2): l, sp.sqrt(L2): m})
    num, _ = sp.fraction(sp.together(expr))
    num = sp.expand(num)
    if num == 0:
        return True
    gens = (l, m, *d, *D, *atoms)
    _, rem = sp.reduced(num, [l**2 - c2, m**2 - L2], *gens)
    return sp.expand(rem) == 0


def check(label, expr, d, D):
    global failures
    ok = is_zero(expr, d, D)
    print(f"  [{'ok' if ok else 'FAIL'}] {label}")
    failures += not ok


def hand_strain(measure, d, D):
    x = sp.Matrix([Di + di for Di, di in zip(D, d)])
    Dm, dm = sp.Matrix(D), sp.Matrix(d)
    L2 = (Dm.T * Dm)[0]
    I = sp.eye(len(d))
    if measure == "linear":
        return (Dm.T * dm)[0] / L2, Dm / L2, sp.zeros(len(d))
    if measure == "green":
        return ((x.T * x)[0] - L2) / (2 * L2), x / L2, I / L2
    nx = sp.sqrt(sp.expand((x.T * x)[0]))  # expanded: sqrt(x**2) would become Abs(x) in 1-D
    L = sp.sqrt(L2)
    return nx / L - 1, x / (L * nx), (I - x * x.T / nx**2) / (L * nx)


MODULUS = sp.Rational(17, 10)  # exact, so that simplification meets no float residue
laws = {"quadratic": Quadratic(), "fung(b=4)": Fung(4.0)}
rng = np.random.default_rng(3)
for dim in (1, 2):
    d, D = link_symbols(dim)
    for measure in ("linear", "green", "stretch"):
        for lname, law in laws.items():
            print(f"dim={dim} strain={measure} energy={lname}")
            # exact rationals (b = 4.0 -> 4), so that the identities hold exactly
            W = sp.nsimplify(law.for_modulus(MODULUS), rational=True)
            ex = link_expressions(measure, W, dim)
            e, g, H = hand_strain(measure, d, D)
            check("strain", ex.strain - e, d, D)
            # With the strain proved equal, write sigma_e(e) on the generated strain so
            # both sides share one exp() argument and simplification stays cheap.
            e = ex.strain
            sig = sp.diff(W, E).subs(E, e)
            dsig = sp.diff(W, E, 2).subs(E, e)
            check("elastic stress sigma_e(e(d))", ex.sigma - sig, d, D)
            for i in range(dim):
                check(f"de/dd_{i}", ex.strain_dd[i] - g[i], d, D)
                check(f"r_{i} = (sigma_e - S) de/dd_{i}", ex.force[i] - (sig - S) * g[i], d, D)
                check(f"dr_{i}/dS = -de/dd_{i}", ex.force_dS[i] + g[i], d, D)
                check(f"dsigma_e/dd_{i} = sigma_e' de/dd_{i}", ex.sigma_dd[i] - dsig * g[i], d, D)
                for j in range(dim):
                    hand = dsig * g[i] * g[j] + (sig - S) * H[i, j]
                    check(f"dr_{i}/dd_{j} (material + geometric)", ex.stiffness[i * dim + j] - hand, d, D)
            # The emitted numpy code against the exact expressions at random states.
            kern = link_kernels(measure, law, MODULUS, dim)
            n = 5
            vals = [0.05 * rng.standard_normal(n) for _ in d]
            refs = [rng.uniform(0.5, 1.5, n) * rng.choice([-1, 1], n) for _ in D]
            Svals = 0.1 * rng.standard_normal(n)
            numeric = kern.residual(*vals, *refs, Svals) + kern.jacobian(*vals, *refs, Svals)
            exprs = [ex.sigma, *ex.force, *ex.stiffness, *ex.force_dS, *ex.sigma_dd]
            worst = 0.0
            for k in range(n):
                subs = {**dict(zip(d, vals_k := [v[k] for v in vals])),
                        **dict(zip(D, [r[k] for r in refs])), S: Svals[k]}
                for num, expr in zip(numeric, exprs):
                    exact = float(expr.evalf(30, subs=subs))
                    worst = max(worst, abs(float(num[k]) - exact) / max(1.0, abs(exact)))
            ok = worst < 1e-12
            failures += not ok
            print(f"  [{'ok' if ok else 'FAIL'}] numpy kernels = expressions (max rel. diff {worst:.1e})")

# The internal-variable residual's blocks follow from R_Q = tau Q' + Q - gamma sigma_e:
tau, gam, Q, Qp, cj = sp.symbols("tau gamma Q Qp c_j", positive=True)
sig_sym = sp.Function("sigma_e")(sp.Symbol("e"))
R_Q = tau * Qp + Q - gam * sig_sym
print("Q block: dR_Q/dQ + cj dR_Q/dQ' = 1 + cj tau")
check("dR_Q/dQ + cj dR_Q/dQ'", sp.diff(R_Q, Q) + cj * sp.diff(R_Q, Qp) - (1 + cj * tau), (), ())

if failures:
    print(f"{failures} check(s) FAILED")
    sys.exit(1)
print("all link-kernel checks passed")

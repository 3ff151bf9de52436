"""Prony kernel: the internal-variable form equals the hereditary integral (eq. 1).

Claim.  For G(t) = Kt*(g0 + sum_n g_n exp(-t/tau_n)) with g0 + sum_n g_n = 1, the
internal-variable model

    sigma(t) = Kt*u(t) - sum_n Q_n(t),   tau_n Q_n' + Q_n = g_n*Kt*u(t),   Q_n(0) = 0,

reproduces the hereditary integral taken from 0- (u(0-) = 0, a jump to u(0+) = u0 allowed)

    sigma(t) = int_{0-}^t G(t-s) du(s) = G(t)*u(0+) + int_{0+}^t G(t-s) u'(s) ds.

Proof, checked symbolically with an undefined function u (so it is general):

  (a) Q_n(t) = (g_n Kt / tau_n) int_0^t exp(-(t-s)/tau_n) u(s) ds satisfies the ODE
      (Leibniz rule under the integral) and Q_n(0) = 0; the homogeneous ODE with zero
      initial value has only the zero solution (dsolve), so this Q_n is THE solution.
  (b) The difference  G(t)u(0) + int_0^t G(t-s)u'(s) ds - (Kt u(t) - sum_n Q_n(t))  is
      written as  B + int_0^t I(s) ds.  We exhibit P(s) = G(t-s) u(s) with dP/ds = I(s)
      identically and B + P(t) - P(0) = 0, so the difference vanishes by the fundamental
      theorem of calculus (this is the integration by parts, made explicit).
  Everything is linear in the sum over n; we nevertheless check N = 1, 2, 3 explicitly.
  (c) Concrete inputs u = t**2, sin(t) (smooth, u(0) = 0) and u = u0 + t (jump at 0) with
      symbolic tau_n, g_n, Kt: both sides integrated exactly, difference simplifies to 0.

Exits non-zero if any check fails.
"""
import sys

import sympy as sp

FAILED = []


def check(name, expr):
    ok = sp.simplify(expr) == 0
    print(("PROVED  " if ok else "FAILED  ") + name)
    if not ok:
        print("        residual:", sp.simplify(expr))
        FAILED.append(name)


t, s = sp.symbols("t s", real=True)
Kt = sp.symbols("Kt", positive=True)
u = sp.Function("u")


def spectrum(N):
    taus = sp.symbols(f"tau1:{N + 1}", positive=True)
    gs = sp.symbols(f"g1:{N + 1}", positive=True)
    g0 = 1 - sum(gs)  # g0 + sum g_n = 1
    return taus, gs, g0


def G(x, taus, gs, g0):
    return Kt * (g0 + sum(g * sp.exp(-x / tau) for g, tau in zip(gs, taus)))


# The integrands of (a) hold undefined functions, which no integration algorithm can
# evaluate: with risch, meijerg, heurisch and manual integration switched off, doit()
# still does what it can (equal limits, constant factors, the Leibniz rule) and leaves
# the rest as integrals for simplify to compare, instead of minutes of failed attempts.
UNDEFINED = dict(risch=False, meijerg=False, heurisch=False, manual=False)


def Q_conv(uf, tau, g, var=t):
    """Variation-of-constants solution of tau Q' + Q = g Kt u, Q(0) = 0."""
    return (g * Kt / tau) * sp.Integral(sp.exp(-(var - s) / tau) * uf(s), (s, 0, var))


# (a) the convolution formula solves the internal-variable ODE, uniquely -----------
tau, g = sp.symbols("tau g", positive=True)
Qn = Q_conv(u, tau, g)
check("(a) tau*Q' + Q - g*Kt*u(t) == 0 for Q = (g Kt/tau) int_0^t e^{-(t-s)/tau} u(s) ds",
      tau * sp.diff(Qn, t) + Qn - g * Kt * u(t))
check("(a) Q(0) == 0", Qn.subs(t, 0).doit(**UNDEFINED))
D = sp.Function("D")
hom = sp.dsolve(sp.Eq(tau * D(t).diff(t) + D(t), 0), D(t), ics={D(0): 0})
check("(a) uniqueness: tau D' + D = 0, D(0) = 0  =>  D == 0", hom.rhs)

# (b) integration by parts, general u, N = 1, 2, 3 ---------------------------------
for N in (1, 2, 3):
    taus, gs, g0 = spectrum(N)
    check(f"(b) N={N}: G(0) == Kt (because g0 + sum g_n = 1)", G(0, taus, gs, g0) - Kt)
    # difference = hereditary - internal-variable = B + int_0^t I(s) ds
    B = G(t, taus, gs, g0) * u(0) - Kt * u(t)
    I = G(t - s, taus, gs, g0) * sp.diff(u(s), s) + sum(
        (g * Kt / tau_) * sp.exp(-(t - s) / tau_) * u(s) for g, tau_ in zip(gs, taus))
    # sanity: B + int I is literally hereditary - (Kt u - sum Q_n)
    hered = G(t, taus, gs, g0) * u(0) + sp.Integral(
        G(t - s, taus, gs, g0) * sp.diff(u(s), s), (s, 0, t))
    internal = Kt * u(t) - sum(Q_conv(u, tau_, g) for g, tau_ in zip(gs, taus))
    check(f"(b) N={N}: hereditary - internal == B + Integral(I, (s,0,t)) (bookkeeping)",
          sp.expand((hered - internal) - (B + sp.Integral(I, (s, 0, t)))).doit(**UNDEFINED))
    P = G(t - s, taus, gs, g0) * u(s)
    check(f"(b) N={N}: dP/ds == I(s) with P = G(t-s) u(s)", sp.diff(P, s) - I)
    check(f"(b) N={N}: B + P(t) - P(0) == 0  =>  hereditary == Kt u - sum Q_n",
          B + P.subs(s, t) - P.subs(s, 0))

# (c) concrete inputs, exact integration, N = 2 with symbolic spectrum --------------
taus, gs, g0 = spectrum(2)
u0 = sp.symbols("u0", positive=True)
cases = {"u = t**2": t**2, "u = sin(t)": sp.sin(t), "u = u0 + t (jump at 0+)": u0 + t}
for label, ut in cases.items():
    us = ut.subs(t, s)
    # hereditary from 0-: the jump u(0+) contributes G(t) u(0+)
    # (expanded first: sympy integrates the sum term by term far faster than the product)
    hered = G(t, taus, gs, g0) * ut.subs(t, 0) + sp.integrate(
        sp.expand(G(t - s, taus, gs, g0) * sp.diff(us, s)), (s, 0, t))
    Qs = [(g * Kt / tau_) * sp.integrate(sp.expand(sp.exp(-(t - s) / tau_) * us), (s, 0, t))
          for g, tau_ in zip(gs, taus)]
    for n, (q, g, tau_) in enumerate(zip(Qs, gs, taus), 1):
        check(f"(c) {label}: Q_{n} solves tau Q' + Q = g Kt u",
              tau_ * sp.diff(q, t) + q - g * Kt * ut)
        check(f"(c) {label}: Q_{n}(0) == 0", q.subs(t, 0))
        # and agrees with sympy's own ODE solver
        Qf = sp.Function("Qf")
        sol = sp.dsolve(sp.Eq(tau_ * Qf(t).diff(t) + Qf(t), g * Kt * ut), Qf(t),
                        ics={Qf(0): 0})
        check(f"(c) {label}: Q_{n} == dsolve solution", sol.rhs - q)
    check(f"(c) {label}: hereditary(t) - (Kt u - Q_1 - Q_2) == 0",
          hered - (Kt * ut - sum(Qs)))

if FAILED:
    print(f"\n{len(FAILED)} check(s) FAILED")
    sys.exit(1)
print("\nAll checks passed: the Prony internal-variable form is exactly eq. 1.")

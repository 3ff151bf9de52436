"""QLV (paper eq. 2): internal-variable form == hereditary form, for any elastic law.

Claim.  For any elastic stress sigma_e and strain history e(t), the model

    s(t) = sigma_e(e(t)) - sum_n Q_n(t),  tau_n Q_n' + Q_n = g_n sigma_e(e(t)),  Q_n(0) = 0

is exactly

    s(t) = sigma_e(e(t)) - int_0^t sum_n (g_n/tau_n) exp(-(t-s)/tau_n) sigma_e(e(s)) ds.

Checked symbolically:
  (a) general sigma_e and e (undefined sympy functions, composed): the convolution
      Q_n = (g_n/tau_n) int_0^t exp(-(t-s)/tau_n) sigma_e(e(s)) ds solves the ODE with
      Q_n(0) = 0 (unique: the homogeneous problem has only the zero solution), and
      sigma_e - sum_n Q_n equals the hereditary form (N = 1, 2, 3; the sum is linear).
  (b) concrete laws with exact integration: Fung sigma_e = (K/b)(exp(b e) - 1) on a strain
      ramp e = r t, and the quadratic law sigma_e = K e on e = t**2 and e = sin t.
  (c) with W = K e^2/2 (sigma_e = K e) the QLV form reduces to the Prony hereditary
      integral eq. 1, int_{0-}^t G(t-s) de(s), by integration by parts (explicit
      antiderivative, as in 01_), including a jump e(0+) != 0.
  (d) both laws satisfy W(0) = 0, sigma_e = W', sigma_e(0) = 0 and W''(0) = K
      (Fung: W = (K/b^2)(exp(b e) - 1 - b e)); and Fung -> quadratic as b -> 0.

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
K, b, r = sp.symbols("K b r", positive=True)
x = sp.symbols("x", real=True)  # strain as a plain variable (for W, sigma_e)
sig = sp.Function("sigma_e")
e = sp.Function("e")


def spectrum(N):
    taus = sp.symbols(f"tau1:{N + 1}", positive=True)
    gs = sp.symbols(f"g1:{N + 1}", positive=True)
    return taus, gs, 1 - sum(gs)


# The integrands of (a) hold undefined functions, which no integration algorithm can
# evaluate: with risch, meijerg, heurisch and manual integration switched off, doit()
# still does what it can (equal limits, constant factors, the Leibniz rule) and leaves
# the rest as integrals for simplify to compare, instead of minutes of failed attempts.
UNDEFINED = dict(risch=False, meijerg=False, heurisch=False, manual=False)


def Q_conv(f_of_s, tau, g):
    """Variation-of-constants solution of tau Q' + Q = g f(t), Q(0) = 0."""
    return (g / tau) * sp.Integral(sp.exp(-(t - s) / tau) * f_of_s, (s, 0, t))


# (a) general law, general strain history ----------------------------------------
tau, g = sp.symbols("tau g", positive=True)
f = sig(e(s))  # sigma_e(e(s)), composition of undefined functions
Qn = Q_conv(f, tau, g)
check("(a) tau Q' + Q - g sigma_e(e(t)) == 0 for the convolution Q (general sigma_e, e)",
      tau * sp.diff(Qn, t) + Qn - g * sig(e(t)))
check("(a) Q(0) == 0", Qn.subs(t, 0).doit(**UNDEFINED))
D = sp.Function("D")
check("(a) uniqueness: tau D' + D = 0, D(0) = 0  =>  D == 0",
      sp.dsolve(sp.Eq(tau * D(t).diff(t) + D(t), 0), D(t), ics={D(0): 0}).rhs)
for N in (1, 2, 3):
    taus, gs, g0 = spectrum(N)
    internal = sig(e(t)) - sum(Q_conv(f, tau_, g_) for tau_, g_ in zip(taus, gs))
    hered = sig(e(t)) - sp.Integral(
        sum((g_ / tau_) * sp.exp(-(t - s) / tau_) for tau_, g_ in zip(taus, gs)) * f,
        (s, 0, t))
    # linearity of the integral: combine into one integrand and compare integrands
    diff_integrand = (sum((g_ / tau_) * sp.exp(-(t - s) / tau_) for tau_, g_ in zip(taus, gs)) * f
                      - sum((g_ / tau_) * sp.exp(-(t - s) / tau_) * f for tau_, g_ in zip(taus, gs)))
    check(f"(a) N={N}: sigma_e - sum Q_n == hereditary QLV form (integrands identical)",
          diff_integrand)
    check(f"(a) N={N}: same, as whole expressions", (internal - hered).doit(**UNDEFINED))

# (b) concrete laws, exact integration, N = 2 symbolic spectrum -------------------
taus, gs, g0 = spectrum(2)
laws = {
    "fung, e = r t": ((K / b) * (sp.exp(b * x) - 1), r * t),
    "quadratic, e = t**2": (K * x, t**2),
    "quadratic, e = sin t": (K * x, sp.sin(t)),
}
for label, (sig_x, et) in laws.items():
    se_t = sig_x.subs(x, et)
    se_s = se_t.subs(t, s)
    Qs = [(g_ / tau_) * sp.integrate(sp.expand(sp.exp(-(t - s) / tau_) * se_s), (s, 0, t))
          for tau_, g_ in zip(taus, gs)]
    for n, (q, tau_, g_) in enumerate(zip(Qs, taus, gs), 1):
        check(f"(b) {label}: Q_{n} solves tau Q' + Q = g sigma_e(e)",
              tau_ * sp.diff(q, t) + q - g_ * se_t)
        check(f"(b) {label}: Q_{n}(0) == 0", q.subs(t, 0))
    kern = sum((g_ / tau_) * sp.exp(-(t - s) / tau_) for tau_, g_ in zip(taus, gs))
    hered = se_t - sp.integrate(sp.expand(kern * se_s), (s, 0, t))
    check(f"(b) {label}: sigma_e - Q_1 - Q_2 == hereditary QLV form", (se_t - sum(Qs)) - hered)

# (c) quadratic law reduces to eq. 1 by integration by parts (general e, jump allowed)
for N in (1, 2, 3):
    taus, gs, g0 = spectrum(N)

    def G(z):
        return K * (g0 + sum(g_ * sp.exp(-z / tau_) for tau_, g_ in zip(taus, gs)))

    kern = lambda z: sum((g_ / tau_) * sp.exp(-z / tau_) for tau_, g_ in zip(taus, gs))
    # QLV with sigma_e = K e:   K e(t) - int_0^t kern(t-s) K e(s) ds
    # eq. 1 from 0-:            G(t) e(0+) + int_0^t G(t-s) e'(s) ds
    # difference eq1 - QLV = B + int_0^t I(s) ds with
    B = G(t) * e(0) - K * e(t)
    I = G(t - s) * sp.diff(e(s), s) + kern(t - s) * K * e(s)
    P = G(t - s) * e(s)
    check(f"(c) N={N}: G(0) == K", G(0) - K)
    check(f"(c) N={N}: dP/ds == I(s), P = G(t-s) e(s)", sp.diff(P, s) - I)
    check(f"(c) N={N}: B + P(t) - P(0) == 0  =>  QLV(quadratic) == eq. 1",
          B + P.subs(s, t) - P.subs(s, 0))

# (d) energy laws --------------------------------------------------------------------
W_quad = K * x**2 / 2
W_fung = (K / b**2) * (sp.exp(b * x) - 1 - b * x)
for name, W, sig_x in (("quadratic", W_quad, K * x),
                       ("fung", W_fung, (K / b) * (sp.exp(b * x) - 1))):
    check(f"(d) {name}: W(0) == 0", W.subs(x, 0))
    check(f"(d) {name}: W'(e) == sigma_e(e)", sp.diff(W, x) - sig_x)
    check(f"(d) {name}: sigma_e(0) == 0", sig_x.subs(x, 0))
    check(f"(d) {name}: W''(0) == K", sp.diff(W, x, 2).subs(x, 0) - K)
check("(d) fung sigma_e -> K e as b -> 0", sp.limit((K / b) * (sp.exp(b * x) - 1), b, 0) - K * x)
check("(d) fung W -> K e^2/2 as b -> 0", sp.limit(W_fung, b, 0) - W_quad)

if FAILED:
    print(f"\n{len(FAILED)} check(s) FAILED")
    sys.exit(1)
print("\nAll checks passed: QLV internal variables == QLV hereditary form; quadratic W gives eq. 1.")

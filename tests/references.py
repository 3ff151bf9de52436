"""Exact references shared by the tests, computed independently of the package.

Everything here uses numpy/scipy only (kelvinnet is never imported): the Prony closed
forms, the matrix exponential of the linear internal-variable system (an
augmented-matrix expm gives the forced response exactly on each constant-load
segment), the creep compliance by retardation roots and residues, and linear network
systems assembled here from the documented geometry.  A scene's spectrum enters as
plain numbers (``taus, gamma0, gammas, modulus``), never as a ``kn.Prony``.

Model (per link k = (a, b), D = X_b - X_a, L = |D|): e_k = D.(u_b - u_a)/L^2,
s_k = Kt e_k - sum_n Q_kn, tau_n Q_kn' + Q_kn = gamma_n Kt e_k, Q(0) = 0, and
sum_k s_k de_k/dx_i = F_i(t) at every free dof.

Load convention assumed: OnOff/Step amplitude is the force on EACH loaded node (the same
force per node, DESIGN.md sec. 2); the response is the MEAN loaded-node displacement
along the direction (force control) or the TOTAL reaction force (displacement control).
"""
import numpy as np
import scipy.linalg as sla

__all__ = ["rel_err", "prony_relaxation", "onoff_segments", "lti_piecewise_constant",
           "device_force_system", "device_force_reference", "lattice_geometry",
           "strain_gradient", "network_force_system", "network_displacement_system",
           "DEVICE_GEOM", "static_response", "creep_compliance_by_residues",
           "creep_recovery", "lti_cosine", "lti_piecewise_polynomial",
           "assert_jacobian_matches_fd", "group_layout"]


def fd_jacobian(asm, y, yp, cj, value, h=1e-6):
    """Dense dR/dy + cj dR/dy' by central differences, column by column."""
    n = asm.n_y
    J = np.empty((n, n))
    rp, rm = np.empty(n), np.empty(n)
    for j in range(n):
        e = np.zeros(n)
        e[j] = h
        asm.residual(y + e, yp + cj * e, value, rp)
        asm.residual(y - e, yp - cj * e, value, rm)
        J[:, j] = (rp - rm) / (2 * h)
    return J


def assert_jacobian_matches_fd(asm, y, yp, cj, value, h=1e-6):
    """``asm.jacobian`` at ``(y, cj, value)`` against :func:`fd_jacobian`: within 1e-7 of
    the largest entry (central differences with ``h = 1e-6`` are accurate to about
    1e-9 here), and the finite differences below 1e-9 of it wherever the sparsity
    pattern has no entry (the pattern holds every non-zero the residual produces)."""
    J = asm.jacobian(y, cj, value).toarray()
    J_fd = fd_jacobian(asm, y, yp, cj, value, h)
    scale = np.max(np.abs(J_fd))
    err = np.max(np.abs(J - J_fd))
    assert err <= 1e-7 * scale, f"|J - J_fd| = {err:.3g} > 1e-7 x {scale:.3g}"
    outside = np.abs(J_fd[asm.sparsity.toarray() == 0])
    assert np.all(outside <= 1e-9 * scale), \
        f"J_fd = {np.max(outside):.3g} outside the pattern (scale {scale:.3g})"


def group_layout(layout, n_nodes, dim):
    """Load groups ``layout[g] = (nodes, vectors, control)`` (a vector per node;
    ``control`` ``"force"`` or a prescribed displacement) as matrices over the
    ``n_nodes * dim`` dofs: the applied force ``Fm[:, g]`` and the prescribed
    displacement ``P[:, g]`` per unit group value, and the ``(n_nodes, dim)`` mask of
    the prescribed dofs (the nonzero components of a displacement group's vectors)."""
    n_dofs, n_g = n_nodes * dim, len(layout)
    Fm = np.zeros((n_dofs, n_g))
    P = np.zeros((n_dofs, n_g))
    prescribed = np.zeros((n_nodes, dim), dtype=bool)
    for g, (nodes, vec, control) in enumerate(layout):
        for node, v in zip(nodes, vec):
            for c in range(dim):
                if v[c] != 0:
                    if control == "force":
                        Fm[node * dim + c, g] = v[c]
                    else:
                        P[node * dim + c, g] = v[c]
                        prescribed[node, c] = True
    return Fm, P, prescribed


def rel_err(resp, ref):
    """The error metric (DESIGN.md sec. 7): max_t |response - ref| / max_t |ref|."""
    resp = np.asarray(resp, dtype=float)
    ref = np.asarray(ref, dtype=float)
    return float(np.max(np.abs(resp - ref)) / np.max(np.abs(ref)))


def prony_relaxation(t, taus, gamma0, gammas, modulus):
    """Closed form G(t) = Kt (gamma0 + sum_n gamma_n exp(-t/tau_n))."""
    t = np.asarray(t, dtype=float)
    return modulus * (gamma0 + np.sum(np.asarray(gammas)[:, None]
                                      * np.exp(-t[None, :] / np.asarray(taus)[:, None]), axis=0))


def onoff_segments(amplitude, t_on, t_off=np.inf):
    """Piecewise-constant, right-continuous load as [(t_start, value), ...] from t = 0."""
    segs = [] if t_on <= 0.0 else [(0.0, 0.0)]
    segs.append((max(t_on, 0.0), float(amplitude)))
    if np.isfinite(t_off):
        segs.append((float(t_off), 0.0))
    return segs


def lti_piecewise_constant(A, B, c, d, segments, t_eval):
    """Exact output y = c.Q + d F of Q' = A Q + B F, Q(0) = 0, F piecewise constant.

    On a segment [t_k, t_k+1) with constant F_k, [Q; F](t) = expm(M (t - t_k)) [Q_k; F_k]
    with the augmented matrix M = [[A, B], [0, 0]].  Q is continuous across segment
    boundaries; F (and so y) is right-continuous: at t = t_k the new value applies.
    """
    A = np.atleast_2d(np.asarray(A, dtype=float))
    n = A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = A
    M[:n, n] = np.asarray(B, dtype=float).ravel()
    t_eval = np.asarray(t_eval, dtype=float)
    out = np.full(t_eval.shape, np.nan)
    starts = [s for s, _ in segments]
    assert starts[0] == 0.0 and np.all(np.diff(starts) > 0)
    Qk = np.zeros(n)
    for k, (tk, Fk) in enumerate(segments):
        t_next = segments[k + 1][0] if k + 1 < len(segments) else np.inf
        z0 = np.append(Qk, Fk)
        sel = np.flatnonzero((t_eval >= tk) & (t_eval < t_next))
        for i in sel:
            Q = (sla.expm(M * (t_eval[i] - tk)) @ z0)[:n]
            out[i] = c @ Q + d * Fk
        if np.isfinite(t_next):
            Qk = (sla.expm(M * (t_next - tk)) @ z0)[:n]
    assert np.all(np.isfinite(out))
    return out


def lti_affine_frames(A, B, frames, dt):
    """The state of ``z' = A z + B F`` at each frame's end, from rest, under a load
    affine on each frame (from ``v0`` to ``v1`` over ``dt``) and continuous in ``z`` at
    every frame boundary: ``exp(M dt)`` on ``[z; F; F']`` with
    ``M = [[A, B, 0], [0, 0, 1], [0, 0, 0]]``; rows ``(n_frames, n)``."""
    n = A.shape[0]
    M = np.zeros((n + 2, n + 2))
    M[:n, :n], M[:n, n], M[n, n + 1] = A, B, 1.0
    E = sla.expm(M * dt)
    z, out = np.zeros(n), []
    for v0, v1 in frames:
        z = (E @ np.concatenate([z, [v0, (v1 - v0) / dt]]))[:n]
        out.append(z)
    return np.array(out)


def device_force_system(taus, gamma0, gammas, modulus):
    """Device, force control, x eliminated: u = (F + sum Q)/Kt,
    Q_n' = (gamma_n Kt u - Q_n)/tau_n = (gamma_n (F + sum Q) - Q_n)/tau_n."""
    taus = np.asarray(taus, float)
    gammas = np.asarray(gammas, float)
    N = taus.size
    A = -np.diag(1.0 / taus) + np.outer(gammas / taus, np.ones(N))
    B = gammas / taus
    c = np.ones(N) / modulus
    d = 1.0 / modulus
    return A, B, c, d


def device_force_reference(spec, segments, t_eval):
    return lti_piecewise_constant(*device_force_system(**spec), segments, t_eval)


def lattice_geometry(nx, ny):
    """The documented lattice: node i = ix + nx*iy at (ix, iy); links (i, i+1) if
    ix < nx-1, (i, i+nx) if iy < ny-1, (i, i+nx+1) if both; bottom row clamped in x and
    y; top row loaded along +y."""
    pos = np.array([(ix, iy) for iy in range(ny) for ix in range(nx)], dtype=float)
    links = []
    for iy in range(ny):
        for ix in range(nx):
            i = ix + nx * iy
            if ix < nx - 1:
                links.append((i, i + 1))
            if iy < ny - 1:
                links.append((i, i + nx))
            if ix < nx - 1 and iy < ny - 1:
                links.append((i, i + nx + 1))
    fixed = np.zeros((nx * ny, 2), dtype=bool)
    fixed[:nx, :] = True
    loaded = np.arange(nx * (ny - 1), nx * ny)
    return pos, np.array(links, dtype=int), fixed, loaded, np.array([0.0, 1.0])


def strain_gradient(pos, links, dof_index, n_cols):
    """Rows g_k = de_k/dx over the selected dofs for the linear strain
    e_k = D.(u_b - u_a)/L^2; dof_index[node, j] = column or -1 (not a column)."""
    Gm = np.zeros((len(links), n_cols))
    for k, (a, b) in enumerate(links):
        D = pos[b] - pos[a]
        L2 = D @ D
        for j in range(pos.shape[1]):
            if dof_index[b, j] >= 0:
                Gm[k, dof_index[b, j]] += D[j] / L2
            if dof_index[a, j] >= 0:
                Gm[k, dof_index[a, j]] -= D[j] / L2
    return Gm


def network_force_system(pos, links, fixed, loaded, direction, taus, gamma0, gammas, modulus):
    """Linear-strain network under force control, assembled independently.

    Free dofs x; stiffness K = Kt Gm^T Gm; the n-th internal variables of all links act on
    the nodes through C_n = Gm^T, so x = K^-1 (F f + Gm^T S), S = sum_n Q_n.  Then
    Q_n' = (gamma_n Kt Gm x - Q_n)/tau_n; Q = [Q_1; ...; Q_N] (each n_links long).
    Output: mean over the loaded nodes of the displacement along `direction`.
    """
    taus = np.asarray(taus, float)
    gammas = np.asarray(gammas, float)
    n_nodes, dim = pos.shape
    free = ~fixed
    dof_index = -np.ones((n_nodes, dim), dtype=int)
    dof_index[free] = np.arange(int(free.sum()))
    nf = int(free.sum())
    Gm = strain_gradient(pos, links, dof_index, nf)
    nl, N = len(links), taus.size
    K = modulus * Gm.T @ Gm
    f = np.zeros(nf)  # unit force per loaded node along direction
    r = np.zeros(nf)  # mean displacement of the loaded nodes along direction
    for node in loaded:
        for j in range(dim):
            if dof_index[node, j] >= 0:
                f[dof_index[node, j]] += direction[j]
                r[dof_index[node, j]] += direction[j] / len(loaded)
    Kinv_f = np.linalg.solve(K, f)
    Kinv_C = np.linalg.solve(K, Gm.T)  # n_free x n_links, C_n = Gm^T for every n
    E = np.kron(np.ones((1, N)), np.eye(nl))  # S = E Q
    e_Q = Gm @ Kinv_C @ E  # strain per unit Q
    e_F = Gm @ Kinv_f  # strain per unit F
    A = -np.diag(np.repeat(1.0 / taus, nl)) + np.vstack(
        [(g / tau) * modulus * e_Q for g, tau in zip(gammas, taus)])
    B = np.concatenate([(g / tau) * modulus * e_F for g, tau in zip(gammas, taus)])
    c = r @ Kinv_C @ E
    d = r @ Kinv_f
    return A, B, c, d


def _prescribed_split(pos, links, fixed, loaded, direction):
    """Displacement control: ``(Gf, h)``, the strain gradient over the free dofs (the
    loaded nodes' other components included) and ``h = Gp 1``, the link strains per unit
    prescribed motion of the loaded nodes along the (axis-aligned) direction."""
    n_nodes, dim = pos.shape
    axis = int(np.argmax(np.abs(direction)))
    assert np.allclose(np.abs(direction), np.eye(dim)[axis]), "axis-aligned direction only"
    prescribed = np.zeros((n_nodes, dim), dtype=bool)
    prescribed[loaded, axis] = True
    free = ~fixed & ~prescribed
    dof_index = -np.ones((n_nodes, dim), dtype=int)
    dof_index[free] = np.arange(int(free.sum()))
    Gf = strain_gradient(pos, links, dof_index, int(free.sum()))
    pidx = -np.ones((n_nodes, dim), dtype=int)
    pidx[prescribed] = np.arange(int(prescribed.sum()))
    Gp = strain_gradient(pos, links, pidx, int(prescribed.sum()))
    return Gf, Gp @ (np.sign(direction[axis]) * np.ones(Gp.shape[1]))


def network_displacement_system(pos, links, fixed, loaded, direction, taus, gamma0, gammas,
                                modulus):
    """Linear-strain network under displacement control: the loaded nodes' displacement
    along the (axis-aligned) direction is prescribed to the load value d(t), their other
    components stay free.  Output: total reaction force on the loaded nodes along the
    direction, R = sum_k s_k h_k with h = Gp 1 (strain per unit prescribed motion)."""
    taus = np.asarray(taus, float)
    gammas = np.asarray(gammas, float)
    Gf, h = _prescribed_split(pos, links, fixed, loaded, direction)
    nl, N = len(links), taus.size
    if Gf.shape[1]:
        Pf = Gf @ np.linalg.solve(Gf.T @ Gf, Gf.T)
    else:
        Pf = np.zeros((nl, nl))
    I = np.eye(nl)
    E = np.kron(np.ones((1, N)), I)
    # e = Pf S / Kt + (I - Pf) h d ;  s = Kt e - S ;  R = h . s
    e_Q = Pf @ E / modulus
    e_d = (I - Pf) @ h
    A = -np.diag(np.repeat(1.0 / taus, nl)) + np.vstack(
        [(g / tau) * modulus * e_Q for g, tau in zip(gammas, taus)])
    B = np.concatenate([(g / tau) * modulus * e_d for g, tau in zip(gammas, taus)])
    c = h @ (modulus * e_Q - E)
    d = h @ (modulus * e_d)
    return A, B, c, d


def lti_cosine(A, B, c, d, amplitude, omega, t_eval):
    """Exact output under ``F = amplitude cos(omega t)`` for ``t >= 0`` (the load of
    ``kn.Cosine``): the cosine and sine are two more states of a rotation."""
    A = np.atleast_2d(np.asarray(A, float))
    n = A.shape[0]
    M = np.zeros((n + 2, n + 2))
    M[:n, :n] = A
    M[:n, n] = amplitude * np.asarray(B, float).ravel()
    M[n, n + 1], M[n + 1, n] = -omega, omega
    z0 = np.zeros(n + 2)
    z0[n] = 1.0
    out = []
    for t in t_eval:
        z = sla.expm(M * t) @ z0
        out.append(c @ z[:n] + d * amplitude * z[n])
    return np.array(out)


def lti_piecewise_polynomial(A, B, c, d, starts, coefs, t_eval):
    """Exact output ``c.Q + d F`` of ``Q' = A Q + B F``, ``Q(0) = 0``, for the
    right-continuous load that is 0 before ``starts[0]`` and on ``[starts[k],
    starts[k + 1])`` (the last segment without end) the polynomial
    ``sum_j coefs[k][j] (t - starts[k])^j`` of degree at most 3: on each segment the
    state ``[Q; F; dF/dt; d2F/dt2; d3F/dt3]`` evolves by the exponential of
    ``[[A, B, 0, 0, 0], [0, 0, 1, 0, 0], [0, 0, 0, 1, 0], [0, 0, 0, 0, 1], 0]`` (the
    derivatives of a cubic are a nilpotent chain), from ``d^jF/dt^j = j! coefs[k][j]``;
    ``Q`` is continuous across segments."""
    A = np.atleast_2d(np.asarray(A, float))
    n = A.shape[0]
    M = np.zeros((n + 4, n + 4))
    M[:n, :n] = A
    M[:n, n] = np.asarray(B, float).ravel()
    for j in range(3):
        M[n + j, n + j + 1] = 1.0
    starts = np.asarray(starts, float)
    t_eval = np.asarray(t_eval, float)
    out = np.where(t_eval < starts[0], 0.0, np.nan)
    Q = np.zeros(n)
    for k, tk in enumerate(starts):
        t_next = starts[k + 1] if k + 1 < starts.size else np.inf
        a = np.zeros(4)
        a[:len(coefs[k])] = coefs[k]
        z0 = np.concatenate([Q, a * [1.0, 1.0, 2.0, 6.0]])
        for i in np.flatnonzero((t_eval >= tk) & (t_eval < t_next)):
            z = sla.expm(M * (t_eval[i] - tk)) @ z0
            out[i] = c @ z[:n] + d * z[n]
        if np.isfinite(t_next):
            Q = (sla.expm(M * (t_next - tk)) @ z0)[:n]
    assert np.all(np.isfinite(out))
    return out


DEVICE_GEOM = (np.array([[0.0], [1.0]]), np.array([[0, 1]]), np.array([[True], [False]]),
               np.array([1]), np.array([1.0]))


def creep_compliance_by_residues(taus, gamma0, gammas, modulus, t):
    """J(t) by inverse Laplace transform: sE(s) J(s) = 1 with E(s) = K (1 - sum g/(1+s tau)).

    E has one root between consecutive poles -1/tau_n and one in (-1/tau_max, 0)
    (retardation times rho_m, found by brentq in log rho); the residues give
    J(t) = 1/(K gamma0) + sum_m exp(-t/rho_m) / (s_m E'(s_m)),  s_m = -1/rho_m.
    Independent of the matrix exponential (which loses digits at ||A t|| ~ 1e13)."""
    from scipy.optimize import brentq
    taus, gammas = np.sort(np.asarray(taus, float)), np.asarray(gammas, float)
    f = lambda lr: 1.0 - np.sum(gammas / (1.0 - taus / np.exp(lr)))  # E(-1/rho)/K
    bounds = list(taus) + [taus[-1] * 1e12]
    J = np.full_like(np.asarray(t, float), 1.0 / (modulus * gamma0))
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        lr = brentq(f, np.log(lo) + 1e-12, np.log(hi) - 1e-12, xtol=1e-15, rtol=1e-15)
        s_m = -np.exp(-lr)
        dE = modulus * np.sum(gammas * taus / (1.0 + s_m * taus) ** 2)
        J += np.exp(s_m * np.asarray(t, float)) / (s_m * dE)
    return J


def static_response(pos, links, fixed, loaded, direction, modulus, control="force"):
    """Instantaneous (elastic) linear-strain response of a network, assembled here:
    stiffness ``Kt Gm^T Gm`` over the free dofs.

    ``control="force"``: mean displacement of the loaded nodes along ``direction`` under a
    unit force per loaded node.  ``control="displacement"``: total reaction along the
    (axis-aligned) ``direction`` for a unit prescribed displacement of the loaded nodes,
    their other components free.  The long-time response is this with ``Kt gamma0``.
    """
    n_nodes, dim = pos.shape
    if control == "force":
        free = ~fixed
        dof_index = -np.ones((n_nodes, dim), dtype=int)
        dof_index[free] = np.arange(int(free.sum()))
        Gm = strain_gradient(pos, links, dof_index, int(free.sum()))
        f = np.zeros(Gm.shape[1])
        for node in loaded:
            for j in range(dim):
                if dof_index[node, j] >= 0:
                    f[dof_index[node, j]] += direction[j]
        x = np.linalg.solve(modulus * Gm.T @ Gm, f)
        return float(f @ x / len(loaded))
    Gf, h = _prescribed_split(pos, links, fixed, loaded, direction)
    # e = (I - Pf) h with Pf the projection on the range of Gf (free dofs in equilibrium)
    e = h - Gf @ np.linalg.lstsq(Gf, h, rcond=None)[0] if Gf.shape[1] else h
    return float(modulus * h @ e)


def creep_recovery(taus, gamma0, gammas, modulus, amplitude, static, t_off, t):
    """Force ``amplitude`` per loaded node on ``[0, t_off)``, linear strain, one spectrum on
    every link: the network's response is the device's creep-recovery scaled by the
    static compliance ``static`` (per unit load, at link modulus ``modulus``):
    ``amplitude * static * Kt [J(t) - H(t - t_off) J(t - t_off)]``, with ``J`` by residues.
    """
    t = np.asarray(t, dtype=float)
    J = lambda s: creep_compliance_by_residues(taus, gamma0, gammas, modulus, s)
    off = np.where(t >= t_off, J(np.maximum(t - t_off, 0.0)), 0.0)
    return amplitude * static * modulus * (J(t) - off)

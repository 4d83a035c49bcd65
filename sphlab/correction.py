"""Kernel-gradient correction (Randles & Libersky 1996; Bonet & Lok 1999).

The difference gradient (grad q)_i = sum_j V_j (q_j - q_i) grad_W_ij is exact for a
linear field q = c . x only when the first moment

    M_i = sum_j V_j grad_W_ij (x) r_ji = -sum_j V_j F_ij r_ij (x) r_ij,   r_ji = x_j - x_i,

equals the identity, which it does on a full regular lattice and nowhere else: on
disordered particles (grad q)_i = M_i c. The renormalised gradient

    grad~ W_ij = L_i grad_W_ij,   L_i = M_i^{-1},

makes every difference-form first derivative exact for linear fields. M_i is symmetric
(F_ij r_ij r_ij^T) and positive semi-definite (F <= 0); where it is near-singular (a
particle with few or one-sided neighbours: free surfaces, a detached particle) its
inverse is worthless, and L_i falls back to the identity (the uncorrected operator)
when the smaller eigenvalue of M_i is below :data:`MIN_EIGENVALUE`. The number of such
particles is what :func:`correction` reports.

Applied after the pair sum, the correction is one 2x2 product per particle:
sum_j V_j (q_j - q_i) L_i grad_W_ij = L_i (grad q)_i, and the corrected divergence of a
velocity is L_i : T_i with T_i^{ab} = sum_j w_j (v^a_j - v^a_i) grad_W^b_ij (the
uncorrected velocity-gradient tensor). Both step paths compute M_i from their own pairs
(fluid and images: ghosts and periodic copies complete the neighbourhood as in every
other operator), so they agree to round-off.
"""

from __future__ import annotations

import numpy as np

#: correction modes (``numerics.gradient_correction``)
GRADIENT_CORRECTIONS = ("none", "renormalised")
#: L_i = identity where the smaller eigenvalue of M_i (1 on a full lattice, about 1/2 at
#: a free surface) is below this
MIN_EIGENVALUE = 0.2


def moment(pairs, V_all: np.ndarray) -> np.ndarray:
    """M_i = -sum_j V_j F_ij r_ij (x) r_ij over directed :class:`~sphlab.neighbours.Pairs`
    (``V_all`` per point, fluid then images), shape (N, 2, 2)."""
    c = -V_all[pairs.j] * pairs.F
    rx, ry = pairs.r_ij[:, 0], pairs.r_ij[:, 1]
    n = pairs.n_fluid
    xx = np.bincount(pairs.i, weights=c * rx * rx, minlength=n)
    xy = np.bincount(pairs.i, weights=c * rx * ry, minlength=n)
    yy = np.bincount(pairs.i, weights=c * ry * ry, minlength=n)
    return _tensor(xx, xy, yy)


def moment_pairs(plist, V: np.ndarray, uniform: bool = False) -> np.ndarray:
    """:func:`moment` on the undirected :class:`~sphlab.neighbours.PairList` (``V`` per
    fluid particle): r_ab (x) r_ab is even, so both ends of a pair get the same term."""
    F, dx, dy = plist.F, plist.dx, plist.dy
    V_b, V_a = (None, None) if uniform else (plist.at_b(V), plist.at_a_ff(V))
    comps = []
    for da, db in ((dx, dx), (dx, dy), (dy, dy)):
        if uniform:
            comps.append(-V[0] * plist.sum_sym(
                plist.blockwise(0, lambda s, da=da, db=db: F[s] * da[s] * db[s])))
            continue
        comps.append(-plist.scatter(
            plist.blockwise(1, lambda s, da=da, db=db: V_b[s] * F[s] * da[s] * db[s]),
            plist.blockwise(2, lambda s, da=da, db=db: V_a[s] * F[s] * da[s] * db[s],
                            stop=plist.n_ff)))
    return _tensor(*comps)


def _tensor(xx: np.ndarray, xy: np.ndarray, yy: np.ndarray) -> np.ndarray:
    M = np.empty((len(xx), 2, 2))
    M[:, 0, 0], M[:, 0, 1], M[:, 1, 0], M[:, 1, 1] = xx, xy, xy, yy
    return M


def invert(M: np.ndarray, min_eigenvalue: float = MIN_EIGENVALUE
           ) -> tuple[np.ndarray, np.ndarray]:
    """(L, fallback): L_i = M_i^{-1} of the symmetric 2x2 moments, the identity where the
    smaller eigenvalue of M_i is below ``min_eigenvalue`` (``fallback`` True there)."""
    a, b, d = M[:, 0, 0], M[:, 0, 1], M[:, 1, 1]
    half_tr = 0.5 * (a + d)
    lam_min = half_tr - np.sqrt(0.25 * (a - d) ** 2 + b * b)
    fallback = ~(lam_min >= min_eigenvalue)  # NaN falls back too
    det = np.where(fallback, 1.0, a * d - b * b)
    L = np.empty_like(M)
    L[:, 0, 0] = np.where(fallback, 1.0, d / det)
    L[:, 1, 1] = np.where(fallback, 1.0, a / det)
    L[:, 0, 1] = L[:, 1, 0] = np.where(fallback, 0.0, -b / det)
    return L, fallback


def correction(pairs, V_all: np.ndarray, min_eigenvalue: float = MIN_EIGENVALUE
               ) -> tuple[np.ndarray, int]:
    """(L, number of fallback particles) on directed pairs."""
    L, fb = invert(moment(pairs, V_all), min_eigenvalue)
    return L, int(np.count_nonzero(fb))


def correction_pairs(plist, V: np.ndarray, uniform: bool = False,
                     min_eigenvalue: float = MIN_EIGENVALUE) -> tuple[np.ndarray, int]:
    """(L, number of fallback particles) on the pair list."""
    L, fb = invert(moment_pairs(plist, V, uniform), min_eigenvalue)
    return L, int(np.count_nonzero(fb))


def apply(L: np.ndarray, g: np.ndarray) -> np.ndarray:
    """L_i g_i for per-particle vectors g (N, 2): a corrected gradient from an
    uncorrected one."""
    return np.einsum("iab,ib->ia", L, g)


def contract(L: np.ndarray, T: np.ndarray) -> np.ndarray:
    """L_i : T_i = sum_ab L^ab T^ab (N,): the corrected divergence from the uncorrected
    velocity-gradient tensor T^ab = (grad v^a)^b."""
    return np.einsum("iab,iab->i", L, T)


#: viscous terms (``numerics.viscous_term``)
VISCOUS_TERMS = ("morris", "consistent", "consistent_two_scale")
#: ``numerics.viscous_inner_h``'s default: the two-scale term's inner smoothing length
#: h_1 = s h, the particle spacing at the configs' h/dx = 1.3
TWO_SCALE_INNER = 1.0 / 1.3


def consistent_viscosity(pairs, v_all: np.ndarray, m_all: np.ndarray, rho_all: np.ndarray,
                         mu_all: np.ndarray, backend: str = "auto") -> np.ndarray:
    """Viscous acceleration (mu/rho) lap v with the second-order consistent Laplacian of
    ``fatehi_manzari`` applied to each velocity component (length/time^2, (N, 2)):
    sum_j a_ij (mu_i + mu_j)/2 (v_j - v_i), a_ij its coefficients (k_ij = 2/(rho_i +
    rho_j) included), v_j the images' velocities (their own map per component). Exact for
    a quadratic velocity field in one fluid on any particle distribution; across a
    viscosity or density jump it is not consistent (the Morris form is the chapter's).

    ``backend`` (``numerics.pair_backend``: auto / numba / numpy, the rule of
    :func:`sphlab.pairloops.resolve`): compiled (sphlab.consistent_loops: two passes over
    the pairs, a_ij not stored) or the numpy form; the same to round-off."""
    from . import registry

    lap = registry.create("laplacians", "fatehi_manzari")
    lap.backend = backend
    return lap.viscous_acceleration(pairs, v_all, m_all, rho_all, mu_all)


def consistent_viscosity_pairs(plist, v: np.ndarray, m: np.ndarray, rho: np.ndarray,
                               mu: np.ndarray, backend: str = "auto",
                               h: float | None = None) -> np.ndarray:
    """:func:`consistent_viscosity` on a :class:`~sphlab.neighbours.PairList` at its last
    update (fluid velocities v, per-particle m, rho, mu): compiled on its undirected
    pairs (sphlab.consistent_loops.viscosity_pairlist, no directed pairs built), or, with
    ``backend`` numpy, the numpy form on ``plist.directed()``; the same to round-off.
    ``h``: the kernel's smoothing length, <= plist.h (default plist.h; the two-scale
    term's inner one, :func:`pairlist_F` / :func:`rescaled_pairs`)."""
    from . import registry

    lap = registry.create("laplacians", "fatehi_manzari")
    lap.backend = backend
    if lap.compiled():  # the Laplacian's own backend rule
        from . import consistent_loops

        F = None if h is None else pairlist_F(plist, h)
        return consistent_loops.viscosity_pairlist(plist, v, m, rho, mu,
                                                   lap.max_condition, F=F)[0]
    pairs = plist.directed()
    if h is not None:
        pairs = rescaled_pairs(pairs, h)
    im = pairs.images
    return consistent_viscosity(pairs, im.velocity(v), im.scalar(m), im.scalar(rho),
                                im.scalar(mu), backend=backend)


# ------------------------------------------------------------ the two-scale viscous term
def two_scale_weights(s: float) -> tuple[float, float]:
    """(a, b) of the two-scale viscous term a lap_{h_1} + b lap_h, h_1 = s h (0 < s < 1).

    The consistent Laplacian's leading error is the kernel's smoothing, C h^2 grad^4 v
    (C a moment of the kernel, the same at every h); a + b = 1 keeps it exact for
    quadratics and a s^2 + b = 0 cancels the h^2 term (Richardson extrapolation in the
    smoothing length, i.e. a fourth-order two-width kernel): a = 1/(1 - s^2),
    b = -s^2/(1 - s^2)."""
    s = float(s)
    if not 0.0 < s < 1.0:
        raise ValueError(f"numerics.viscous_inner_h = {s!r}; accepted: 0 < s < 1 (the "
                         "inner smoothing length as a fraction of h)")
    return 1.0 / (1.0 - s * s), -s * s / (1.0 - s * s)


def two_scale_dt_factor(s: float) -> float:
    """Factor on the explicit viscous limit 0.125 h^2 / nu for the two-scale term: its
    spectral radius is at most a |lap_{h_1}| ~ a |lap_h| / s^2, so s^2 / a = s^2 (1 - s^2)
    (0.24 at the default s = 1/1.3; measured on a periodic lattice the radius is 2.5x
    lap_h's, so the bound is conservative by 1.7x)."""
    a, _ = two_scale_weights(s)
    return float(s) ** 2 / a


def rescaled_pairs(pairs, h1: float):
    """The same pairs with the kernel evaluated at smoothing length h1 <= pairs.h (W, F,
    grad_W; the pairs beyond the kernel's radius at h1 get zeros)."""
    import dataclasses

    W, dW = pairs.kernel.W_and_dW_dr(pairs.r, h1)
    F = np.divide(dW, pairs.r, out=np.zeros_like(pairs.r), where=pairs.r > 0)
    return dataclasses.replace(pairs, W=np.asarray(W, dtype=float), F=F,
                               grad_W=pairs.r_ij * F[:, None], h=float(h1))


def pairlist_F(plist, h1: float) -> np.ndarray:
    """F = W'(r)/r at smoothing length h1 <= plist.h on a PairList's candidate pairs at
    its last update (zero beyond the list's own radius, as ``plist.F``)."""
    r = plist.r
    dW = plist.kernel.dW_dr(r, h1)
    F = np.divide(dW, r, out=np.zeros_like(r), where=r > 0)
    F *= plist.inside
    return F


def two_scale_viscosity(pairs, v_all: np.ndarray, m_all: np.ndarray, rho_all: np.ndarray,
                        mu_all: np.ndarray, s: float = TWO_SCALE_INNER,
                        backend: str = "auto") -> np.ndarray:
    """``numerics.viscous_term: consistent_two_scale`` (length/time^2, (N, 2)): a times
    :func:`consistent_viscosity` at h_1 = s h plus b times it at h
    (:func:`two_scale_weights`), on the same pairs. Exact for quadratic velocities like
    the consistent term; on a lattice its error on the Taylor-Green mode is 1/23 of it at
    h/dx = 1.3, s = 1/1.3 (benchmarks/tg_viscous_truncation.py)."""
    a, b = two_scale_weights(s)
    inner = consistent_viscosity(rescaled_pairs(pairs, s * pairs.h), v_all, m_all, rho_all,
                                 mu_all, backend=backend)
    outer = consistent_viscosity(pairs, v_all, m_all, rho_all, mu_all, backend=backend)
    return a * inner + b * outer


def two_scale_viscosity_pairs(plist, v: np.ndarray, m: np.ndarray, rho: np.ndarray,
                              mu: np.ndarray, s: float = TWO_SCALE_INNER,
                              backend: str = "auto") -> np.ndarray:
    """:func:`two_scale_viscosity` on a :class:`~sphlab.neighbours.PairList` at its last
    update: :func:`consistent_viscosity_pairs` at h_1 = s h and at h, combined."""
    a, b = two_scale_weights(s)
    inner = consistent_viscosity_pairs(plist, v, m, rho, mu, backend=backend,
                                       h=s * plist.h)
    outer = consistent_viscosity_pairs(plist, v, m, rho, mu, backend=backend)
    return a * inner + b * outer


# ------------------------------------------------------------ conservative divergence
#: ``exact_projection_conservative.consistency``: the constraints on the pair vectors
CONSERVATIVE_CONSISTENCIES = ("linear", "symmetrised", "zeroth")


def conservative_pairs(pairs, V_all: np.ndarray, consistency: str = "linear",
                       state: dict | None = None, sweeps: int = 2
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """Antisymmetric pair vectors of a conservative divergence
    (``exact_projection_conservative``, docs/operators.md).

    (D v)_i = (1/V_i) sum_j a_ij . v_j over the undirected pairs p = (i, j), i < j, with
    a_ij = b_p = -a_ji and zero row sums at every particle,

        sum_j a_ij = 0        (D 1 = 0; with the antisymmetry sum_i V_i (D v)_i = 0 for
                               every v: the columns of diag(V) D sum to zero),

    so that the adjoint gradient G = -diag(1/m) D^T diag(V), (G p)_i = (1/m_i) sum_j
    a_ij (p_j - p_i), annihilates constants. ``consistency``:

    - ``linear``: also sum_j a_ij (x) (x_j - x_i) = V_i I at every particle (D (B x) =
      tr B and G (c . x) = c / rho: exact for linear fields, both operators). b is the
      weighted least-norm change of the kernel-gradient vectors b0_p = V_i V_j
      grad_i W_ij: minimise sum_p |b_p - b0_p|^2 / omega_p, omega_p = V_i V_j W_ij, under
      the 6 constraints a particle; with the multipliers alpha_i (row sums) and beta_i
      (2 x 2, moment), b_p = b0_p + omega_p [(alpha_i - alpha_j) + (beta_i + beta_j)
      d_p], d_p = x_j - x_i, from one 6N x 6N sparse solve (direct). That system is
      badly conditioned (a smooth alpha with beta = grad alpha / 2 nearly cancels: the
      discrete divergence theorem ties the two constraint sets together), which makes it
      expensive: ~7 s a solve at 2,500 particles (docs/operators.md);
    - ``symmetrised``: only the row sums, from b0_p = V_i V_j (L_i + L_j)/2 grad_i W_ij
      (the renormalisation of both ends, antisymmetric): b_p = b0_p + omega_p (alpha_i -
      alpha_j), alpha from a weighted graph Laplacian (N x N, one factorisation for the
      two components; the virtual-face idea of Trask, Bochev & Perego 2019). Exact for
      linear fields only where L varies linearly;
    - ``zeroth``: the same from the kernel-gradient vectors b0_p = V_i V_j grad_i W_ij.

    ``state`` (a dict kept by the caller between steps; ``linear`` only) replaces the 6N
    direct solve by ``sweeps`` block Gauss-Seidel sweeps on the same least-norm system,
    warm-started from the multipliers of the previous call (same particles): a beta
    update for the moment (the 2N x 2N moment operator, twice, by Jacobi-preconditioned
    CG: it is well conditioned, cond ~ 7) and then an alpha update for the row sums (the
    graph Laplacian, direct). Each sweep ends with the row sums exact, so the divergence
    is conservative to round-off at every step; the moment error is what the sweeps have
    not yet removed (``info['moment_error']``), and it falls from step to step as long
    as the particles move little against the rate the sweeps converge at.

    The graph Laplacian's (and the 6N system's) null space alpha = constant is removed by
    pinning alpha of particle 0. Periodic images only (the images' velocity map must be
    the identity). Returns (I, J, b, info): the pairs' ends (fluid indices), b (P, 2),
    and {'constraint_residual', 'correction'} (max |row sum| (and moment error) relative
    to max V; RMS |b - b0| / RMS |b0|).
    """
    import scipy.sparse as sp
    import scipy.sparse.linalg as sla

    if consistency not in CONSERVATIVE_CONSISTENCIES:
        raise ValueError(f"consistency {consistency!r}; accepted: "
                         f"{', '.join(CONSERVATIVE_CONSISTENCIES)}")
    n = pairs.n_fluid
    src_j = pairs.src[pairs.j]
    keep = pairs.i < src_j
    I, J = pairs.i[keep], src_j[keep]
    d = -pairs.r_ij[keep]  # x_j - x_i
    V = V_all[:n]
    VV = V[I] * V[J]
    g = pairs.grad_W[keep]
    if consistency == "symmetrised":
        L = invert(moment(pairs, V_all))[0]
        g = 0.5 * np.einsum("pab,pb->pa", L[I] + L[J], g)
    b0 = VV[:, None] * g
    omega = VV * pairs.W[keep]
    P = len(I)
    if consistency == "linear" and state is not None:
        b, info = _tracked_linear(I, J, d, omega, b0, V, state, sweeps)
    elif consistency != "linear":
        alpha = np.zeros((n, 2))
        lu = _graph_laplacian_lu(I, J, omega, n)
        alpha[1:] = lu.solve(np.ascontiguousarray(-_row_sums(I, J, b0, n)[1:]))
        b = b0 + omega[:, None] * (alpha[I] - alpha[J])
        res = _row_sums(I, J, b, n)
        info = {"constraint_residual": float(np.max(np.abs(res)) / np.max(V))}
    else:
        # C: rows 6i + k (row sum, component k), 6i + 2 + 2k + l (moment kl); columns 2p + k
        rows, cols, vals = [], [], []
        pk = np.arange(P)
        for k in range(2):
            c = 2 * pk + k
            rows += [6 * I + k, 6 * J + k]
            cols += [c, c]
            vals += [np.ones(P), -np.ones(P)]
            for l in range(2):
                rows += [6 * I + 2 + 2 * k + l, 6 * J + 2 + 2 * k + l]
                cols += [c, c]
                vals += [d[:, l], d[:, l]]
        C = sp.csr_matrix((np.concatenate(vals),
                           (np.concatenate(rows), np.concatenate(cols))), shape=(6 * n, 2 * P))
        t = np.zeros((n, 6))
        t[:, 2] = t[:, 5] = V  # moment = V_i I (entries xx and yy)
        om2 = np.repeat(omega, 2)
        r = t.ravel() - C @ b0.ravel()
        A = (C @ sp.diags(om2) @ C.T).tocsc()
        mu = np.zeros(6 * n)
        mu[2:] = sla.splu(A[2:, 2:]).solve(r[2:])  # alpha_0 pinned
        b = b0 + (om2 * (C.T @ mu)).reshape(P, 2)
        res = t.ravel() - C @ b.ravel()
        info = {"constraint_residual": float(np.max(np.abs(res)) / np.max(V))}
    info["correction"] = float(np.sqrt(np.mean((b - b0) ** 2) / np.mean(b0 ** 2)))
    return I, J, b, info


def _graph_laplacian_lu(I, J, omega, n):
    """LU of the weighted graph Laplacian of the pairs (weights omega) without the row and
    column of particle 0 (its null space alpha = constant pinned at alpha_0 = 0)."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as sla

    Lg = sp.csr_matrix((np.concatenate([-omega, -omega]),
                        (np.concatenate([I, J]), np.concatenate([J, I]))), shape=(n, n))
    Lg = (Lg + sp.diags(np.bincount(I, omega, n) + np.bincount(J, omega, n))).tocsc()
    return sla.splu(Lg[1:, 1:])


def _row_sums(I, J, b, n):
    return np.stack([np.bincount(I, b[:, k], n) - np.bincount(J, b[:, k], n)
                     for k in range(2)], axis=1)


def _moments(I, J, b, d, n):
    M = np.empty((n, 2, 2))
    for k in range(2):
        for l in range(2):
            w = b[:, k] * d[:, l]
            M[:, k, l] = np.bincount(I, w, n) + np.bincount(J, w, n)
    return M


def _tracked_linear(I, J, d, omega, b0, V, state, sweeps):
    """:func:`conservative_pairs`' ``linear`` constraints by warm-started block
    Gauss-Seidel sweeps (beta: the moment, CG; alpha: the row sums, direct)."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as sla

    n = len(V)
    alpha, beta = state.get("alpha"), state.get("beta")
    if alpha is None or len(alpha) != n:
        alpha, beta = np.zeros((n, 2)), np.zeros((n, 2, 2))
    # the moment operator on one row q of beta: (T q)_i,l = sum_p omega (q_i + q_j).d d_l
    rows, cols, vals = [], [], []
    for l in range(2):
        for m_ in range(2):
            w = omega * d[:, m_] * d[:, l]
            for a_, c_ in ((I, I), (I, J), (J, I), (J, J)):
                rows.append(2 * a_ + l)
                cols.append(2 * c_ + m_)
                vals.append(w)
    T = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(2 * n, 2 * n))
    T_diag = T.diagonal()
    prec = sla.LinearOperator(T.shape, matvec=lambda z: z / T_diag)
    lu = _graph_laplacian_lu(I, J, omega, n)

    def pair_terms(a, bt):
        return omega[:, None] * ((a[I] - a[J]) + np.einsum("pkm,pm->pk", bt[I] + bt[J], d))

    b = b0 + pair_terms(alpha, beta)
    eye = V[:, None, None] * np.eye(2)
    cg_its = 0
    for _ in range(max(int(sweeps), 1)):
        E = eye - _moments(I, J, b, d, n)
        d_beta = np.empty((n, 2, 2))
        for k in range(2):
            it = [0]
            q, _info = sla.cg(T, E[:, k, :].ravel(), rtol=1e-10, maxiter=500, M=prec,
                              callback=lambda _x, it=it: it.__setitem__(0, it[0] + 1))
            cg_its += it[0]
            d_beta[:, k, :] = q.reshape(n, 2)
        beta = beta + d_beta
        b = b + pair_terms(np.zeros((n, 2)), d_beta)
        d_alpha = np.zeros((n, 2))
        d_alpha[1:] = lu.solve(np.ascontiguousarray(-_row_sums(I, J, b, n)[1:]))
        alpha = alpha + d_alpha
        b = b + pair_terms(d_alpha, np.zeros((n, 2, 2)))
    state["alpha"], state["beta"] = alpha, beta
    res = _row_sums(I, J, b, n)
    moment_error = float(np.max(np.abs(_moments(I, J, b, d, n) - eye)) / np.max(V))
    return b, {"constraint_residual": float(np.max(np.abs(res)) / np.max(V)),
               "moment_error": moment_error, "cg_iterations": cg_its}


def conservative_divergence(pairs, V_all: np.ndarray, consistency: str = "linear",
                            state: dict | None = None, sweeps: int = 2):
    """((D_x, D_y), info) of :func:`conservative_pairs`: (D v)_i = sum_a (D_a v^a)_i,
    (N, N) sparse matrices with zero row sums and zero V-weighted column sums."""
    import scipy.sparse as sp

    n = pairs.n_fluid
    I, J, b, info = conservative_pairs(pairs, V_all, consistency, state, sweeps)
    inv_V = sp.diags(1.0 / V_all[:n])
    D = []
    for k in range(2):
        A = sp.csr_matrix((np.concatenate([b[:, k], -b[:, k]]),
                           (np.concatenate([I, J]), np.concatenate([J, I]))), shape=(n, n))
        D.append((inv_V @ A).tocsr())
    return tuple(D), info

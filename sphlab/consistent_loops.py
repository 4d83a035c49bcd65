"""Compiled (numba) form of the second-order consistent Laplacian's coefficients
(``fatehi_manzari``, plugins/laplacians.py) and of the consistent viscous term
(``numerics.viscous_term: consistent``, :func:`sphlab.correction.consistent_viscosity`).

Two passes over the directed :class:`~sphlab.neighbours.Pairs`, each particle's pairs
in their order (serially, or in parallel over the particles from two threads on: a fixed
order per particle either way, so the results do not depend on the thread count):

1. :func:`_one_particle`: per particle the sums the numpy form takes with bincounts
   (the moment M_i, Q^{mn}_l, and eta^{ab}_l and P^{ab,mn} as their 4 distinct cubic and
   5 distinct quartic moments of s = V_j F_ij / r_ij^2: 18 numbers), then in the same
   loop the particle's 2x2 and 3x3 work (:func:`_finish_particle`): L_i = M_i^{-1} and
   its fallback (:func:`sphlab.correction.invert`'s formulas), C_i, the condition flag,
   beta_i from C_i^T beta_i = (1, 1, 0) (Cramer's rule: the cofactors also give
   |C_i^{-1}|_F) and eta_i = sum_k beta_k eta^{k};
2. :func:`_one_row`: a_ij (the Cleary-Monaghan coefficient in the fallback rows) times
   2 / (rho_i + rho_j), stored and/or summed into the viscous acceleration
   sum_j a_ij (mu_i + mu_j)/2 (v_j - v_i).

The condition test selects the rows of ``~(cond_2(C_i) < max_condition)`` without an SVD
where it can: for a 3x3 matrix cond_2 <= cond_F <= 3 cond_2 (cond_F = |C|_F |C^{-1}|_F),
so cond_F below the limit is a good row and cond_F / 3 above it a bad one, each with a
relative margin (:func:`margin`) for the round-off of either evaluation; the rows between
(and any non-finite cond_F) get numpy's ``np.linalg.cond`` afterwards, the numpy form's
own test (:func:`_resolve`). The rows whose moment falls back need no test.

:func:`viscosity_pairlist` does the same on a :class:`~sphlab.neighbours.PairList`'s
undirected pairs (each pair read once a pass, its terms added to both ends; serial),
without building ``PairList.directed()`` (~4 ms a step at 10^4 particles, as much as the
compiled viscous term itself).

The formulas are the numpy form's, rearranged (the symmetric moments summed once), so
the results agree with it to round-off, not to the bit (tests/test_consistent_compiled.py).
"""

from __future__ import annotations

import numpy as np

from . import pairloops

try:  # pragma: no cover - depends on the environment
    from numba import njit, prange
except ImportError:  # pragma: no cover
    njit = None

#: the flags of pass 1: a row keeps its consistent coefficients, falls back to
#: Cleary-Monaghan, or needs the exact cond_2 (between the Frobenius bounds)
GOOD, BAD, UNDECIDED = 0, 1, 2


def available() -> bool:
    """Whether the compiled form can run (numba installed)."""
    return njit is not None and pairloops.available()


def margin(max_condition: float) -> float:
    """Relative margin of the Frobenius bounds: cond_2 near max_condition carries a
    relative error ~ eps cond_2 in either evaluation (numpy's SVD, the adjugate here)."""
    return 1e-6 + 1e3 * np.finfo(float).eps * float(max_condition)


def rows(i: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(ptr, order): the pairs of particle r are order[ptr[r]:ptr[r + 1]] in their own
    order (order empty when the pairs are sorted by i already: the identity)."""
    i = np.asarray(i)
    counts = np.bincount(i, minlength=n)
    ptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(counts, out=ptr[1:])
    if len(i) > 1 and not bool(np.all(i[1:] >= i[:-1])):
        return ptr, np.argsort(i, kind="stable").astype(np.int64)
    return ptr, np.empty(0, dtype=np.int64)


if njit is not None:
    _jit = njit(cache=True, nogil=True)
    _pjit = njit(cache=True, nogil=True, parallel=True)

    @_jit
    def _condition_and_beta(a00, a01, a02, a10, a11, a12, a20, a21, a22):
        """(cond_F = |C|_F |C^{-1}|_F, beta with C^T beta = (1, 1, 0)) of a 3x3 matrix C
        from its cofactors (C^{-T} = cof(C) / det: Cramer's rule); cond_F = inf and
        beta = NaN where det = 0 (such a row falls back)."""
        c00 = a11 * a22 - a12 * a21
        c01 = a12 * a20 - a10 * a22
        c02 = a10 * a21 - a11 * a20
        c10 = a02 * a21 - a01 * a22
        c11 = a00 * a22 - a02 * a20
        c12 = a01 * a20 - a00 * a21
        c20 = a01 * a12 - a02 * a11
        c21 = a02 * a10 - a00 * a12
        c22 = a00 * a11 - a01 * a10
        det = a00 * c00 + a01 * c01 + a02 * c02
        if det == 0.0:
            return np.inf, np.nan, np.nan, np.nan
        nC = (a00 * a00 + a01 * a01 + a02 * a02 + a10 * a10 + a11 * a11 + a12 * a12
              + a20 * a20 + a21 * a21 + a22 * a22)
        nA = (c00 * c00 + c01 * c01 + c02 * c02 + c10 * c10 + c11 * c11 + c12 * c12
              + c20 * c20 + c21 * c21 + c22 * c22)
        return (np.sqrt(nC) * np.sqrt(nA) / abs(det), (c00 + c01) / det,
                (c10 + c11) / det, (c20 + c21) / det)

    @_jit
    def _one_particle(i, ptr, order, j, r_ij, g_ij, F, V_all, min_eig, max_cond,
                      rel_margin, L_out, beta_out, eta_out, C_out, flag):
        """Pass 1 for particle i (module docstring)."""
        ident = order.shape[0] == 0
        # with s = V_j F / r^2 and d = x_j - x_i = -r_ij: omega^{ab} = s r_a r_b,
        # eta^{ab}_l = -sum s r_a r_b r_l (4 distinct cubic moments), P^{ab,mn} = sum s
        # r_a r_b r_m r_n (5 distinct quartic ones), Q^{mn}_l = sum V_j r_m r_n gradW_l
        mxx = mxy = myy = 0.0
        q00 = q01 = q10 = q11 = q20 = q21 = 0.0  # Q^{mn}_l, mn = xx, yy, xy
        c30 = c21 = c12 = c03 = 0.0  # sum s x^3, x^2 y, x y^2, y^3
        c40 = c31 = c22 = c13 = c04 = 0.0  # sum s x^4, x^3 y, x^2 y^2, x y^3, y^4
        for e in range(ptr[i], ptr[i + 1]):
            p = e if ident else order[e]
            Vj = V_all[j[p]]
            x = r_ij[p, 0]
            y = r_ij[p, 1]
            f = F[p]
            xx = x * x
            yy = y * y
            xy = x * y
            c = -Vj * f
            mxx += c * xx
            mxy += c * xy
            myy += c * yy
            r2 = xx + yy
            sw = Vj * f / r2 if r2 > 0.0 else 0.0
            sxx = sw * xx
            syy = sw * yy
            c30 += sxx * x
            c21 += sxx * y
            c12 += syy * x
            c03 += syy * y
            c40 += sxx * xx
            c31 += sxx * xy
            c22 += sxx * yy
            c13 += syy * xy
            c04 += syy * yy
            vg0 = Vj * g_ij[p, 0]
            vg1 = Vj * g_ij[p, 1]
            q00 += xx * vg0
            q01 += xx * vg1
            q10 += yy * vg0
            q11 += yy * vg1
            q20 += xy * vg0
            q21 += xy * vg1
        _finish_particle(i, mxx, mxy, myy, q00, q01, q10, q11, q20, q21, c30, c21, c12,
                         c03, c40, c31, c22, c13, c04, min_eig, max_cond, rel_margin,
                         L_out, beta_out, eta_out, C_out, flag)

    @_jit
    def _finish_particle(i, mxx, mxy, myy, q00, q01, q10, q11, q20, q21, c30, c21, c12,
                         c03, c40, c31, c22, c13, c04, min_eig, max_cond, rel_margin,
                         L_out, beta_out, eta_out, C_out, flag):
        """Particle i's 2x2 and 3x3 work from its sums (M_i; Q^{mn}_l; the cubic and
        quartic moments c_pq = sum s x^p y^q of s = V_j F / r^2)."""
        # L_i = M_i^{-1}, the identity where lam_min(M_i) < min_eig (correction.invert)
        half_tr = 0.5 * (mxx + myy)
        lam_min = half_tr - np.sqrt(0.25 * (mxx - myy) ** 2 + mxy * mxy)
        fb = not (lam_min >= min_eig)
        if fb:
            l00 = 1.0
            l01 = 0.0
            l11 = 1.0
        else:
            det = mxx * myy - mxy * mxy
            l00 = myy / det
            l11 = mxx / det
            l01 = -mxy / det
        L_out[i, 0] = l00
        L_out[i, 1] = l01
        L_out[i, 2] = l01
        L_out[i, 3] = l11
        # (L Q^{mn})_l
        a0 = l00 * q00 + l01 * q01
        a1 = l01 * q00 + l11 * q01
        b0 = l00 * q10 + l01 * q11
        b1 = l01 * q10 + l11 * q11
        d0 = l00 * q20 + l01 * q21
        d1 = l01 * q20 + l11 * q21
        # C^{ab,mn} = 1/2 (P^{ab,mn} - eta^{ab} . (L Q^{mn})), the column mn = xy doubled;
        # eta^{xx} = -(c30, c21), eta^{yy} = -(c12, c03), eta^{xy} = -(c21, c12)
        C00 = 0.5 * (c40 + (c30 * a0 + c21 * a1))
        C01 = 0.5 * (c22 + (c30 * b0 + c21 * b1))
        C02 = 0.5 * (c31 + (c30 * d0 + c21 * d1)) * 2.0
        C10 = 0.5 * (c22 + (c12 * a0 + c03 * a1))
        C11 = 0.5 * (c04 + (c12 * b0 + c03 * b1))
        C12 = 0.5 * (c13 + (c12 * d0 + c03 * d1)) * 2.0
        C20 = 0.5 * (c31 + (c21 * a0 + c12 * a1))
        C21 = 0.5 * (c13 + (c21 * b0 + c12 * b1))
        C22 = 0.5 * (c22 + (c21 * d0 + c12 * d1)) * 2.0
        C_out[i, 0] = C00
        C_out[i, 1] = C01
        C_out[i, 2] = C02
        C_out[i, 3] = C10
        C_out[i, 4] = C11
        C_out[i, 5] = C12
        C_out[i, 6] = C20
        C_out[i, 7] = C21
        C_out[i, 8] = C22
        if fb:
            flag[i] = 1  # BAD
            be0 = 1.0
            be1 = 1.0
            be2 = 0.0
        else:
            cf, be0, be1, be2 = _condition_and_beta(C00, C01, C02, C10, C11, C12, C20,
                                                    C21, C22)
            if not np.isfinite(cf):
                flag[i] = 2  # UNDECIDED: numpy's cond decides
            elif cf * (1.0 + rel_margin) < max_cond:
                flag[i] = 0  # GOOD: cond_2 <= cond_F < max_cond
            elif cf > 3.0 * max_cond * (1.0 + rel_margin):
                flag[i] = 1  # BAD: cond_2 >= cond_F / 3 > max_cond
            else:
                flag[i] = 2
        beta_out[i, 0] = be0
        beta_out[i, 1] = be1
        beta_out[i, 2] = be2
        # eta_i = sum_k beta_k eta^{k}
        eta_out[i, 0] = -(be0 * c30 + be1 * c12 + be2 * c21)
        eta_out[i, 1] = -(be0 * c21 + be1 * c03 + be2 * c12)

    @_jit
    def _particle_terms(ptr, order, j, r_ij, g_ij, F, V_all, min_eig, max_cond,
                        rel_margin, L_out, beta_out, eta_out, C_out, flag):
        for i in range(ptr.shape[0] - 1):
            _one_particle(i, ptr, order, j, r_ij, g_ij, F, V_all, min_eig, max_cond,
                          rel_margin, L_out, beta_out, eta_out, C_out, flag)

    @_pjit
    def _particle_terms_p(ptr, order, j, r_ij, g_ij, F, V_all, min_eig, max_cond,
                          rel_margin, L_out, beta_out, eta_out, C_out, flag):
        for i in prange(ptr.shape[0] - 1):
            _one_particle(i, ptr, order, j, r_ij, g_ij, F, V_all, min_eig, max_cond,
                          rel_margin, L_out, beta_out, eta_out, C_out, flag)

    @_jit
    def _one_row(i, ptr, order, j, r_ij, g_ij, F, V_all, rho_all, L, beta, eta, bad,
                 a_out, v_all, mu_all, acc):
        """Pass 2 for particle i: a_ij into a_out (when it has a place per pair) and,
        when acc has a row per particle, sum_j a_ij (mu_i + mu_j)/2 (v_j - v_i)."""
        ident = order.shape[0] == 0
        store = a_out.shape[0] == F.shape[0]
        visc = acc.shape[0] == ptr.shape[0] - 1
        bi = bad[i]
        b0 = beta[i, 0]
        b1 = beta[i, 1]
        b2 = beta[i, 2]
        e0 = eta[i, 0]
        e1 = eta[i, 1]
        l00 = L[i, 0]
        l01 = L[i, 1]
        l10 = L[i, 2]
        l11 = L[i, 3]
        rho_i = rho_all[i]
        sx = 0.0
        sy = 0.0
        for e in range(ptr[i], ptr[i + 1]):
            p = e if ident else order[e]
            jj = j[p]
            Vj = V_all[jj]
            f = F[p]
            if bi:
                a = -Vj * 2.0 * f  # Cleary-Monaghan's a_ij times rho
            else:
                x = r_ij[p, 0]
                y = r_ij[p, 1]
                xx = x * x
                yy = y * y
                r2 = xx + yy
                sw = Vj * f / r2 if r2 > 0.0 else 0.0
                c = sw * (b0 * xx + b1 * yy + b2 * (x * y))  # beta_i . omega_ij
                g0 = g_ij[p, 0]
                g1 = g_ij[p, 1]
                a = c - Vj * (e0 * (l00 * g0 + l01 * g1) + e1 * (l10 * g0 + l11 * g1))
            a = a * 2.0 / (rho_i + rho_all[jj])
            if store:
                a_out[p] = a
            if visc:
                cm = a * 0.5 * (mu_all[i] + mu_all[jj])
                sx += cm * (v_all[jj, 0] - v_all[i, 0])
                sy += cm * (v_all[jj, 1] - v_all[i, 1])
        if visc:
            acc[i, 0] = sx
            acc[i, 1] = sy

    @_jit
    def _pair_terms(ptr, order, j, r_ij, g_ij, F, V_all, rho_all, L, beta, eta, bad,
                    a_out, v_all, mu_all, acc):
        for i in range(ptr.shape[0] - 1):
            _one_row(i, ptr, order, j, r_ij, g_ij, F, V_all, rho_all, L, beta, eta, bad,
                     a_out, v_all, mu_all, acc)

    @_pjit
    def _pair_terms_p(ptr, order, j, r_ij, g_ij, F, V_all, rho_all, L, beta, eta, bad,
                      a_out, v_all, mu_all, acc):
        for i in prange(ptr.shape[0] - 1):
            _one_row(i, ptr, order, j, r_ij, g_ij, F, V_all, rho_all, L, beta, eta, bad,
                     a_out, v_all, mu_all, acc)


    @_jit
    def _pairlist_sums(a, b, src_b, n_ff, dx, dy, xs, ys, F, V, n):
        """Pass 1's sums on the undirected pairs of a PairList, to both ends (n, 18):
        the b end of a fluid-fluid pair sees r_ba = -r_ab and grad W_ba = -grad W_ab
        (the odd moments change sign), V of the other end; candidates beyond r_c have
        F = 0 and add zeros."""
        S = np.zeros((n, 18))
        for k in range(a.shape[0]):
            i = a[k]
            x, y = pairloops._r_ab(dx, dy, xs, ys, i, b[k], k)
            f = F[k]
            xx = x * x
            yy = y * y
            xy = x * y
            r2 = xx + yy
            g0 = x * f
            g1 = y * f
            for end in range(2):
                if end == 0:
                    r = i
                    Vj = V[src_b[k]]
                    sg = 1.0
                elif k < n_ff:
                    r = b[k]
                    Vj = V[i]
                    sg = -1.0
                else:
                    break
                c = -Vj * f
                S[r, 0] += c * xx
                S[r, 1] += c * xy
                S[r, 2] += c * yy
                vg0 = Vj * g0 * sg
                vg1 = Vj * g1 * sg
                S[r, 3] += xx * vg0
                S[r, 4] += xx * vg1
                S[r, 5] += yy * vg0
                S[r, 6] += yy * vg1
                S[r, 7] += xy * vg0
                S[r, 8] += xy * vg1
                sw = Vj * f / r2 if r2 > 0.0 else 0.0
                sxx = sw * xx
                syy = sw * yy
                S[r, 9] += sg * (sxx * x)
                S[r, 10] += sg * (sxx * y)
                S[r, 11] += sg * (syy * x)
                S[r, 12] += sg * (syy * y)
                S[r, 13] += sxx * xx
                S[r, 14] += sxx * xy
                S[r, 15] += sxx * yy
                S[r, 16] += syy * xy
                S[r, 17] += syy * yy
        return S

    @_jit
    def _pairlist_particles(S, min_eig, max_cond, rel_margin, L_out, beta_out, eta_out,
                            C_out, flag):
        for i in range(S.shape[0]):
            _finish_particle(i, S[i, 0], S[i, 1], S[i, 2], S[i, 3], S[i, 4], S[i, 5],
                             S[i, 6], S[i, 7], S[i, 8], S[i, 9], S[i, 10], S[i, 11],
                             S[i, 12], S[i, 13], S[i, 14], S[i, 15], S[i, 16], S[i, 17],
                             min_eig, max_cond, rel_margin, L_out, beta_out, eta_out,
                             C_out, flag)

    @_jit
    def _pair_coefficient(x, y, f, Vj, bi, b0, b1, b2, e0, e1, l00, l01, l10, l11):
        """a_ij (before k_ij) of one directed pair: r_ij = (x, y), grad W = F r_ij."""
        if bi:
            return -Vj * 2.0 * f
        xx = x * x
        yy = y * y
        r2 = xx + yy
        sw = Vj * f / r2 if r2 > 0.0 else 0.0
        c = sw * (b0 * xx + b1 * yy + b2 * (x * y))
        g0 = x * f
        g1 = y * f
        return c - Vj * (e0 * (l00 * g0 + l01 * g1) + e1 * (l10 * g0 + l11 * g1))

    @_jit
    def _pairlist_viscosity(a, b, src_b, n_ff, dx, dy, xs, ys, F, V, rho, mu, L, beta,
                            eta, bad, vx, vy, n):
        """Pass 2 on the undirected pairs: sum_j a_ij (mu_i + mu_j)/2 (v_j - v_i) to
        both ends (the b end of a fluid-fluid pair with r_ba = -r_ab)."""
        acc = np.zeros((n, 2))
        for k in range(a.shape[0]):
            i = a[k]
            jb = b[k]
            s = src_b[k]
            x, y = pairloops._r_ab(dx, dy, xs, ys, i, jb, k)
            f = F[k]
            c = _pair_coefficient(x, y, f, V[s], bad[i], beta[i, 0], beta[i, 1],
                                  beta[i, 2], eta[i, 0], eta[i, 1], L[i, 0], L[i, 1],
                                  L[i, 2], L[i, 3])
            c = c * 2.0 / (rho[i] + rho[s]) * 0.5 * (mu[i] + mu[s])
            ux = vx[jb] - vx[i]
            uy = vy[jb] - vy[i]
            acc[i, 0] += c * ux
            acc[i, 1] += c * uy
            if k < n_ff:
                c = _pair_coefficient(-x, -y, f, V[i], bad[jb], beta[jb, 0], beta[jb, 1],
                                      beta[jb, 2], eta[jb, 0], eta[jb, 1], L[jb, 0],
                                      L[jb, 1], L[jb, 2], L[jb, 3])
                c = c * 2.0 / (rho[jb] + rho[i]) * 0.5 * (mu[jb] + mu[i])
                acc[jb, 0] -= c * ux
                acc[jb, 1] -= c * uy
        return acc

def _parallel() -> bool:
    """Whether the passes run in parallel over the particles (from two threads on, as
    the pair list's per-particle sums; the same results to the bit either way)."""
    return pairloops.threads() >= 2


def _f64(q) -> np.ndarray:
    return np.ascontiguousarray(q, dtype=float)


def particle_terms(pairs, m_all: np.ndarray, rho_all: np.ndarray, max_condition: float,
                   min_eigenvalue: float | None = None) -> dict:
    """Pass 1 and the condition test: {'ptr', 'order', 'L' (N, 4: xx, xy, yx, yy),
    'beta' (N, 3), 'eta' (N, 2), 'C' (N, 9), 'bad' (N,) bool, 'n_undecided'}."""
    from .correction import MIN_EIGENVALUE

    n = pairs.n_fluid
    ptr, order = rows(pairs.i, n)
    r_ij, g = pairs.r_ij, pairs.grad_W
    V_all = _f64(m_all) / _f64(rho_all)
    L = np.empty((n, 4))
    beta = np.empty((n, 3))
    eta = np.empty((n, 2))
    C = np.empty((n, 9))
    flag = np.empty(n, dtype=np.int8)
    j = np.ascontiguousarray(pairs.j, dtype=np.int64)
    run = _particle_terms_p if _parallel() else _particle_terms
    run(ptr, order, j, _f64(r_ij), _f64(g), _f64(pairs.F), V_all,
                    float(MIN_EIGENVALUE if min_eigenvalue is None else min_eigenvalue),
                    float(max_condition), margin(max_condition), L, beta, eta, C, flag)
    bad = _resolve(flag, C, max_condition)
    return {"ptr": ptr, "order": order, "j": j, "V_all": V_all, "L": L, "beta": beta,
            "eta": eta, "C": C, "bad": bad,
            "n_undecided": int(np.count_nonzero(flag == UNDECIDED))}


def _resolve(flag: np.ndarray, C: np.ndarray, max_condition: float) -> np.ndarray:
    """The fallback rows: pass 1's BAD, and of its UNDECIDED rows those where numpy's
    cond_2 (the numpy form's own test) is not below max_condition."""
    bad = flag == BAD
    und = np.flatnonzero(flag == UNDECIDED)
    if len(und):
        with np.errstate(all="ignore"):
            cond = np.linalg.cond(C[und].reshape(-1, 3, 3))
        bad[und] = ~(cond < max_condition)
    return bad


def _pass2(pairs, t: dict, rho_all, store: bool, v_all=None, mu_all=None):
    n = pairs.n_fluid
    r_ij, g = pairs.r_ij, pairs.grad_W
    a_out = np.empty(len(pairs.i) if store else 0)
    visc = v_all is not None
    acc = np.empty((n if visc else 0, 2))
    v = _f64(v_all) if visc else np.empty((0, 2))
    mu = _f64(mu_all) if visc else np.empty(0)
    run = _pair_terms_p if _parallel() else _pair_terms
    run(t["ptr"], t["order"], t["j"], _f64(r_ij), _f64(g), _f64(pairs.F), t["V_all"],
        _f64(rho_all), t["L"], t["beta"], t["eta"], t["bad"], a_out, v, mu, acc)
    return a_out, acc


def coefficients(pairs, m_all: np.ndarray, rho_all: np.ndarray, max_condition: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """(a_ij of every directed pair, k_ij = 2/(rho_i + rho_j) included; the fallback
    rows (N,) bool): ``FatehiManzari._coefficients`` compiled."""
    t = particle_terms(pairs, m_all, rho_all, max_condition)
    return _pass2(pairs, t, rho_all, True)[0], t["bad"]


def viscosity(pairs, v_all: np.ndarray, m_all: np.ndarray, rho_all: np.ndarray,
              mu_all: np.ndarray, max_condition: float) -> tuple[np.ndarray, np.ndarray]:
    """(sum_j a_ij (mu_i + mu_j)/2 (v_j - v_i) (N, 2); the fallback rows (N,) bool):
    :func:`sphlab.correction.consistent_viscosity` compiled, a_ij not stored."""
    t = particle_terms(pairs, m_all, rho_all, max_condition)
    return _pass2(pairs, t, rho_all, False, v_all, mu_all)[1], t["bad"]


def viscosity_pairlist(plist, v: np.ndarray, m: np.ndarray, rho: np.ndarray,
                       mu: np.ndarray, max_condition: float, F: np.ndarray | None = None
                       ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`viscosity` on a :class:`~sphlab.neighbours.PairList`'s undirected pairs
    at its last update (fluid velocities v, per-particle m, rho, mu), without the
    directed pairs (``PairList.directed``): each pair read once a pass, its terms added
    to both ends (serial). The same sums as on ``plist.directed()`` to round-off (the
    candidates beyond r_c add zeros). ``F``: W'(r)/r of each candidate pair at another
    smoothing length (the two-scale term's inner one, sphlab.correction.pairlist_F);
    default ``plist.F``."""
    from .correction import MIN_EIGENVALUE

    n = plist.n_fluid
    V = _f64(m) / _f64(rho)
    dx, dy, xs, ys = plist.r_ab_args()
    a, b, src_b, F = plist.a, plist.b, plist.src_b, _f64(plist.F if F is None else F)
    S = _pairlist_sums(a, b, src_b, plist.n_ff, dx, dy, xs, ys, F, V, n)
    L = np.empty((n, 4))
    beta = np.empty((n, 3))
    eta = np.empty((n, 2))
    C = np.empty((n, 9))
    flag = np.empty(n, dtype=np.int8)
    _pairlist_particles(S, float(MIN_EIGENVALUE), float(max_condition),
                        margin(max_condition), L, beta, eta, C, flag)
    bad = _resolve(flag, C, max_condition)
    v_all = plist.images.velocity(np.asarray(v, dtype=float))
    acc = _pairlist_viscosity(a, b, src_b, plist.n_ff, dx, dy, xs, ys, F, V, _f64(rho),
                              _f64(mu), L, beta, eta, bad, _f64(v_all[:, 0]),
                              _f64(v_all[:, 1]), n)
    return acc, bad

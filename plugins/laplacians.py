"""Built-in discretisations of div((1/rho) grad p) on the particles.

All are written as (L p)_i = sum_j a_ij (p_j - p_i), so constants are in the null space
exactly. With F_ij = (x_ij . grad_i W_ij) / |x_ij|^2 (<= 0) and V_j = m_j / rho_j:

- ``cleary_monaghan`` (the chapter): a_ij = -V_j 4/(rho_i + rho_j) F_ij, the "SPH Taylor"
  Laplacian with Cleary & Monaghan's harmonic mean 4 k_i k_j/(k_i + k_j) of k = 1/rho.
  The chapter's final formula prints x_ij/|x_ij|; the derivation gives x_ij/|x_ij|^2,
  which is used here (METHOD.md, open point).
- ``arithmetic_mean``: the same with k_i + k_j = 1/rho_i + 1/rho_j.
- ``morris``: Brookshaw/Morris (Cummins & Rudman 1999):
  a_ij = -m_j 8/(rho_i + rho_j)^2 (x_ij . grad_i W_ij) / (|x_ij|^2 + eta^2), eta^2 = 0.01 h^2.
- ``kernel_second_derivative``: a_ij = V_j 2/(rho_i + rho_j) lap W(r_ij), the form the
  chapter argues against (its weights change sign inside the support: not an M-matrix).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from sphlab.interfaces import Laplacian, PoissonSystem


def _rho_ij(pairs, rho):
    """The two densities a pair's mean is taken of: rho_i and rho_j, or the pair's own
    density twice when the step integrates it across the interface (``pairs.rho_pair``,
    numerics.interface_density: segment; the mean of the two is then rho_pair)."""
    rho_p = getattr(pairs, "rho_pair", None)
    if rho_p is not None:
        return rho_p, rho_p
    return rho[pairs.i], rho[pairs.j]


class ClearyMonaghan(Laplacian):
    """SPH Taylor Laplacian with the harmonic density mean 4/(rho_i + rho_j) (chapter 7)."""

    description = "SPH Taylor form, harmonic mean 4/(rho_i+rho_j) (the chapter's PPE)"
    interface_density = True  # reads pairs.rho_pair (_rho_ij)
    symmetric = True
    definite = True
    expected_order = 2.0  # O(h^2); measured 1.95 (sphlab.testing convergence check, h ~ dx^1/2)
    #: what the contract suite measures with its reference kernel (sphlab.testing.checks):
    #: err = C h^2 to 2.7% on the convergence refinement; worst lattice quadratic error over
    #: h/dx in [1, 2] 1.45e-3; worst on 20%-jittered lattices 0.19 / 0.067
    error_constants = {"convergence": 9.34, "lattice_quadratic": 1.5e-3,
                       "jittered_linear": 0.2, "jittered_quadratic": 0.07}
    pairwise = True
    compiled_form = "cleary_monaghan"  # sphlab.pairloops.cleary_monaghan (not inherited)

    def __init__(self) -> None:
        pass

    def k_mean(self, rho_i: np.ndarray, rho_j: np.ndarray) -> np.ndarray:
        """The pair mean replacing k_i + k_j, k = 1/rho (volume/mass)."""
        return 4.0 / (rho_i + rho_j)

    def pair_coefficients(self, pairs, m, rho):
        rho_i, rho_j = _rho_ij(pairs, rho)
        V_j = m[pairs.j] / rho[pairs.j]
        return -V_j * self.k_mean(rho_i, rho_j) * pairs.F


class ArithmeticMean(ClearyMonaghan):
    """SPH Taylor Laplacian with the arithmetic mean k_i + k_j."""

    description = "SPH Taylor form, arithmetic mean 1/rho_i + 1/rho_j"

    def k_mean(self, rho_i, rho_j):
        return 1.0 / rho_i + 1.0 / rho_j


class MorrisRegularised(Laplacian):
    """Brookshaw/Morris form with eta^2 = eta_factor * h^2 regularisation."""

    description = "Brookshaw/Morris form, 8 m_j/(rho_i+rho_j)^2, eta^2 = 0.01 h^2"
    interface_density = True  # reads pairs.rho_pair (_rho_ij)
    symmetric = True
    definite = True
    expected_order = 1.5  # measured 1.47, falling on finer lattices: eta^2 = 0.01 h^2 biases
    # every pair coefficient by ~1% (see docs/testing.md)
    #: err = C h^1.5 to 3%; lattice 1.28e-2 (the eta bias); jittered 0.20 / 0.066
    error_constants = {"convergence": 2.92, "lattice_quadratic": 1.3e-2,
                       "jittered_linear": 0.2, "jittered_quadratic": 0.07}
    pairwise = True

    def __init__(self, eta_factor: float = 0.01) -> None:
        if eta_factor < 0:
            raise ValueError(f"eta_factor must be >= 0, got {eta_factor}")
        self.eta_factor = eta_factor

    def pair_coefficients(self, pairs, m, rho):
        rho_i, rho_j = _rho_ij(pairs, rho)
        eta2 = self.eta_factor * pairs.h**2
        r2 = pairs.r**2
        rdotgrad = pairs.F * r2  # x_ij . grad_i W_ij
        return -m[pairs.j] * 8.0 / (rho_i + rho_j) ** 2 * rdotgrad / (r2 + eta2)

    def row_weights(self, m, rho):
        return m.copy()


class KernelSecondDerivative(Laplacian):
    """Laplacian from the kernel's second derivative: sum_j V_j k_ij lap W_ij (p_j - p_i)."""

    description = "kernel second derivative (comparison point; not an M-matrix)"
    interface_density = True  # reads pairs.rho_pair (_rho_ij)
    symmetric = True
    definite = False
    expected_order = 2.0  # O(h^2); measured 1.89 (sphlab.testing convergence check, h ~ dx^1/2)
    #: err = C h^2 to 8%; lattice 1.20e-2; jittered 0.24 / 0.121
    error_constants = {"convergence": 18.46, "lattice_quadratic": 1.2e-2,
                       "jittered_linear": 0.25, "jittered_quadratic": 0.125}
    pairwise = True

    def __init__(self) -> None:
        pass

    def pair_coefficients(self, pairs, m, rho):
        rho_i, rho_j = _rho_ij(pairs, rho)
        V_j = m[pairs.j] / rho[pairs.j]
        return V_j * 2.0 / (rho_i + rho_j) * pairs.kernel.laplacian_W(pairs.r, pairs.h)


# --------------------------------------------------------------------------- consistent
def _csr(rows, cols, vals, shape):
    M = sp.csr_matrix((vals, (rows, cols)), shape=shape)
    M.sum_duplicates()
    return M


def _fold(pairs, c_ij: np.ndarray) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """(L, L_images) of (L p)_i = sum_j c_ij (p_j - p_i) over directed pairs: images folded
    onto their sources in L, and their own columns (N, G) before folding."""
    n = pairs.n_fluid
    G = len(pairs.src) - n
    col = pairs.src[pairs.j]
    diag = np.bincount(pairs.i, weights=c_ij, minlength=n)
    L = _csr(pairs.i, col, c_ij, (n, n)) - sp.diags(diag, format="csr")
    img = pairs.j >= n
    L_img = _csr(pairs.i[img], pairs.j[img] - n, c_ij[img], (n, G))
    return L.tocsr(), L_img


class FatehiManzari(Laplacian):
    """Second-order consistent Laplacian on disordered particles (Fatehi & Manzari 2011
    type, built on the renormalised gradient).

    With d_ij = x_j - x_i, the corrected gradient G_i = L_i sum_j V_j (p_j - p_i) grad_W_ij
    (L_i = M_i^{-1}, sphlab.correction) and the residual s_ij = p_j - p_i - d_ij . G_i,
    the tensor sum S_i = sum_j V_j F_ij e_ij (x) e_ij s_ij (e_ij = r_ij / |r_ij|) is, for
    a quadratic p with Hessian H, a linear map S_i = C_i H whose 3 x 3 matrix (in H_xx,
    H_yy, H_xy) the particle's neighbourhood gives:

        C_i^{ab,mn} = 1/2 [sum_j V_j F_ij e_a e_b d_m d_n - eta^{ab} . L_i Q^{mn}],
        eta^{ab} = sum_j V_j F_ij e_a e_b d_ij,  Q^{mn} = sum_j V_j d_m d_n grad_W_ij.

    tr H = beta_i . S_i with C_i^T beta_i = (1, 1, 0): the operator
    (L p)_i = k_ij sum_j a_ij (p_j - p_i), a_ij = c_ij - V_j eta_i . L_i grad_W_ij,
    c_ij = beta_i . (V_j F_ij e_a e_b), eta_i = sum_j c_ij d_ij, is exact for every
    quadratic on any particle distribution whose C_i is regular (a one-ring stencil, its
    coefficients per particle: ``pairwise = False``), and constants are in its null space
    exactly. k_ij = 2 / (rho_i + rho_j) (1/rho in one fluid; not consistent across a density
    jump). Where the moment M_i or C_i is near-singular (``sphlab.correction``; cond(C_i)
    above ``max_condition``) the row falls back to the Cleary-Monaghan coefficients.
    Not symmetric, not an M-matrix: CG solvers are refused (sphlab.compat).
    """

    description = ("second-order consistent (Fatehi & Manzari 2011 type; corrected "
                   "gradient; non-symmetric)")
    symmetric = False
    definite = False
    pairwise = False
    expected_order = 2.0  # measured 1.96 (contract refinement, h ~ dx^1/2)
    #: fixed h/dx = 1.3 on 20%-jittered periodic lattices, n = 16 ... 45: measured 1.83
    #: (errors 6.2e-2 ... 9.4e-3; cleary_monaghan -0.91)
    jittered_order = 2.0

    def __init__(self, max_condition: float = 1e8) -> None:
        if not max_condition > 1:
            raise ValueError(f"max_condition must be > 1, got {max_condition}")
        self.max_condition = max_condition
        #: rows that fell back to Cleary-Monaghan at the last assembly
        self.n_fallback = 0
        #: ``numerics.pair_backend`` (:meth:`bind_numerics`): ``auto`` / ``numba`` run the
        #: coefficients compiled (sphlab.consistent_loops; auto: when numba is installed,
        #: sphlab.pairloops.resolve), ``numpy`` the numpy form (:meth:`_coefficients_numpy`,
        #: the reference); the same coefficients to round-off, the same fallback rows
        self.backend = "auto"

    def bind_numerics(self, numerics) -> None:
        self.backend = getattr(numerics, "pair_backend", "auto")

    def compiled(self) -> bool:
        """Whether the coefficients run compiled (the backend rule of sphlab.pairloops)."""
        from sphlab import pairloops

        return pairloops.resolve(self.backend) == "numba"

    def pair_coefficients(self, pairs, m, rho):
        return self._coefficients(pairs, m, rho)

    def _coefficients(self, pairs, m, rho):
        if self.compiled():
            from sphlab import consistent_loops

            a_ij, bad = consistent_loops.coefficients(pairs, m, rho, self.max_condition)
            self.n_fallback = int(np.count_nonzero(bad))
            return a_ij
        return self._coefficients_numpy(pairs, m, rho)

    def viscous_acceleration(self, pairs, v_all, m_all, rho_all, mu_all):
        """sum_j a_ij (mu_i + mu_j)/2 (v_j - v_i) (N, 2), v_all the velocity of every
        point (sphlab.correction.consistent_viscosity); compiled in one pass after the
        particles' terms, a_ij not stored."""
        if self.compiled():
            from sphlab import consistent_loops

            acc, bad = consistent_loops.viscosity(pairs, v_all, m_all, rho_all, mu_all,
                                                  self.max_condition)
            self.n_fallback = int(np.count_nonzero(bad))
            return acc
        a_ij = np.asarray(self._coefficients_numpy(pairs, m_all, rho_all), dtype=float)
        c = a_ij * 0.5 * (mu_all[pairs.i] + mu_all[pairs.j])
        return pairs.sum_i(c[:, None] * (v_all[pairs.j] - v_all[pairs.i]))

    def _coefficients_numpy(self, pairs, m, rho):
        """The coefficients in numpy (the reference form; ``pair_backend: numpy``)."""
        from sphlab.correction import invert, moment

        i, j, n = pairs.i, pairs.j, pairs.n_fluid
        V_j = m[j] / rho[j]
        V_all = m / rho
        r_ij, F = pairs.r_ij, pairs.F
        r2 = np.einsum("ij,ij->i", r_ij, r_ij)
        inv_r2 = np.divide(1.0, r2, out=np.zeros_like(r2), where=r2 > 0)
        d = -r_ij  # x_j - x_i
        L, fb = invert(moment(pairs, V_all))

        def sum_i(q):
            return np.bincount(i, weights=q, minlength=n)

        # omega^{ab} = V_j F e_a e_b, for ab = xx, yy, xy
        ab = ((0, 0), (1, 1), (0, 1))
        omega = [V_j * F * r_ij[:, a] * r_ij[:, b] * inv_r2 for a, b in ab]
        # Q^{mn}_l = sum_j V_j d_m d_n grad_W_l and its corrected form (L Q^{mn})
        grad_W = pairs.grad_W
        Q = np.stack([np.stack([sum_i(V_j * d[:, mm] * d[:, nn] * grad_W[:, l])
                                for l in range(2)], axis=1) for mm, nn in ab], axis=1)
        LQ = np.einsum("ilk,iqk->iql", L, Q)  # (N, 3 mn, 2 l)
        eta_ab = np.stack([np.stack([sum_i(w * d[:, l]) for l in range(2)], axis=1)
                           for w in omega], axis=1)  # (N, 3 ab, 2)
        P = np.stack([np.stack([sum_i(w * d[:, mm] * d[:, nn]) for mm, nn in ab], axis=1)
                      for w in omega], axis=1)  # (N, 3 ab, 3 mn)
        C = 0.5 * (P - np.einsum("ial,iql->iaq", eta_ab, LQ))
        C[:, :, 2] *= 2.0  # H : X = H_xx X_xx + H_yy X_yy + 2 H_xy X_xy
        t = np.array([1.0, 1.0, 0.0])
        cond = np.linalg.cond(C)
        bad = fb | ~(cond < self.max_condition)
        C[bad] = np.eye(3)
        beta = np.linalg.solve(np.transpose(C, (0, 2, 1)),
                               np.broadcast_to(t, (n, 3))[..., None])[..., 0]
        c_ij = sum(beta[i, k] * omega[k] for k in range(3))
        eta = np.einsum("ik,ikl->il", beta, eta_ab)  # sum_j c_ij d_ij
        L_grad = np.einsum("pab,pb->pa", L[i], grad_W)
        a_ij = c_ij - V_j * np.einsum("pa,pa->p", eta[i], L_grad)
        taylor = -V_j * 2.0 * F  # Cleary-Monaghan's a_ij times rho (k_ij applied below)
        a_ij = np.where(bad[i], taylor, a_ij)
        self.n_fallback = int(np.count_nonzero(bad))
        return a_ij * 2.0 / (rho[i] + rho[j])

    def assemble(self, pairs, m, rho):
        a_ij = self._coefficients(pairs, m, rho)
        L, L_img = _fold(pairs, a_ij)
        n = pairs.n_fluid
        return PoissonSystem(L=L, row_weights=self.row_weights(m[:n], rho[:n]),
                             symmetric=False, L_images=L_img)


def _divergence_blocks(pairs, m, rho, corrected: bool, mass: bool) -> list[sp.csr_matrix]:
    """The stepper's divergence as sparse matrices: (D v)_i = sum_a (D_a v^a)_i, D_a of
    shape (N, N), with its weights w_j (V_j, or m_j with ``divergence_weight: mass``), the
    images' velocity factors folded onto their sources (v^a_image = a^a v^a_src + b^a: the
    offsets b, and the body-force share, are the affine part the stepper adds itself)
    and, when ``corrected``, the renormalisation L_i : T_i (sphlab.correction, L from the
    divergence's own weights)."""
    from sphlab.correction import correction

    n = pairs.n_fluid
    i, src_j, g = pairs.i, pairs.src[pairs.j], pairs.grad_W
    w_all = m if mass else m / rho
    a_map = pairs.images.a[pairs.j]
    # T^{ab} u^a = sum_j w_j (a^a_j u^a_src(j) - u^a_i) grad_W^b
    T = [[_csr(i, src_j, w_all[pairs.j] * g[:, b] * a_map[:, a], (n, n))
          - sp.diags(np.bincount(i, weights=w_all[pairs.j] * g[:, b], minlength=n))
          for b in range(2)] for a in range(2)]
    if not corrected:
        return [T[0][0].tocsr(), T[1][1].tocsr()]
    L_d = correction(pairs, w_all)[0]
    return [(sp.diags(L_d[:, a, 0]) @ T[a][0] + sp.diags(L_d[:, a, 1]) @ T[a][1]).tocsr()
            for a in range(2)]


class _Composed(Laplacian):
    """Shared part of the operators composed from the stepper's own divergence."""

    pairwise = False
    stencil_rings = 2

    def __init__(self) -> None:
        self._num = None

    def bind_numerics(self, numerics) -> None:
        self._num = numerics

    def pair_coefficients(self, pairs, m, rho):
        raise NotImplementedError(f"{type(self).__name__} is a two-ring operator: use "
                                  "assemble")

    def _setting(self, key: str, default: str) -> str:
        return getattr(self._num, key, default) if self._num is not None else default

    def _divergence(self, pairs, m, rho) -> list[sp.csr_matrix]:
        return _divergence_blocks(pairs, m, rho,
                                  self._setting("gradient_correction", "none") != "none",
                                  self._setting("divergence_weight", "volume") == "mass")


#: ``exact_projection.pressure_level``: ``solved`` (the level is part of the solution and
#: pushes through G 1 != 0) | ``free`` (G acts on p - mean_s p)
PRESSURE_LEVELS = ("solved", "free")


class ExactProjection(_Composed):
    """The exact projection with the adjoint gradient: L = D G, G = -D^* = -diag(1/m)
    D^T diag(s), D the stepper's own discrete divergence (difference form, its weights,
    the images' velocity map, the gradient correction when ``numerics.gradient_correction``
    is on) as sparse matrices, and s the scalar inner product's weights (V = m/rho; with
    ``divergence_weight: mass``, whose D is rho div, m/rho^2).

    G is the gradient adjoint to D: <v, G p>_m = -<D v, p>_s for all v and p (velocities
    weighted by the masses, scalars by s). In a periodic box without the correction it is
    (G p)_i = sum_j m_j (p_i + p_j)/(rho_i rho_j) grad_W_ij (volume weights; with mass
    weights sum_j m_j (p_i/rho_i^2 + p_j/rho_j^2) grad_W_ij, the momentum-conserving
    form); at walls an image's velocity factor a becomes the factor its source's pressure
    force gets (the transpose of the images' velocity map), and with the correction
    G = -diag(1/m) D^T diag(s) carries L_i^T on the other side. The stepper's corrector
    applies this G (``PoissonSystem.gradient``), so v^{n+1} = v* - dt G p with
    D G p = D v* / dt is the mass-weighted orthogonal projection of v* onto the discrete
    divergence-free velocities: the divergence after it is the solver's residual, and
    the kinetic energy cannot grow in it.

    diag(s) L = -diag(s) D diag(1/m) D^T diag(s) is symmetric negative semi-definite, but
    not an M-matrix (a two-ring stencil of mixed signs), and G 1 != 0 on disordered
    particles (the difference divergence's adjoint is exact for no constant), so constants
    are not in its null space (``neumann = False``: the solve takes none; the pressure's
    level is part of the solution). On a regular lattice G annihilates the constant and
    the checkerboards ((-1)^(i+j), (-1)^i, (-1)^j), which are then in the null space; a
    consistent right-hand side is orthogonal to them (y^T D = 0 there), and disorder lifts
    them to small eigenvalues.

    ``pressure_level: free`` removes the level's force: G' p = G (p - mean_s p), the
    adjoint of D' v = D v - mean_s(D v) (the stepper solves K q = f + beta s with
    s.q = 0: two solves with K, ``ISPHStepper._solve_level_free``). Constants are then in
    the null space of the projection, and the uniform part of the divergence (the
    difference divergence's non-conservation, -2 sum_i V_i v_i . sum_j V_j grad_W_ij)
    stays after it. Measured: docs/operators.md.

    ``stabilisation`` alpha (default 0: exact) blends in the Cleary-Monaghan Laplacian
    L_cm, which sees the odd-even modes that D G barely does (pressure stabilisation in
    the manner of Rhie & Chow / Brezzi & Pitkaeranta): diag(s) L = (1 - alpha) diag(s) D G
    + alpha diag(V) L_cm, still symmetric negative semi-definite; the divergence after
    the projection is then dt alpha (diag(V/s) L_cm - D G) p instead of the residual.
    """

    description = ("exact projection D diag(1/m) D^T diag(s): the stepper's divergence and "
                   "its adjoint gradient (two-ring, symmetric, applied by the corrector)")
    symmetric = True
    definite = True  # positive semi-definite K, not an M-matrix
    m_matrix = False
    neumann = False
    own_gradient = True
    expected_order = 2.0  # lattice refinement (where G 1 = 0); see docs/operators.md

    def __init__(self, stabilisation: float = 0.0, pressure_level: str = "solved") -> None:
        super().__init__()
        if not 0.0 <= stabilisation <= 1.0:
            raise ValueError(f"stabilisation must be in [0, 1], got {stabilisation}")
        if pressure_level not in PRESSURE_LEVELS:
            raise ValueError(f"pressure_level {pressure_level!r}; accepted: "
                             f"{', '.join(PRESSURE_LEVELS)}")
        self.stabilisation = float(stabilisation)
        self.pressure_level = pressure_level

    def bind_numerics(self, numerics) -> None:
        pg = getattr(numerics, "pressure_gradient", "harmonic")
        if pg != "harmonic":
            raise ValueError(f"numerics.pressure_gradient = {pg!r} is not available with "
                             "laplacian.name = 'exact_projection' (its corrector applies "
                             "the gradient adjoint to the divergence); accepted: "
                             "'harmonic' (the default, replaced by the adjoint)")
        self._num = numerics

    def _weights(self, m, rho):
        mass = self._setting("divergence_weight", "volume") == "mass"
        return m / rho**2 if mass else m / rho

    def row_weights(self, m, rho):
        return self._weights(m, rho)

    def assemble(self, pairs, m, rho):
        n = pairs.n_fluid
        D = self._divergence(pairs, m, rho)
        s = self._weights(m[:n], rho[:n])
        S, M_inv = sp.diags(s), sp.diags(1.0 / m[:n])
        G = [(-(M_inv @ D_a.T @ S)).tocsr() for D_a in D]
        L = (D[0] @ G[0] + D[1] @ G[1]).tocsr()
        alpha = self.stabilisation
        if alpha > 0:
            L_cm = ClearyMonaghan().assemble(pairs, m, rho).L  # diag(V) L_cm symmetric
            L = (1.0 - alpha) * L + alpha * (sp.diags(m[:n] / rho[:n] / s) @ L_cm)
        L = L.tocsr()
        L.sum_duplicates()
        return PoissonSystem(L=L, row_weights=s, symmetric=True, neumann=False,
                             gradient=(G[0], G[1]))


class ExactProjectionDifference(_Composed):
    """The exact projection with the difference gradient, L = D diag(1/rho) G (the
    comparison point of docs/operators.md): the stepper's divergence D applied to its own
    pressure gradient G (difference form, the pair mean 2/(rho_i + rho_j), images carrying
    their source's pressure), composed as sparse matrices; the corrector applies that G.

    G 1 = 0, so constants are in the null space; on a regular lattice every mode whose
    differences are even about each particle (the checkerboards) is too. Not symmetric
    (the difference divergence is not the adjoint of the difference gradient), not an
    M-matrix; D G has a left null vector y with y^T D != 0, so the part of div(v*) along
    y stays after the projection (2.9e-4 of it on the quick spin-down's first step), it
    accumulates into an odd-even pressure mode, and every measured run diverges.
    """

    description = ("exact projection with the difference gradient D diag(1/rho) G "
                   "(two-ring, non-symmetric; comparison point: diverges)")
    symmetric = False
    definite = False
    expected_order = 2.0  # measured 1.87 (contract refinement, h ~ dx^1/2), no correction
    #: fixed h/dx = 1.3 on 20%-jittered lattices: measured 1.02 (errors 0.23 ... 0.083)
    jittered_order = 1.0

    def bind_numerics(self, numerics) -> None:
        if getattr(numerics, "pressure_gradient", "harmonic") == "symmetric":
            raise ValueError("laplacian.name = 'exact_projection_difference' composes the "
                             "difference pressure gradient; numerics.pressure_gradient = "
                             "'symmetric' does not annihilate constants; accepted: "
                             "harmonic, difference")
        self._num = numerics

    def assemble(self, pairs, m, rho):
        from sphlab.correction import correction

        n = pairs.n_fluid
        npts = len(pairs.src)
        i, j = pairs.i, pairs.j
        g = pairs.grad_W
        V_all = m / rho
        corrected = self._setting("gradient_correction", "none") != "none"
        if self._setting("pressure_gradient", "harmonic") == "difference":
            k_ij = 1.0 / rho[i]
        else:
            k_ij = 2.0 / (rho[i] + rho[j])
        L_p = correction(pairs, V_all)[0] if corrected else None
        # gradient components over every point (fluid then images), N x (N + G)
        G_all = []
        for b in range(2):
            c = V_all[j] * k_ij * g[:, b]
            G_all.append(_csr(i, j, c, (n, npts))
                         - sp.diags(np.bincount(i, weights=c, minlength=n), shape=(n, npts)))
        if corrected:
            G_all = [sp.diags(L_p[:, a, 0]) @ G_all[0] + sp.diags(L_p[:, a, 1]) @ G_all[1]
                     for a in range(2)]
        D_a = self._divergence(pairs, m, rho)
        # fold the images' pressure columns onto their sources
        fold = sp.csr_matrix((np.ones(npts), (np.arange(npts), pairs.src)), shape=(npts, n))
        L = sum(D_a[a] @ (G_all[a] @ fold) for a in range(2)).tocsr()
        L_img = sum(D_a[a] @ G_all[a][:, n:] for a in range(2)).tocsr()
        L.sum_duplicates()
        return PoissonSystem(L=L, row_weights=self.row_weights(m[:n], rho[:n]),
                             symmetric=False, L_images=L_img)


#: ``exact_projection_conservative.moment_solve`` (``consistency: linear``): ``direct``
#: (the 6N least-norm system, exact) | ``tracked`` (warm-started block Gauss-Seidel sweeps)
MOMENT_SOLVES = ("direct", "tracked")


class ExactProjectionConservative(ExactProjection):
    """The exact projection on a conservative divergence (not registered: load it by its
    path, ``laplacian: {name: "sphlab_plugins.laplacians:ExactProjectionConservative"}``;
    periodic only, it cannot take the contract suite's walled clouds): L = D G, G = -diag(1/m) D^T
    diag(V), with D not the stepper's difference divergence but the conservative one of
    :func:`sphlab.correction.conservative_divergence`: antisymmetric pair vectors a_ij
    with zero row sums, (D v)_i = (1/V_i) sum_j a_ij . v_j, so that sum_i V_i (D v)_i = 0
    for every v and the adjoint gradient (G p)_i = (1/m_i) sum_j a_ij (p_j - p_i)
    annihilates constants (G 1 = 0 on any distribution). Constants are then the null
    space of L (``neumann = True``, no pressure level to choose), and the right-hand side
    diag(V) D v* is orthogonal to them for every v*. With ``consistency: linear`` (the
    default) D and G are exact for linear fields as well (docs/operators.md), from a
    6N x 6N direct solve each step (``moment_solve: direct``: ~7 s at 2,500 particles),
    or ``moment_solve: tracked``: ``sweeps`` block Gauss-Seidel sweeps a step,
    warm-started from the last step's multipliers (the row sums exact, the moment
    converging over the steps; ``sphlab.correction.conservative_pairs``).

    The stepper builds the right-hand side with this D (``PoissonSystem.divergence``),
    not with its own divergence, and applies this G in the corrector: v^{n+1} = v* -
    dt G p is the mass-weighted orthogonal projection of v* onto the velocities with
    D v = 0. D replaces the difference divergence in the projection (the right-hand side
    and the step's divergence diagnostics), not in the shift;
    ``numerics.gradient_correction`` does not act on it (a row-wise L_i would break the
    column sums). ``stabilisation`` alpha blends in the Cleary-Monaghan Laplacian as
    ``exact_projection``'s does (the divergence after the projection is then no longer
    the solver's residual). Periodic sides only (the images' velocity map must be the
    identity).
    """

    description = ("exact projection on a conservative (zero column sums) divergence: "
                   "G 1 = 0, two-ring, symmetric; periodic boxes")
    neumann = True
    expected_order = 2.0
    #: the stepper refuses scenes with a side that is not periodic (at construction)
    periodic_only = True

    def __init__(self, consistency: str = "linear", moment_solve: str = "direct",
                 sweeps: int = 2, stabilisation: float = 0.0) -> None:
        from sphlab.correction import CONSERVATIVE_CONSISTENCIES

        _Composed.__init__(self)
        if consistency not in CONSERVATIVE_CONSISTENCIES:
            raise ValueError(f"consistency {consistency!r}; accepted: "
                             f"{', '.join(CONSERVATIVE_CONSISTENCIES)}")
        if moment_solve not in MOMENT_SOLVES:
            raise ValueError(f"moment_solve {moment_solve!r}; accepted: "
                             f"{', '.join(MOMENT_SOLVES)}")
        if int(sweeps) < 1:
            raise ValueError(f"sweeps must be >= 1, got {sweeps}")
        self.consistency = consistency
        self.moment_solve = moment_solve
        self.sweeps = int(sweeps)
        self._state: dict = {}
        if not 0.0 <= stabilisation <= 1.0:
            raise ValueError(f"stabilisation must be in [0, 1], got {stabilisation}")
        self.stabilisation = float(stabilisation)
        self.pressure_level = "solved"
        #: what the last assembly's construction reported (sphlab.correction)
        self.last_info: dict = {}

    def bind_numerics(self, numerics) -> None:
        super().bind_numerics(numerics)
        if getattr(numerics, "divergence_weight", "volume") != "volume":
            raise ValueError("laplacian.name = 'sphlab_plugins.laplacians:"
                             "ExactProjectionConservative' builds a volume-weighted "
                             "divergence; numerics.divergence_weight = "
                             f"{numerics.divergence_weight!r}; accepted: 'volume'")

    def _weights(self, m, rho):
        return m / rho

    def assemble(self, pairs, m, rho):
        from sphlab.correction import conservative_divergence

        im = pairs.images
        if im.n_images and not (np.all(im.a == 1.0) and not np.any(im.b)):
            raise ValueError("laplacian.name = 'sphlab_plugins.laplacians:"
                             "ExactProjectionConservative' needs periodic images (velocity "
                             "map the identity); walls are not available; accepted: "
                             "scene.sides all periodic")
        n = pairs.n_fluid
        state = self._state if self.moment_solve == "tracked" else None
        D, self.last_info = conservative_divergence(pairs, m / rho, self.consistency, state,
                                                    self.sweeps)
        s = m[:n] / rho[:n]
        S, M_inv = sp.diags(s), sp.diags(1.0 / m[:n])
        G = tuple((-(M_inv @ D_a.T @ S)).tocsr() for D_a in D)
        L = (D[0] @ G[0] + D[1] @ G[1]).tocsr()
        alpha = self.stabilisation
        if alpha > 0:  # as exact_projection's: the Cleary-Monaghan blend (s = V here)
            L = (1.0 - alpha) * L + alpha * ClearyMonaghan().assemble(pairs, m, rho).L
        L = L.tocsr()
        L.sum_duplicates()
        return PoissonSystem(L=L, row_weights=s, symmetric=True, neumann=True,
                             gradient=G, divergence=D)

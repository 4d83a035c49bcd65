"""The straightforward projection step, kept as the baseline of benchmarks/step_cost.py.

A plain vectorised numpy/scipy version of the chapter's Algorithm 1, written the way a
first implementation would be: neighbour pairs from a fresh cKDTree every step (directed,
both ways), every operator a bincount over the directed pairs, the PPE matrix assembled
with scipy.sparse COO -> CSR, a fresh PyAMG smoothed-aggregation hierarchy built every
step, CG warm-started from the previous pressure, and *no walls* (no ghost particles:
the particles near the sides simply have truncated supports). Same kernel (cubic
spline), Morris viscosity, difference divergence, Cleary-Monaghan Laplacian with volume
weights and difference pressure gradient as the sphlab stepper.

Run it on its own for a quick timing: ``python benchmarks/baseline_step.py [N]``.
"""

from __future__ import annotations

import sys
import time

import numpy as np
import pyamg
import scipy.sparse as sp
import scipy.sparse.linalg as sla
from scipy.spatial import cKDTree


def cubic_W(r: np.ndarray, h: float) -> np.ndarray:
    """M4 cubic spline, 2D (1/length^2)."""
    q = r / h
    return 10.0 / (7.0 * np.pi * h * h) * (0.25 * np.clip(2 - q, 0, None) ** 3
                                           - np.clip(1 - q, 0, None) ** 3)


def cubic_dW(r: np.ndarray, h: float) -> np.ndarray:
    """dW/dr of the M4 cubic spline (1/length^3)."""
    q = r / h
    return 10.0 / (7.0 * np.pi * h**3) * (-0.75 * np.clip(2 - q, 0, None) ** 2
                                          + 3.0 * np.clip(1 - q, 0, None) ** 2)


class BaselineStep:
    """One fluid, uniform mass m, density rho, viscosity mu; positions x (N, 2)."""

    def __init__(self, m: float, rho: float, mu: float, h: float, dt: float,
                 rtol: float = 1e-8) -> None:
        self.m, self.rho, self.mu, self.h, self.dt, self.rtol = m, rho, mu, h, dt, rtol
        self.timings: dict[str, float] = {}

    def step(self, x: np.ndarray, v: np.ndarray, p: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        """Advance one step; returns (x, v, p, CG iterations); timings in self.timings."""
        T = time.perf_counter
        t0 = T()
        n, h, dt, m, rho, mu = len(x), self.h, self.dt, self.m, self.rho, self.mu
        V = m / rho
        x_star = x + dt * v
        # neighbour pairs, both directions
        ab = cKDTree(x_star).query_pairs(2.0 * h, output_type="ndarray")
        i = np.concatenate([ab[:, 0], ab[:, 1]])
        j = np.concatenate([ab[:, 1], ab[:, 0]])
        r_ij = x_star[i] - x_star[j]
        r = np.sqrt(np.sum(r_ij**2, axis=1))
        F = cubic_dW(r, h) / r
        grad_W = r_ij * F[:, None]
        t1 = T()
        # Morris viscosity (explicit Euler)
        eta2 = 0.01 * h * h
        c = m * 2.0 * mu / (rho * rho) * F * r * r / (r * r + eta2)
        acc = np.stack([np.bincount(i, c * (v[i, k] - v[j, k]), n) for k in range(2)], 1)
        v_star = v + dt * acc
        # difference divergence with volume weights
        div = V * np.bincount(i, np.sum((v_star[j] - v_star[i]) * grad_W, axis=1), n)
        # Cleary-Monaghan Laplacian, K = -diag(V) L (symmetric positive semi-definite)
        a_ij = -V * (4.0 / (2.0 * rho)) * F
        L = sp.coo_matrix((a_ij, (i, j)), shape=(n, n)).tocsr()
        L = L - sp.diags(np.bincount(i, a_ij, n))
        K = (-V * L).tocsr()
        f = -V * div / dt
        t2 = T()
        # fresh hierarchy, CG on the projected system
        ones = np.ones(n) / np.sqrt(n)
        ml = pyamg.smoothed_aggregation_solver(K, B=ones.reshape(-1, 1), symmetry="hermitian")
        M0 = ml.aspreconditioner()
        t3 = T()

        def proj(u: np.ndarray) -> np.ndarray:
            return u - ones * (ones @ u)

        M = sla.LinearOperator(K.shape, matvec=lambda u: proj(M0.matvec(proj(u))))
        count = [0]
        p_new, _ = sla.cg(K, proj(f), x0=proj(p), rtol=self.rtol, atol=0.0, M=M,
                          maxiter=500, callback=lambda _: count.__setitem__(0, count[0] + 1))
        t4 = T()
        # projection and trapezoidal move
        gp = V * np.stack([np.bincount(i, (p_new[j] - p_new[i]) * grad_W[:, k], n)
                           for k in range(2)], 1) / rho
        v_new = v_star - dt * gp
        x_new = x + 0.5 * dt * (v + v_new)
        t5 = T()
        self.timings = {"neighbours": t1 - t0, "operators": (t2 - t1) + (t5 - t4),
                        "setup": t3 - t2, "solve": t4 - t3, "step": t5 - t0}
        return x_new, v_new, p_new, count[0]


def from_setup(setup, h: float, dt: float, rtol: float = 1e-8) -> BaselineStep:
    """A baseline for a uniform one-fluid :class:`sphlab.interfaces.SceneSetup`."""
    return BaselineStep(float(setup.m[0]), float(setup.rho[0]), float(setup.mu[0]), h, dt,
                        rtol)


if __name__ == "__main__":
    import warnings

    warnings.filterwarnings("ignore")
    from sphlab_plugins.scenes.vortex import VortexSpindown

    N = int(sys.argv[1]) if len(sys.argv) > 1 else 14273
    s = VortexSpindown(placement="lattice").build(N, viscosity=0.00118, gravity=0.0)
    b = from_setup(s, 1.3 * s.dx, 1e-3)
    x, v, p = s.x.copy(), s.v.copy(), np.zeros(s.n)
    for k in range(5):
        x, v, p, its = b.step(x, v, p)
        print(k, its, {a: round(t * 1e3, 1) for a, t in b.timings.items()})

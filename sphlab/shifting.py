"""Particle shifting: small position corrections that keep the distribution regular.

Projection ISPH without shifting lets particles cluster along streamlines (Xu, Stansby &
Laurence 2009); both corrections below move particles down the gradient of particle
concentration and correct the velocity to the new position with a first-order Taylor
expansion, v(x + dr) = v + (dr . grad) v.

- ``xu``: dr_i = C alpha sum_j (rbar_i^2 / r_ij^2) r_ij / |r_ij|, alpha = max|v| dt,
  rbar_i the mean neighbour distance, C = 0.04 by default (Xu et al. 2009).
- ``fickian``: dr_i = -D grad C_i with grad C_i = sum_j V_j (1 + R (W_ij/W(dx))^n) grad_W,
  D = A h |v_i| dt, A = 2, R = 0.2, n = 4 (Lind et al. 2012; Skillen et al. 2013 for D).

The pairs of the step (built on the predicted positions) are reused.
"""

from __future__ import annotations

import numpy as np

from . import operators as op


def xu_displacement(pairs, v: np.ndarray, dt: float, C: float = 0.04) -> np.ndarray:
    """Xu et al. (2009) shifting vector (length)."""
    n = pairs.n_fluid
    count = np.maximum(np.bincount(pairs.i, minlength=n), 1)
    r = np.where(pairs.r > 0, pairs.r, np.inf)
    rbar = np.bincount(pairs.i, weights=np.where(np.isfinite(r), pairs.r, 0.0),
                       minlength=n) / count
    alpha = float(np.max(np.linalg.norm(v, axis=1))) * dt
    w = (rbar[pairs.i] ** 2) / r**2 / r
    return C * alpha * pairs.sum_i(w[:, None] * pairs.r_ij)


def fickian_displacement(pairs, v: np.ndarray, dt: float, V_all: np.ndarray, dx: float,
                         A: float = 2.0, R: float = 0.2, n_exp: int = 4) -> np.ndarray:
    """Lind et al. (2012) Fickian shifting vector (length)."""
    W_dx = float(pairs.kernel.W(np.array([dx]), pairs.h)[0])
    f = 1.0 + R * (pairs.W / W_dx) ** n_exp
    grad_C = pairs.sum_i((V_all[pairs.j] * f)[:, None] * pairs.grad_W)
    D = A * pairs.h * np.linalg.norm(v, axis=1) * dt
    return -D[:, None] * grad_C


def shift(stepper, x: np.ndarray, v: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Apply the configured shifting to positions x and velocities v."""
    pairs = stepper.last_pairs
    method = stepper.num.shifting
    coeff = stepper.num.shifting_coefficient
    if method == "xu":
        dr = xu_displacement(pairs, v, dt, C=coeff or 0.04)
    elif method == "fickian":
        dr = fickian_displacement(pairs, v, dt, pairs.images.scalar(stepper.V),
                                  stepper.setup.dx, A=coeff or 2.0)
    else:
        raise ValueError(f"shifting.method {method!r}; accepted: none, xu, fickian")
    # cap the shift at a fraction of the spacing (guards against isolated particles)
    cap = 0.2 * stepper.setup.dx
    norm = np.linalg.norm(dr, axis=1)
    scale = np.where(norm > cap, cap / np.where(norm > 0, norm, 1.0), 1.0)
    dr *= scale[:, None]
    V_all = pairs.images.scalar(stepper.V)
    v_all = pairs.images.velocity(v)
    grad_u = op.gradient(pairs, v_all[:, 0], V_all)
    grad_v = op.gradient(pairs, v_all[:, 1], V_all)
    v_new = v + np.stack([np.einsum("ij,ij->i", dr, grad_u),
                          np.einsum("ij,ij->i", dr, grad_v)], axis=1)
    x_new, _, _ = stepper.reflect_into_box(x + dr)
    return x_new, v_new

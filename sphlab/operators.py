"""SPH operators as sums over the directed pairs of :class:`sphlab.neighbours.Pairs`.

Symbols follow METHOD.md: r_ij = x_i - x_j, v_ij = v_i - v_j, grad_W = grad_i W_ij,
V_j = m_j / rho_j. Arrays indexed by ``pairs.j`` cover fluid particles and images.
"""

from __future__ import annotations

import numpy as np

from .neighbours import Pairs

DIVERGENCE_WEIGHTS = ("volume", "mass")


def divergence(pairs: Pairs, v_all: np.ndarray, w_all: np.ndarray) -> np.ndarray:
    """Difference divergence (div v)_i = sum_j w_j (v_j - v_i) . grad_W (1/time).

    ``w_all`` is V_j = m_j/rho_j (the consistent weight) or m_j (the chapter's literal
    formula); fluid velocities are ``v_all[:N]``.
    """
    v_ji = v_all[pairs.j] - v_all[pairs.i]
    return pairs.sum_i(w_all[pairs.j] * np.einsum("ij,ij->i", v_ji, pairs.grad_W))


def gradient(pairs: Pairs, q_all: np.ndarray, V_all: np.ndarray) -> np.ndarray:
    """Difference gradient (grad q)_i = sum_j V_j (q_j - q_i) grad_W (q units / length)."""
    q_ji = q_all[pairs.j] - q_all[pairs.i]
    return pairs.sum_i((V_all[pairs.j] * q_ji)[:, None] * pairs.grad_W)


def gradient_symmetric(pairs: Pairs, p_all: np.ndarray, m_all: np.ndarray,
                       rho_all: np.ndarray) -> np.ndarray:
    """Momentum-conserving (1/rho grad p)_i = sum_j m_j (p_i/rho_i^2 + p_j/rho_j^2) grad_W."""
    i, j = pairs.i, pairs.j
    c = m_all[j] * (p_all[i] / rho_all[i] ** 2 + p_all[j] / rho_all[j] ** 2)
    return pairs.sum_i(c[:, None] * pairs.grad_W)


def morris_viscosity(pairs: Pairs, v_all: np.ndarray, m_all: np.ndarray,
                     rho_all: np.ndarray, mu_all: np.ndarray, eta2: float) -> np.ndarray:
    """Morris et al. (1997) viscous acceleration (length/time^2):

    sum_j m_j (mu_i + mu_j) (r_ij . grad_W) v_ij / (rho_i rho_j (|r_ij|^2 + eta^2)).
    """
    i, j = pairs.i, pairs.j
    r2 = pairs.r**2
    rdotgrad = pairs.F * r2
    c = m_all[j] * (mu_all[i] + mu_all[j]) * rdotgrad / (rho_all[i] * rho_all[j] * (r2 + eta2))
    return pairs.sum_i(c[:, None] * (v_all[i] - v_all[j]))


def summation_density(pairs: Pairs, m_all: np.ndarray, W0: float) -> np.ndarray:
    """rho_i = m_i W(0) + sum_j m_j W_ij (mass/length^2), images included."""
    n = pairs.n_fluid
    return m_all[:n] * W0 + pairs.sum_i(m_all[pairs.j] * pairs.W)


def rms(q: np.ndarray) -> float:
    """Root mean square."""
    return float(np.sqrt(np.mean(np.square(q)))) if q.size else 0.0

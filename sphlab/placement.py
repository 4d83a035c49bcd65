"""Initial particle placement: lattices and Poisson-disk samples in a rectangle."""

from __future__ import annotations

import numpy as np
from scipy.stats import qmc

PLACEMENTS = ("lattice", "poisson_disk")
#: empirical fill density of scipy's PoissonDisk.fill_space in 2D: count ~ 0.60 A / r^2
_FILL_DENSITY = 0.60


def lattice(n: int, bounds: tuple[float, float, float, float]) -> np.ndarray:
    """Cell-centred square-ish lattice with nx * ny as close to n as the aspect allows."""
    x0, x1, y0, y1 = bounds
    Lx, Ly = x1 - x0, y1 - y0
    nx = max(1, int(round(np.sqrt(n * Lx / Ly))))
    ny = max(1, int(round(n / nx)))
    xs = x0 + (np.arange(nx) + 0.5) * Lx / nx
    ys = y0 + (np.arange(ny) + 0.5) * Ly / ny
    X, Y = np.meshgrid(xs, ys, indexing="xy")
    return np.column_stack([X.ravel(), Y.ravel()])


def poisson_disk(n: int, bounds: tuple[float, float, float, float], seed: int = 0
                 ) -> np.ndarray:
    """Exactly n Poisson-disk points (``scipy.stats.qmc.PoissonDisk``) in the rectangle.

    The disk radius is sized so that filling the space gives about 1% more than n points;
    the excess is removed at random. Points keep a margin of r/2 from the sides.
    """
    x0, x1, y0, y1 = bounds
    Lx, Ly = x1 - x0, y1 - y0
    rng = np.random.default_rng(seed)
    r = np.sqrt(_FILL_DENSITY * Lx * Ly / (1.01 * n))
    for _ in range(6):
        # sample the unit square scaled to the box (PoissonDisk works in [0,1]^d)
        L = max(Lx, Ly)
        engine = qmc.PoissonDisk(d=2, radius=r / L, l_bounds=[0, 0],
                                 u_bounds=[Lx / L, Ly / L], rng=rng)
        pts = engine.fill_space() * L
        pts = pts[(pts[:, 0] > r / 2) & (pts[:, 0] < Lx - r / 2)
                  & (pts[:, 1] > r / 2) & (pts[:, 1] < Ly - r / 2)]
        if len(pts) >= n:
            keep = np.sort(rng.choice(len(pts), n, replace=False))
            return pts[keep] + np.array([x0, y0])
        r *= np.sqrt(len(pts) / (1.02 * n))
    raise RuntimeError(f"Poisson-disk sampling could not place {n} particles")


def place(method: str, n: int, bounds: tuple[float, float, float, float], seed: int = 0
          ) -> np.ndarray:
    """Dispatch on the placement name."""
    if method == "lattice":
        return lattice(n, bounds)
    if method == "poisson_disk":
        return poisson_disk(n, bounds, seed)
    raise ValueError(f"placement {method!r}; accepted: {', '.join(PLACEMENTS)}")


def relax(x: np.ndarray, bounds: tuple[float, float, float, float], iterations: int = 50,
          periodic: tuple[bool, bool] = (False, False), step: float = 0.1) -> np.ndarray:
    """Regularise a particle cloud before t = 0 by Fickian shifting with frozen fields.

    Each iteration moves particles down the gradient of the SPH particle concentration,
    grad C_i = sum_j V_j grad_W_ij (walls as mirror images, periodic sides as copies), by
    dr_i = -step * h^2 grad C_i, capped at step * dx. Poisson-disk samples relax towards a
    near-lattice arrangement with the same count, so the first steps of a run do not spend
    themselves (and energy) on re-ordering the particles.
    """
    from .interfaces import Side
    from .neighbours import build_pairs, make_images
    from .registry import create

    x = np.array(x, dtype=float)
    n = len(x)
    x0, x1, y0, y1 = bounds
    area = (x1 - x0) * (y1 - y0)
    dx = np.sqrt(area / n)
    h = 1.3 * dx
    kernel = create("kernels", "cubic_spline")
    kx = "periodic" if periodic[0] else "free_slip"
    ky = "periodic" if periodic[1] else "free_slip"
    sides = {"left": Side(kx), "right": Side(kx), "bottom": Side(ky), "top": Side(ky)}
    V = area / n
    lo, hi = np.array([x0, y0]), np.array([x1, y1])
    for _ in range(iterations):
        pairs = build_pairs(make_images(x, bounds, sides, kernel.radius(h)), kernel, h)
        grad_C = pairs.sum_i(V * pairs.grad_W)
        dr = -step * h * h * grad_C
        norm = np.linalg.norm(dr, axis=1)
        cap = step * dx
        dr *= np.where(norm > cap, cap / np.where(norm > 0, norm, 1.0), 1.0)[:, None]
        x = x + dr
        for axis in (0, 1):
            if periodic[axis]:
                x[:, axis] = lo[axis] + np.mod(x[:, axis] - lo[axis], hi[axis] - lo[axis])
            else:
                eps = 1e-6 * dx
                x[:, axis] = np.clip(x[:, axis], lo[axis] + eps, hi[axis] - eps)
    return x

"""Neighbour pairs and image particles (wall ghosts and periodic copies).

Every sum of the method runs over directed pairs (i, j): i a fluid particle, j a fluid
particle or an image. An image is a copy of a fluid particle ``src``: mirrored across a
wall (a ghost) or shifted by the period. Its pressure, mass, density and viscosity are
those of its source; its velocity is ``a * v[src] + b`` (component-wise), which encodes
the prescribed wall velocity (no-slip), the antisymmetric mirror, free slip or a periodic
copy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .interfaces import Kernel, Side

SIDES = ("left", "right", "bottom", "top")
#: (axis, sign of outward normal) per side
_SIDE_AXIS = {"left": (0, -1), "right": (0, 1), "bottom": (1, -1), "top": (1, 1)}
WALL_KINDS = ("no_slip", "free_slip", "periodic")
GHOST_VELOCITIES = ("wall", "mirror")


@dataclass
class Images:
    """Fluid particles followed by their images: positions, source index, velocity map."""

    x: np.ndarray  # (N+G, 2)
    src: np.ndarray  # (N+G,) int, identity on the fluid part
    a: np.ndarray  # (N+G, 2) velocity factor
    b: np.ndarray  # (N+G, 2) velocity offset
    n_fluid: int

    @property
    def n_images(self) -> int:
        return len(self.src) - self.n_fluid

    def velocity(self, v: np.ndarray) -> np.ndarray:
        """Velocity of every point given the fluid velocity v (N, 2)."""
        return self.a * v[self.src] + self.b

    def scalar(self, q: np.ndarray) -> np.ndarray:
        """A scalar copied from the source (pressure, mass, density, viscosity)."""
        return q[self.src]


def make_images(
    x: np.ndarray,
    bounds: tuple[float, float, float, float],
    sides: dict[str, Side],
    r_c: float,
    ghost_velocity: str = "wall",
) -> Images:
    """Images of the fluid particles within ``r_c`` of each side of the box.

    Walls mirror (x' = 2 x_wall - x); periodic pairs of sides shift by the period.
    Corners are handled by imaging the x-images again across the y-sides.
    ``ghost_velocity``: ``wall`` gives a no-slip ghost the wall velocity (the chapter's
    choice), ``mirror`` the antisymmetric 2 v_wall - v_j.
    """
    n = len(x)
    X = [x]
    src = [np.arange(n)]
    A = [np.ones((n, 2))]
    B = [np.zeros((n, 2))]
    lo = (bounds[0], bounds[2])
    hi = (bounds[1], bounds[3])
    for axis, (s_lo, s_hi) in enumerate((("left", "right"), ("bottom", "top"))):
        xa = np.concatenate(X)
        sa = np.concatenate(src)
        aa = np.concatenate(A)
        ba = np.concatenate(B)
        period = hi[axis] - lo[axis]
        for side_name, wall, sign in ((s_lo, lo[axis], -1), (s_hi, hi[axis], 1)):
            side = sides[side_name]
            d = sign * (wall - xa[:, axis])  # distance inside the wall (>=0 in the box)
            sel = np.flatnonzero(d < r_c)
            if side.kind == "periodic":
                sel = np.flatnonzero(d < r_c)
                xi = xa[sel].copy()
                xi[:, axis] -= sign * period
                X.append(xi)
                src.append(sa[sel])
                A.append(aa[sel])
                B.append(ba[sel])
                continue
            xi = xa[sel].copy()
            xi[:, axis] = 2.0 * wall - xi[:, axis]
            t_axis = 1 - axis
            a_new = np.zeros((len(sel), 2))
            b_new = np.zeros((len(sel), 2))
            if side.kind == "no_slip":
                if ghost_velocity == "wall":
                    b_new[:, t_axis] = side.velocity
                elif ghost_velocity == "mirror":
                    a_new[:] = -1.0
                    b_new[:, t_axis] = 2.0 * side.velocity
                else:
                    raise ValueError(f"ghost_velocity {ghost_velocity!r}; accepted: "
                                     f"{', '.join(GHOST_VELOCITIES)}")
            elif side.kind == "free_slip":
                a_new[:, t_axis] = 1.0
                a_new[:, axis] = -1.0
            else:
                raise ValueError(f"side {side_name}: kind {side.kind!r}; accepted: "
                                 f"{', '.join(WALL_KINDS)}")
            # compose with the transform of the point being imaged (corner images)
            X.append(xi)
            src.append(sa[sel])
            A.append(a_new * aa[sel])
            B.append(a_new * ba[sel] + b_new)
    return Images(x=np.concatenate(X), src=np.concatenate(src).astype(np.intp),
                  a=np.concatenate(A), b=np.concatenate(B), n_fluid=n)


@dataclass
class Pairs:
    """Directed neighbour pairs (i fluid, j fluid or image) with kernel geometry.

    r_ij = x_i - x_j (N_pairs, 2), r = |r_ij|, W = W(r), grad_W = grad_i W_ij,
    F = (r_ij . grad_W) / r^2 = W'(r)/r (the Taylor-Laplacian factor, <= 0).
    """

    i: np.ndarray
    j: np.ndarray
    r_ij: np.ndarray
    r: np.ndarray
    W: np.ndarray
    grad_W: np.ndarray
    F: np.ndarray
    h: float
    images: Images
    kernel: Kernel

    @property
    def n_fluid(self) -> int:
        return self.images.n_fluid

    @property
    def src(self) -> np.ndarray:
        return self.images.src

    def sum_i(self, values: np.ndarray) -> np.ndarray:
        """Sum a per-pair quantity over j for each fluid particle i."""
        n = self.n_fluid
        if values.ndim == 1:
            return np.bincount(self.i, weights=values, minlength=n)
        return np.stack([np.bincount(self.i, weights=values[:, c], minlength=n)
                         for c in range(values.shape[1])], axis=1)


def find_pairs(images: Images, r_c: float) -> tuple[np.ndarray, np.ndarray]:
    """Directed pairs within r_c: fluid-fluid in both directions, fluid-image once."""
    n = images.n_fluid
    tree = cKDTree(images.x)
    ab = tree.query_pairs(r_c, output_type="ndarray")
    a, b = ab[:, 0], ab[:, 1]
    lo = np.minimum(a, b)
    hi = np.maximum(a, b)
    ff = hi < n
    fi = (lo < n) & ~ff
    i = np.concatenate([lo[ff], hi[ff], lo[fi]])
    j = np.concatenate([hi[ff], lo[ff], hi[fi]])
    order = np.argsort(i, kind="stable")
    return i[order].astype(np.intp), j[order].astype(np.intp)


def build_pairs(images: Images, kernel: Kernel, h: float) -> Pairs:
    """Neighbour pairs of ``images`` with the kernel evaluated on them."""
    r_c = kernel.radius(h)
    i, j = find_pairs(images, r_c)
    r_ij = images.x[i] - images.x[j]
    r = np.sqrt(np.einsum("ij,ij->i", r_ij, r_ij))
    dW = kernel.dW_dr(r, h)
    with np.errstate(invalid="ignore", divide="ignore"):
        F = np.where(r > 0, dW / np.where(r > 0, r, 1.0), 0.0)
    grad_W = r_ij * F[:, None]
    return Pairs(i=i, j=j, r_ij=r_ij, r=r, W=kernel.W(r, h), grad_W=grad_W, F=F, h=h,
                 images=images, kernel=kernel)

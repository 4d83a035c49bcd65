"""The two-scale viscous term against the consistent one on ordered and disordered
particles (numerics.viscous_term consistent_two_scale, session 12).

On a periodic n x n lattice (cubic spline, h/dx 1.3, unit density and viscosity, masses
dx^2), unjittered and with 20 % jitter, the relative error of each term's Laplacian of
u = sin(2 pi x) sin(2 pi y) against -8 pi^2 u (max and RMS over the particles).

    python benchmarks/two_scale_disorder.py
"""

from __future__ import annotations

import numpy as np

from sphlab import correction, registry
from sphlab.testing import strategies as S


def main() -> None:
    kernel = registry.create("kernels", "cubic_spline")
    print("| n | jitter | consistent: max | two-scale: max | consistent: RMS "
          "| two-scale: RMS |")
    print("|---|---|---|---|---|---|")
    for jitter in (0.0, 0.2):
        for n in (25, 50, 100):
            dx = 1.0 / n
            cloud = S.lattice_cloud(n, n, dx, "periodic", jitter=jitter, seed=1)
            pairs = cloud.pairs(kernel, 1.3 * dx)
            im = pairs.images
            one = im.scalar(np.ones(cloud.n))
            x, y = cloud.x[:, 0], cloud.x[:, 1]
            u = np.sin(2 * np.pi * x) * np.sin(2 * np.pi * y)
            v_all = im.velocity(np.column_stack([u, np.zeros_like(u)]))
            exact = -8 * np.pi**2 * u
            cols = []
            for term in (correction.consistent_viscosity, correction.two_scale_viscosity):
                e = term(pairs, v_all, one * dx * dx, one, one)[:, 0] - exact
                cols.append((np.max(np.abs(e)) / np.max(np.abs(exact)),
                             np.sqrt(np.mean(e**2) / np.mean(exact**2))))
            print(f"| {n} | {jitter} | {cols[0][0]:.2e} | {cols[1][0]:.2e} | "
                  f"{cols[0][1]:.2e} | {cols[1][1]:.2e} |")


if __name__ == "__main__":
    main()

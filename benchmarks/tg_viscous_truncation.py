"""The viscous operators' error on the Taylor-Green mode (issue 17 item 4, session 10).

On a periodic n x n lattice (cubic spline, h/dx = 1.3, and other kernels at n = 50;
density 1, masses dx^2), the
Rayleigh quotient of each Laplacian (``two_scale``: numerics.viscous_term
consistent_two_scale, fatehi_manzari at h and h/1.3 combined) on u = -cos(2 pi x) sin(2 pi y):
q = (u . L u) / (u . u) against the exact -8 pi^2. q / (-8 pi^2) - 1 is the relative error
of the mode's viscous decay rate (negative: decays too slowly, so the amplitude error
grows at about -(q / (-8 pi^2) - 1) * 8 pi^2 nu per unit time, nu = 0.01).

    python benchmarks/tg_viscous_truncation.py
"""

from __future__ import annotations

import numpy as np

from sphlab import correction
from sphlab.registry import create
from sphlab.testing import strategies as S

CASES = [(lap, "cubic_spline", 1.3, n) for lap in ("fatehi_manzari", "cleary_monaghan", "morris")
         for n in (25, 50, 100)]
# numerics.viscous_term consistent_two_scale: fatehi_manzari at h and s h combined
# (sphlab.correction.two_scale_weights), s = 1/1.3
CASES += [("two_scale", "cubic_spline", 1.3, n) for n in (25, 50, 100, 200)]
CASES += [("fatehi_manzari", k, q, 50) for k, q in (("cubic_spline", 1.0), ("cubic_spline", 1.15),
                                                     ("quintic_spline", 1.0), ("wendland_c2", 1.3),
                                                     ("wendland_c2", 1.6), ("wendland_c4", 1.6))]


def main() -> None:
    print("| laplacian | kernel | h/dx | n | decay-rate error (%) "
          "| amplitude drift (%/s, nu = 0.01) |")
    print("|---|---|---|---|---|---|")
    for name, kname, q, n in CASES:
        kernel = create("kernels", kname)
        lap = create("laplacians", "fatehi_manzari" if name == "two_scale" else name)
        dx = 1.0 / n
        cloud = S.lattice_cloud(n, n, dx, "periodic")
        x, y = cloud.x[:, 0], cloud.x[:, 1]
        u = -np.cos(2 * np.pi * x) * np.sin(2 * np.pi * y)

        def quotient(h, cloud=cloud, kernel=kernel, lap=lap, u=u, dx=dx):
            pairs = cloud.pairs(kernel, h)
            ones = np.ones(cloud.n)
            system = lap.assemble(pairs, pairs.images.scalar(ones * dx * dx),
                                  pairs.images.scalar(ones))
            return float(u @ (system.L @ u) / (u @ u))

        if name == "two_scale":
            s_in = correction.TWO_SCALE_INNER
            a, b = correction.two_scale_weights(s_in)
            rq = a * quotient(s_in * q * dx) + b * quotient(q * dx)
        else:
            rq = quotient(q * dx)
        e = rq / (-8 * np.pi**2) - 1
        if True:
            print(f"| {name} | {kname} | {q} | {n} | {100 * e:+.3f} | "
                  f"{-100 * e * 8 * np.pi**2 * 0.01:+.3f} |")


if __name__ == "__main__":
    main()

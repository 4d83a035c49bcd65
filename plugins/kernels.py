"""Built-in 2D smoothing kernels, written with q = r/h.

Normalisations are the 2D ones (integral of W over the plane = 1):
- cubic spline M4 (Monaghan & Lattanzio 1985), support 2h, sigma = 10 / (7 pi h^2);
- quintic spline M6 (Morris 1996), support 3h, sigma = 7 / (478 pi h^2);
- Wendland C2 and C4 (Wendland 1995; Dehnen & Aly 2012 with support 2h),
  sigma = 7 / (4 pi h^2) and 9 / (4 pi h^2).
"""

from __future__ import annotations

import numpy as np

from sphlab.interfaces import Kernel


def _q(r: np.ndarray, h: float) -> np.ndarray:
    return np.asarray(r, dtype=float) / h


def _pos(a: np.ndarray) -> np.ndarray:
    """max(a, 0)."""
    return np.maximum(a, 0.0)


def _ipow(a: np.ndarray, k: int) -> np.ndarray:
    """a**k for a small integer k >= 1 by repeated multiplication (numpy's float power
    takes the slow pow() path for any exponent but 2: ~10x slower on 10^5 pairs)."""
    out = a * a if k >= 2 else np.array(a, dtype=float)
    for _ in range(k - 2):
        out *= a
    return out


class CubicSpline(Kernel):
    """M4 cubic B-spline."""

    description = "cubic B-spline M4 (support 2h)"
    support = 2.0
    compiled_form = "cubic_spline"  # sphlab.pairloops has this formula compiled

    def __init__(self) -> None:
        pass

    @staticmethod
    def _sigma(h: float) -> float:
        return 10.0 / (7.0 * np.pi * h * h)

    def W(self, r, h):
        q = _q(r, h)
        a = _pos(2.0 - q)
        b = _pos(1.0 - q)
        return self._sigma(h) * (0.25 * _ipow(a, 3) - _ipow(b, 3))

    def dW_dr(self, r, h):
        q = _q(r, h)
        a = _pos(2.0 - q)
        b = _pos(1.0 - q)
        return self._sigma(h) / h * (-0.75 * a * a + 3.0 * b * b)

    def W_and_dW_dr(self, r, h):
        if type(self).W is not CubicSpline.W or type(self).dW_dr is not CubicSpline.dW_dr:
            return super().W_and_dW_dr(r, h)  # a subclass redefined W or dW/dr
        q = _q(r, h)
        a = _pos(2.0 - q)
        b = _pos(1.0 - q)
        a2, b2 = a * a, b * b
        sigma = self._sigma(h)
        return sigma * (0.25 * a2 * a - b2 * b), sigma / h * (-0.75 * a2 + 3.0 * b2)

    def d2W_dr2(self, r, h):
        q = _q(r, h)
        a = _pos(2.0 - q)
        b = _pos(1.0 - q)
        return self._sigma(h) / h**2 * (1.5 * a - 6.0 * b)


class QuinticSpline(Kernel):
    """M6 quintic B-spline."""

    description = "quintic B-spline M6 (support 3h)"
    support = 3.0
    compiled_form = "quintic_spline"  # sphlab.pairloops has this formula compiled

    def __init__(self) -> None:
        pass

    @staticmethod
    def _sigma(h: float) -> float:
        return 7.0 / (478.0 * np.pi * h * h)

    @staticmethod
    def _terms(q):
        return _pos(3.0 - q), _pos(2.0 - q), _pos(1.0 - q)

    def W(self, r, h):
        a, b, c = self._terms(_q(r, h))
        return self._sigma(h) * (_ipow(a, 5) - 6.0 * _ipow(b, 5) + 15.0 * _ipow(c, 5))

    def dW_dr(self, r, h):
        a, b, c = self._terms(_q(r, h))
        return self._sigma(h) / h * (-5.0 * _ipow(a, 4) + 30.0 * _ipow(b, 4)
                                     - 75.0 * _ipow(c, 4))

    def d2W_dr2(self, r, h):
        a, b, c = self._terms(_q(r, h))
        return self._sigma(h) / h**2 * (20.0 * _ipow(a, 3) - 120.0 * _ipow(b, 3)
                                        + 300.0 * _ipow(c, 3))


class WendlandC2(Kernel):
    """Wendland C2, support 2h."""

    description = "Wendland C2 (support 2h)"
    support = 2.0
    compiled_form = "wendland_c2"  # sphlab.pairloops has this formula compiled

    def __init__(self) -> None:
        pass

    @staticmethod
    def _sigma(h: float) -> float:
        return 7.0 / (4.0 * np.pi * h * h)

    def W(self, r, h):
        q = _q(r, h)
        s = _pos(1.0 - 0.5 * q)
        return self._sigma(h) * _ipow(s, 4) * (2.0 * q + 1.0)

    def dW_dr(self, r, h):
        q = _q(r, h)
        s = _pos(1.0 - 0.5 * q)
        return self._sigma(h) / h * (-5.0 * q * _ipow(s, 3))

    def d2W_dr2(self, r, h):
        q = _q(r, h)
        s = _pos(1.0 - 0.5 * q)
        return self._sigma(h) / h**2 * (-5.0 * _ipow(s, 3) + 7.5 * q * s**2)


class WendlandC4(Kernel):
    """Wendland C4, support 2h."""

    description = "Wendland C4 (support 2h)"
    support = 2.0
    compiled_form = "wendland_c4"  # sphlab.pairloops has this formula compiled

    def __init__(self) -> None:
        pass

    @staticmethod
    def _sigma(h: float) -> float:
        return 9.0 / (4.0 * np.pi * h * h)

    def W(self, r, h):
        q = _q(r, h)
        s = _pos(1.0 - 0.5 * q)
        return self._sigma(h) * _ipow(s, 6) * (35.0 / 12.0 * q * q + 3.0 * q + 1.0)

    def dW_dr(self, r, h):
        # d/dq [s^6 (35/12 q^2 + 3 q + 1)] = -(14/3) q (1 + 5q/2) s^5
        q = _q(r, h)
        s = _pos(1.0 - 0.5 * q)
        return self._sigma(h) / h * (-(14.0 / 3.0) * q * _ipow(s, 5) * (1.0 + 2.5 * q))

    def d2W_dr2(self, r, h):
        q = _q(r, h)
        s = _pos(1.0 - 0.5 * q)
        # d/dq [-(14/3) q (1 + 2.5 q) s^5]
        s4 = _ipow(s, 4)
        g = -(14.0 / 3.0) * ((1.0 + 5.0 * q) * s4 * s - 2.5 * q * (1.0 + 2.5 * q) * s4)
        return self._sigma(h) / h**2 * g

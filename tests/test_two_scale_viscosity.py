"""``numerics.viscous_term: consistent_two_scale`` (issue 17 item 4): the consistent
viscous Laplacian extrapolated in the smoothing length, a L_{s h} + b L_h."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sphlab import correction, registry
from sphlab.cli import main
from sphlab.neighbours import PairList
from sphlab.stepper import ISPHStepper, Numerics
from sphlab.testing import strategies as S

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
KERNEL = registry.create("kernels", "cubic_spline")
S_DEFAULT = correction.TWO_SCALE_INNER


def _lattice(n: int, q: float = 1.3, jitter: float = 0.0, seed: int = 0):
    dx = 1.0 / n
    cloud = S.lattice_cloud(n, n, dx, "periodic", jitter=jitter, seed=seed)
    pairs = cloud.pairs(KERNEL, q * dx)
    im = pairs.images
    ones = np.ones(cloud.n)
    return cloud, pairs, im.scalar(ones * dx * dx), im.scalar(ones), im.scalar(ones)


def _viscous(term: str, pairs, v, m_all, rho_all, mu_all, s=S_DEFAULT, backend="numba"):
    v_all = pairs.images.velocity(v)
    if term == "consistent":
        return correction.consistent_viscosity(pairs, v_all, m_all, rho_all, mu_all,
                                               backend=backend)
    return correction.two_scale_viscosity(pairs, v_all, m_all, rho_all, mu_all, s=s,
                                          backend=backend)


def _mode_error(term: str, n: int, s: float = S_DEFAULT) -> float:
    """Relative error of the viscous decay rate of the Taylor-Green mode on an n x n
    periodic lattice (Rayleigh quotient against -8 pi^2; mu = rho = 1)."""
    cloud, pairs, m_all, rho_all, mu_all = _lattice(n)
    x, y = cloud.x[:, 0], cloud.x[:, 1]
    u = -np.cos(2 * np.pi * x) * np.sin(2 * np.pi * y)
    v = np.column_stack([u, np.zeros_like(u)])
    lap_u = _viscous(term, pairs, v, m_all, rho_all, mu_all, s=s)[:, 0]
    return float(u @ lap_u / (u @ u)) / (-8 * np.pi**2) - 1.0


def test_weights_cancel_the_h2_term_and_keep_constants():
    for s in (0.5, S_DEFAULT, 0.9):
        a, b = correction.two_scale_weights(s)
        assert a + b == pytest.approx(1.0) and a * s**2 + b == pytest.approx(0.0, abs=1e-15)
    for s in (0.0, 1.0, -0.3, 1.2, float("nan")):
        with pytest.raises(ValueError, match="viscous_inner_h.*0 < s < 1"):
            correction.two_scale_weights(s)


def test_it_is_the_combination_of_the_consistent_term_at_two_smoothing_lengths():
    """The two-scale term on pairs at h equals a * (consistent term on pairs searched at
    s h) + b * (consistent term at h): the inner kernel is evaluated on the same pairs,
    those beyond 2 s h adding zeros."""
    n, q = 16, 1.3
    cloud, pairs, m_all, rho_all, mu_all = _lattice(n, q, jitter=0.2, seed=4)
    rng = np.random.default_rng(0)
    v = rng.standard_normal((cloud.n, 2))
    a, b = correction.two_scale_weights(S_DEFAULT)
    inner_pairs = cloud.pairs(KERNEL, S_DEFAULT * q / n)
    inner = _viscous("consistent", inner_pairs, v, *_lattice(n, q * S_DEFAULT, 0.2, 4)[2:])
    outer = _viscous("consistent", pairs, v, m_all, rho_all, mu_all)
    two = _viscous("consistent_two_scale", pairs, v, m_all, rho_all, mu_all)
    assert np.max(np.abs(two - (a * inner + b * outer))) <= 1e-10 * np.max(np.abs(two))


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_exact_for_a_quadratic_velocity_on_jittered_particles(backend):
    """Both parts are exact for quadratics and a + b = 1: lap v = (2 + 1, 0.6) exactly
    on a 20 %-jittered periodic-free patch (interior rows of an open cloud)."""
    n = 20
    dx = 1.0 / n
    cloud = S.lattice_cloud(n, n, dx, S.OPEN, jitter=0.2, seed=5)
    im = S.open_images(cloud.x)
    from sphlab.neighbours import build_pairs

    pairs = build_pairs(im, KERNEL, 1.3 * dx)
    x, y = cloud.x[:, 0], cloud.x[:, 1]
    v = np.column_stack([x * x - 0.5 * x * y + 0.5 * y * y, 0.3 * y * y + x])
    ones = im.scalar(np.ones(cloud.n))
    acc = _viscous("consistent_two_scale", pairs, v, ones * dx * dx, ones, ones,
                   backend=backend)
    lo, hi = cloud.x.min(axis=0) + 3 * dx, cloud.x.max(axis=0) - 3 * dx
    inner = np.all((cloud.x > lo) & (cloud.x < hi), axis=1)
    assert inner.sum() > 50
    err = np.max(np.abs(acc[inner] - np.array([3.0, 0.6])))
    assert err <= 1e-8, err


def test_lattice_truncation_on_the_taylor_green_mode_is_an_order_of_magnitude_smaller():
    """The point of the term: the consistent Laplacian decays the Taylor-Green mode
    0.43 % too slowly at 50^2 (h/dx 1.3), the two-scale one 0.02 %; both converge at
    order 2 (fitted over 25^2..100^2). A wrong b (e.g. s instead of s^2) fails."""
    ns = np.array([25, 50, 100])
    e1 = np.array([_mode_error("consistent", n) for n in ns])
    e2 = np.array([_mode_error("consistent_two_scale", n) for n in ns])
    assert np.all(e1 < 0) and np.all(np.abs(e2) < np.abs(e1) / 10)
    assert abs(e2[1]) < 3e-4 < 4e-3 < abs(e1[1])
    for e in (e1, e2):
        order = -np.polyfit(np.log(ns), np.log(np.abs(e)), 1)[0]
        assert 1.8 <= order <= 2.2, order


@pytest.mark.parametrize("compact", [False, True])
def test_pair_list_form_equals_the_directed_form(compact):
    """The fused step's form (compiled, on the Verlet list with the inner F recomputed on
    its candidates) against the numpy form on plist.directed()."""
    from test_performance_equivalence import _setup

    setup = _setup(400, sides="no_slip", two_phase=False)
    h = 1.3 * setup.dx
    pl = PairList(setup.bounds, setup.sides, KERNEL, h, skin=0.3 * h, backend="numba")
    if compact:
        pl.compact_pairs = 0
    pl.update(setup.x)
    pairs = pl.directed()
    im = pairs.images
    m = setup.m * (1.0 + 0.2 * np.random.default_rng(1).random(setup.n))
    ref = correction.two_scale_viscosity(pairs, im.velocity(setup.v), im.scalar(m),
                                         im.scalar(setup.rho), im.scalar(setup.mu),
                                         backend="numpy")
    out = correction.two_scale_viscosity_pairs(pl, setup.v, m, setup.rho, setup.mu)
    assert np.max(np.abs(out - ref)) <= 1e-11 * np.max(np.abs(ref))
    num = correction.two_scale_viscosity_pairs(pl, setup.v, m, setup.rho, setup.mu,
                                               backend="numpy")
    assert np.array_equal(num, ref)
    # and it is not the one-scale term
    one = correction.consistent_viscosity_pairs(pl, setup.v, m, setup.rho, setup.mu)
    assert np.max(np.abs(one - out)) > 1e-4 * np.max(np.abs(ref))


def _stepper(term: str, s: float = S_DEFAULT) -> ISPHStepper:
    from test_performance_equivalence import _setup

    setup = _setup(400, sides="no_slip", two_phase=False)
    return ISPHStepper(setup, KERNEL, registry.create("laplacians", "cleary_monaghan"),
                       registry.create("solvers", "direct"), dt=1.0, h=1.3 * setup.dx,
                       numerics=Numerics(viscous_term=term, viscous_inner_h=s))


def test_the_adaptive_step_takes_the_tighter_viscous_limit():
    """choose_dt's explicit viscous limit 0.125 h^2/nu times s^2 (1 - s^2) (the bound
    on the term's spectral radius); the state is at rest, so viscosity binds."""
    from sphlab.stepper import State

    for s in (S_DEFAULT, 0.6):
        one, two = _stepper("consistent"), _stepper("consistent_two_scale", s)
        state = State(x=one.setup.x.copy(), v=np.zeros_like(one.setup.x),
                      p=np.zeros(one.setup.n))
        ratio = two.choose_dt(state) / one.choose_dt(state)
        assert ratio == pytest.approx(s**2 * (1 - s**2), rel=1e-12)
        assert ratio == pytest.approx(correction.two_scale_dt_factor(s))


def test_the_measured_spectral_radius_is_inside_the_bound():
    """On a periodic 30^2 lattice the two-scale operator's largest eigenvalue magnitude
    is 2.5x the consistent one's, below the 1 / (s^2 (1 - s^2)) = 4.1x the limit
    assumes."""
    import scipy.sparse.linalg as sla

    radius = {}
    for term in ("consistent", "consistent_two_scale"):
        cloud, pairs, m_all, rho_all, mu_all = _lattice(30)

        def apply(u, term=term, pairs=pairs, m_all=m_all, rho_all=rho_all, mu_all=mu_all):
            v = np.column_stack([u, np.zeros_like(u)])
            return _viscous(term, pairs, v, m_all, rho_all, mu_all)[:, 0]

        op = sla.LinearOperator((cloud.n, cloud.n), matvec=apply, dtype=float)
        radius[term] = abs(sla.eigs(op, k=1, which="LM", return_eigenvectors=False,
                                    tol=1e-6)[0])
    ratio = radius["consistent_two_scale"] / radius["consistent"]
    assert 1.5 < ratio < 1.0 / correction.two_scale_dt_factor(S_DEFAULT), ratio


def test_a_run_records_the_term_and_bad_values_exit_2(tmp_path, capsys):
    import xarray as xr

    out = tmp_path / "run.nc"
    rc = main(["run", str(CONFIGS / "reference" / "taylor_green.yaml"), "--no-plots",
               "-o", str(out), "--set", "particles.n=400", "--set", "time.t_end=0.02",
               "--set", "numerics.viscous_term=consistent_two_scale",
               "--set", "numerics.viscous_inner_h=0.7"])
    assert rc == 0
    with xr.open_dataset(out) as ds:
        assert "viscous_term: consistent_two_scale" in ds.attrs["config"]
        assert "viscous_inner_h: 0.7" in ds.attrs["config"]
        assert float(ds["kinetic_energy"][-1]) > 0
    capsys.readouterr()
    for value in ("1.0", "0", "-0.5", "nan"):
        bad = tmp_path / f"bad{value}.nc"
        rc = main(["run", str(CONFIGS / "reference" / "taylor_green.yaml"), "--no-plots",
                   "-o", str(bad), "--set", "particles.n=400",
                   "--set", "numerics.viscous_term=consistent_two_scale",
                   "--set", f"numerics.viscous_inner_h={value}"])
        err = capsys.readouterr().err
        assert rc == 2 and not bad.exists(), value
        assert "viscous_inner_h" in err, err
    rc = main(["run", str(CONFIGS / "reference" / "taylor_green.yaml"), "--no-plots",
               "-o", str(tmp_path / "x.nc"), "--set", "numerics.viscous_term=two_scale"])
    err = capsys.readouterr().err
    assert rc == 2 and "consistent_two_scale" in err

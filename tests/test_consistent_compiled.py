"""The compiled consistent operators (sphlab.consistent_loops, numba) give the numpy
form's Fatehi-Manzari coefficients and consistent viscous acceleration to round-off,
with the same fallback rows, on periodic, walled, two-fluid and free-surface clouds,
and a Taylor-Green run with the consistent set gives the same state on both backends."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from sphlab import correction, pairloops, registry
from sphlab.interfaces import Side
from sphlab.neighbours import build_pairs, make_images
from sphlab.testing import strategies as S

numba = pytest.importorskip("numba")
from sphlab import consistent_loops as CL  # noqa: E402

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
SIDES = ("left", "right", "bottom", "top")
TOL = 1e-12


def _rel(a, b) -> float:
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def _lap(backend: str, **params):
    lap = registry.create("laplacians", "fatehi_manzari", **params)
    lap.backend = backend
    return lap


def _scene(kind: str, nx: int = 16, jitter: float = 0.2, seed: int = 3):
    """(pairs, m_all, rho_all, mu_all, v_all) of a jittered lattice: ``periodic``,
    ``walls`` (no-slip ghosts, the top wall moving: images with velocity maps a, b),
    ``two_fluid`` (walls, rho 1 / 3 and mu 0.01 / 0.05 in the lower / upper half) or
    ``free`` (an open cloud, its edges a free surface, with an isolated particle and a
    detached pair: rows whose moment falls back)."""
    dx = 1.0 / nx
    kernel = registry.create("kernels", "cubic_spline")
    h = 1.3 * dx
    if kind == "periodic":
        cloud = S.lattice_cloud(nx, nx, dx, "periodic", jitter=jitter, seed=seed)
        im = cloud.images(kernel.radius(h))
    elif kind == "free":
        cloud = S.lattice_cloud(nx, nx, dx, S.OPEN, jitter=jitter, seed=seed)
        x = np.vstack([cloud.x, [[3.0, 3.0], [-1.0, -1.0], [-1.0 + 0.5 * dx, -1.0]]])
        im = S.open_images(x)
    else:
        sides = {s: Side("no_slip") for s in SIDES}
        sides["top"] = Side("no_slip", velocity=0.3)
        cloud = S.lattice_cloud(nx, nx, dx, "walls", jitter=jitter, seed=seed, sides=sides)
        im = make_images(cloud.x, cloud.bounds, cloud.sides, kernel.radius(h),
                         tangential="mirror")
    pairs = build_pairs(im, kernel, h)
    n = im.n_fluid
    xf = im.x[:n]
    rho = np.ones(n)
    mu = np.full(n, 0.01)
    if kind == "two_fluid":
        upper = xf[:, 1] > 0.5
        rho[upper], mu[upper] = 3.0, 0.05
    rng = np.random.default_rng(seed)
    m = rho * dx**2 * (1.0 + 0.2 * rng.random(n))  # volumes V = m / rho that vary
    v = np.column_stack([np.sin(2 * np.pi * xf[:, 1]) + 0.1 * rng.standard_normal(n),
                         np.cos(2 * np.pi * xf[:, 0]) + 0.1 * rng.standard_normal(n)])
    return pairs, im.scalar(m), im.scalar(rho), im.scalar(mu), im.velocity(v)


def _taylor_rows(pairs, a_ij, m_all, rho_all) -> np.ndarray:
    """The rows whose coefficients are Cleary-Monaghan's, to the bit (the numpy form's
    fallback rows: its a_ij there is -V_j 2 F 2/(rho_i + rho_j))."""
    i, j = pairs.i, pairs.j
    taylor = -(m_all[j] / rho_all[j]) * 2.0 * pairs.F * 2.0 / (rho_all[i] + rho_all[j])
    differs = np.bincount(i, weights=(a_ij != taylor).astype(float), minlength=pairs.n_fluid)
    return differs == 0


def _compare(pairs, m_all, rho_all, mu_all, v_all, **params):
    """Coefficients and viscous acceleration, compiled against numpy; returns the
    compiled pass's fallback rows and the numpy form's count."""
    ref, fast = _lap("numpy", **params), _lap("numba", **params)
    a0 = ref.pair_coefficients(pairs, m_all, rho_all)
    a1 = fast.pair_coefficients(pairs, m_all, rho_all)
    assert fast.compiled() and not ref.compiled()
    assert _rel(a1, a0) <= TOL
    assert fast.n_fallback == ref.n_fallback
    acc0 = ref.viscous_acceleration(pairs, v_all, m_all, rho_all, mu_all)
    acc1 = fast.viscous_acceleration(pairs, v_all, m_all, rho_all, mu_all)
    assert _rel(acc1, acc0) <= TOL
    bad = CL.particle_terms(pairs, m_all, rho_all, fast.max_condition)["bad"]
    assert np.array_equal(bad, _taylor_rows(pairs, a0, m_all, rho_all))
    assert int(np.count_nonzero(bad)) == ref.n_fallback
    return bad, ref.n_fallback


def test_periodic_jittered_lattice_coefficients_and_viscosity_equal_numpy():
    bad, n_fb = _compare(*_scene("periodic"))
    assert n_fb == 0 and not bad.any()


def test_unsorted_pairs_give_the_same_coefficients():
    """Pairs not sorted by i (the order array of consistent_loops.rows)."""
    pairs, m_all, rho_all, mu_all, v_all = _scene("periodic", seed=5)
    perm = np.random.default_rng(0).permutation(len(pairs.i))
    shuffled = dataclasses.replace(
        pairs, i=pairs.i[perm], j=pairs.j[perm], r_ij=pairs.r_ij[perm], r=pairs.r[perm],
        W=pairs.W[perm], grad_W=pairs.grad_W[perm], F=pairs.F[perm])
    assert len(CL.rows(shuffled.i, shuffled.n_fluid)[1]) == len(perm)
    _compare(shuffled, m_all, rho_all, mu_all, v_all)
    a = _lap("numba").pair_coefficients(pairs, m_all, rho_all)
    b = _lap("numba").pair_coefficients(shuffled, m_all, rho_all)
    assert _rel(b, a[perm]) <= TOL


def test_walled_box_images_with_velocity_maps_equal_numpy():
    pairs, m_all, rho_all, mu_all, v_all = _scene("walls")
    assert pairs.images.n_images > 0 and np.any(pairs.images.b != 0)
    _compare(pairs, m_all, rho_all, mu_all, v_all)


def test_two_fluids_with_different_density_and_viscosity_equal_numpy():
    pairs, m_all, rho_all, mu_all, v_all = _scene("two_fluid")
    assert len(np.unique(rho_all)) == 2 and len(np.unique(mu_all)) == 2
    _compare(pairs, m_all, rho_all, mu_all, v_all)


def test_free_surface_fallback_rows_are_the_numpy_forms():
    """The isolated particle and the detached pair fall back (their moment), as the
    numpy form's rows do; the same set and n_fallback."""
    pairs, m_all, rho_all, mu_all, v_all = _scene("free")
    bad, n_fb = _compare(pairs, m_all, rho_all, mu_all, v_all)
    n = pairs.n_fluid
    assert bad[n - 3:].all() and n_fb >= 3


def test_condition_limit_rows_between_the_frobenius_bounds_follow_numpys_cond():
    """max_condition inside the clouds' cond(C_i) range: some rows fall back for their
    condition alone, some lie between the Frobenius bounds (numpy's cond decides
    there), and the rows that fall back are the numpy form's."""
    pairs, m_all, rho_all, mu_all, v_all = _scene("free", nx=14, seed=7)
    t = CL.particle_terms(pairs, m_all, rho_all, 20.0)
    assert t["n_undecided"] > 0
    fb_moment = CL.particle_terms(pairs, m_all, rho_all, 1e8)["bad"]
    bad, _ = _compare(pairs, m_all, rho_all, mu_all, v_all, max_condition=20.0)
    assert np.count_nonzero(bad & ~fb_moment) > 0


def test_passes_give_the_same_bits_on_one_and_two_threads():
    if int(numba.config.NUMBA_NUM_THREADS) < 2:
        pytest.skip("numba has one thread here")
    pairs, m_all, rho_all, mu_all, v_all = _scene("two_fluid")
    before = pairloops.threads()
    out = []
    try:
        for k in (1, 2):
            pairloops.set_threads(k)
            out.append((CL.coefficients(pairs, m_all, rho_all, 1e8)[0],
                        CL.viscosity(pairs, v_all, m_all, rho_all, mu_all, 1e8)[0]))
    finally:
        pairloops.set_threads(before)
    assert all(np.array_equal(a, b) for a, b in zip(out[0], out[1], strict=True))


def test_consistent_viscosity_follows_the_backend_rule():
    pairs, m_all, rho_all, mu_all, v_all = _scene("walls", nx=10)
    out = {b: correction.consistent_viscosity(pairs, v_all, m_all, rho_all, mu_all,
                                              backend=b) for b in ("auto", "numba", "numpy")}
    assert np.array_equal(out["auto"], out["numba"])
    assert _rel(out["numba"], out["numpy"]) <= TOL
    with pytest.raises(ValueError, match="pair_backend"):
        correction.consistent_viscosity(pairs, v_all, m_all, rho_all, mu_all, backend="x")


def _run(backend: str, monkeypatch, steps: int = 3):
    """A few steps of the 20^2 Taylor-Green with the consistent set (consistent viscous
    term, renormalised gradient, the consistent PPE Laplacian), ``pair_backend``."""
    from sphlab.config import load
    from sphlab.simulation import Simulation

    # the viscous term's backend: what the stepper passes once it hands
    # numerics.pair_backend to consistent_viscosity (a no-op then)
    orig = correction.consistent_viscosity

    def viscosity(*args, **kw):
        kw["backend"] = backend
        return orig(*args, **kw)

    monkeypatch.setattr(correction, "consistent_viscosity", viscosity)
    cfg = load(CONFIGS / "reference" / "taylor_green.yaml",
               {"particles.n": 400, "numerics.viscosity_eta": 0.0,
                "numerics.viscous_term": "consistent",
                "numerics.gradient_correction": "renormalised",
                "numerics.pair_backend": backend, "laplacian.name": "fatehi_manzari",
                "solver.name": "direct", "time.dt": 1e-3})
    sim = Simulation(cfg)
    assert sim.stepper.laplacian.compiled() == (backend == "numba")
    for _ in range(steps):
        sim.stepper.step(sim.state)
    monkeypatch.setattr(correction, "consistent_viscosity", orig)
    return sim.state


def test_taylor_green_with_the_consistent_set_agrees_on_both_backends(monkeypatch):
    s0 = _run("numpy", monkeypatch)
    s1 = _run("numba", monkeypatch)
    assert np.max(np.abs(s1.x - s0.x)) <= 1e-12
    assert _rel(s1.v, s0.v) <= 1e-10
    assert _rel(s1.p, s0.p) <= 1e-10


@pytest.mark.parametrize("sides, two_phase, compact", [
    ("no_slip", False, False), ("periodic", False, True), ("periodic_x", True, False),
    ("no_slip", True, True)])
def test_pair_list_form_equals_the_numpy_form_on_its_directed_pairs(sides, two_phase,
                                                                    compact):
    """consistent_viscosity_pairs on the Verlet list's undirected pairs (both ends of
    each, candidates beyond r_c included; compact: r_ab from the positions) against the
    numpy form on plist.directed(); with max_condition inside the cond range the same
    rows fall back."""
    from test_performance_equivalence import _setup

    from sphlab.neighbours import PairList

    setup = _setup(400, sides=sides, two_phase=two_phase)
    h = 1.3 * setup.dx
    pl = PairList(setup.bounds, setup.sides, registry.create("kernels", "cubic_spline"), h,
                  skin=0.3 * h, backend="numba")
    if compact:
        pl.compact_pairs = 0
    pl.update(setup.x)
    assert pl.compact == compact and pl.n_pairs > pl.n_ff > 0
    pairs = pl.directed()
    im = pairs.images
    m = setup.m * (1.0 + 0.2 * np.random.default_rng(1).random(setup.n))  # V varies
    m_all, rho_all, mu_all = im.scalar(m), im.scalar(setup.rho), im.scalar(setup.mu)
    v_all = im.velocity(setup.v)
    ref = correction.consistent_viscosity(pairs, v_all, m_all, rho_all, mu_all,
                                          backend="numpy")
    out = correction.consistent_viscosity_pairs(pl, setup.v, m, setup.rho, setup.mu)
    assert _rel(out, ref) <= TOL
    num = correction.consistent_viscosity_pairs(pl, setup.v, m, setup.rho, setup.mu,
                                                backend="numpy")
    assert np.array_equal(num, ref)
    ref_c = _lap("numpy", max_condition=2.4)  # inside the clouds' cond(C_i) range
    acc0 = ref_c.viscous_acceleration(pairs, v_all, m_all, rho_all, mu_all)
    acc1, bad = CL.viscosity_pairlist(pl, setup.v, m, setup.rho, setup.mu, 2.4)
    a0 = ref_c.pair_coefficients(pairs, m_all, rho_all)
    assert 0 < ref_c.n_fallback == np.count_nonzero(bad) < pairs.n_fluid
    assert np.array_equal(bad, _taylor_rows(pairs, a0, m_all, rho_all))
    assert _rel(acc1, acc0) <= TOL

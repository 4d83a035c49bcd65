"""The compiled cell-list search (sphlab.cell_list) gives the k-d tree's pair list.

Same candidate pairs (as sets), the pairs sorted, the same CSR pattern and slot maps
(matched pair by pair), the same output for any thread count, and steps equal to the
k-d tree path's to round-off (the pairs of a particle are summed in another order).
"""

from __future__ import annotations

import numpy as np
import pytest
from test_performance_equivalence import _close, _run, _setup, _stepper

from sphlab import cell_list, registry
from sphlab.neighbours import PairList

numba = pytest.importorskip("numba")

SIDES = ("no_slip", "free_slip", "periodic_x", "periodic")


def _pair_lists(setup, skin: float = 0.3, x=None):
    h = 1.3 * setup.dx
    kern = registry.create("kernels", "cubic_spline")
    out = {}
    for search in ("kdtree", "cell_list"):
        pl = PairList(setup.bounds, setup.sides, kern, h, skin=skin * h, backend="numba",
                      search=search)
        pl.update(setup.x if x is None else x)
        out[search] = pl
    return out["kdtree"], out["cell_list"]


def _by_pair(pl):
    """(a, b, slot_a) of every candidate and (a, b, slot_b) of the fluid-fluid ones,
    in (a, b) order."""
    o = np.lexsort((pl.b, pl.a))
    f = np.lexsort((pl.b[:pl.n_ff], pl.a[:pl.n_ff]))
    return (pl.a[o], pl.b[o], pl.slot_a[o], pl.b[:pl.n_ff][f], pl.slot_b[f])


def _assert_same_list(pk, pc):
    assert pc.n_ff == pk.n_ff and pc.n_pairs == pk.n_pairs and pc.n_nz == pk.n_nz
    # the cell list's pairs come sorted: by a then b, fluid-fluid first
    for s in (slice(0, pc.n_ff), slice(pc.n_ff, pc.n_pairs)):
        key = pc.a[s] * (pc.n_pairs + len(pc.images.src)) + pc.b[s]
        assert np.all(np.diff(key) > 0)
    assert np.all(pc.b[:pc.n_ff] < pc.n_fluid) and np.all(pc.b[pc.n_ff:] >= pc.n_fluid)
    assert np.all(pc.a < pc.b)
    for u, v in zip(_by_pair(pk), _by_pair(pc), strict=True):
        assert np.array_equal(u, v)
    for k in ("indptr", "indices", "slot_diag"):
        assert np.array_equal(getattr(pk, k), getattr(pc, k)), k
    assert pc.indptr.dtype == pk.indptr.dtype and pc.indices.dtype == pk.indices.dtype


@pytest.mark.parametrize("sides", SIDES)
@pytest.mark.parametrize("skin", [0.0, 0.3, 1.0])
def test_cell_list_gives_the_kdtree_pairs_and_pattern(sides, skin):
    _assert_same_list(*_pair_lists(_setup(900, sides=sides), skin=skin))


def test_cell_list_with_crowded_and_spread_out_particles():
    """A cluster (more partners than the search's first buffer holds) and particles far
    apart (the grid's cells widen)."""
    setup = _setup(900, sides="periodic")
    x = setup.x.copy()
    x[:200] = 0.5 + 1e-3 * (np.random.default_rng(3).random((200, 2)) - 0.5)
    _assert_same_list(*_pair_lists(setup, x=x))
    rng = np.random.default_rng(4)
    pts = rng.random((300, 2)) * 1e3
    a, b, n_ff = cell_list.search(pts, 250, 5.0)
    from scipy.spatial import cKDTree

    ab = cKDTree(pts).query_pairs(5.0, output_type="ndarray")
    ab = ab[ab[:, 0] < 250]
    got = set(zip(a.tolist(), b.tolist(), strict=True))
    assert got == set(zip(ab[:, 0].tolist(), ab[:, 1].tolist(), strict=True))
    assert n_ff == int(np.count_nonzero(ab[:, 1] < 250))


def test_cell_list_refuses_positions_that_are_not_finite():
    x = np.random.default_rng(5).random((100, 2))
    for bad in (np.nan, np.inf):
        y = x.copy()
        y[7, 1] = bad
        with pytest.raises(ValueError, match="finite"):
            cell_list.search(y, 90, 0.1)
    a, b, n_ff = cell_list.search(x[:0], 0, 0.1)
    assert len(a) == len(b) == n_ff == 0


def test_cell_list_is_the_same_on_any_number_of_threads():
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba has one thread here")
    setup = _setup(1600, sides="periodic")
    before = numba.get_num_threads()
    out = []
    try:
        for t in (1, 2):
            numba.set_num_threads(t)
            _, pc = _pair_lists(setup)
            out.append([pc.a, pc.b, pc.indptr, pc.indices, pc.slot_a, pc.slot_b,
                        pc.slot_diag])
    finally:
        numba.set_num_threads(before)
    for u, v in zip(*out, strict=True):
        assert np.array_equal(u, v)


@pytest.mark.parametrize("sides, extra", [
    ("no_slip", {"shifting": "fickian"}),
    ("free_slip", {"pressure_gradient": "symmetric"}),
    ("periodic", {"shifting": "fickian"}),
    ("periodic_x", {"divergence_weight": "mass", "shifting": "xu"}),
])
def test_cell_list_steps_equal_kdtree_steps(sides, extra):
    """Eight steps (direct solver, searches among them) on both searches."""
    setup = _setup(sides=sides)
    out = {}
    for search in ("kdtree", "cell_list"):
        st = _stepper(setup, pair_backend="numba", warm_start=1, neighbour_skin=0.05,
                      **extra)
        st.plist.search = search
        out[search] = _run(st, 8)
        assert st.plist.n_builds > 2
    (sk, rk), (sc, rc) = out["kdtree"], out["cell_list"]
    assert _close(sk.x, sc.x, 1e-12)
    assert _close(sk.v, sc.v, 1e-10)
    assert _close(sk.p, sc.p, 1e-9)
    for a, b in zip(rk, rc, strict=True):
        assert a.n_pairs == b.n_pairs


def test_default_search_follows_the_backend():
    setup = _setup(400)
    kern = registry.create("kernels", "cubic_spline")
    h = 1.3 * setup.dx
    assert PairList(setup.bounds, setup.sides, kern, h, backend="numba").search == "cell_list"
    assert PairList(setup.bounds, setup.sides, kern, h, backend="numpy").search == "kdtree"
    with pytest.raises(ValueError, match="accepted"):
        PairList(setup.bounds, setup.sides, kern, h, search="octree")


def _operators(pl, setup):
    from sphlab import operators as op
    from sphlab.shifting import fickian_displacement_pairs

    m, rho, mu = setup.m, setup.rho, setup.mu
    V = m / rho
    p = np.sin(3 * setup.x[:, 0]) * np.cos(2 * setup.x[:, 1])
    lap = registry.create("laplacians", "cleary_monaghan")
    v_xy = op.velocity_components(pl, setup.v)
    r = {}
    for u in (True, False):
        r[f"div{u}"] = op.divergence_pairs(pl, v_xy, V, uniform=u)
        r[f"grad{u}"] = op.gradient_pairs(pl, p, V, uniform=u)
        r[f"points{u}"] = op.gradient_of_points(pl, v_xy[0], V, uniform=u)
        r[f"visc{u}"] = op.morris_viscosity_pairs(pl, v_xy, m, rho, mu, 1e-4, uniform=u)
        r[f"density{u}"] = op.summation_density_pairs(pl, V, 1.7, uniform=u)
        r[f"fick{u}"] = fickian_displacement_pairs(pl, setup.v, 1e-3, V, setup.dx,
                                                   uniform=u)
    r["harmonic"] = op.gradient_pairs(pl, p, V, pair_weight=2.0 / (pl.at_a(rho)
                                                                   + pl.at_b(rho)))
    r["symmetric"] = op.gradient_symmetric_pairs(pl, p, m, rho)
    for sym in (True, False):
        K, w = op.assemble_ppe(pl, lap, m, rho, symmetric_pairs=sym)
        r[f"K{sym}"] = K.data.copy()
    for k in PairList._GEOMETRY:
        r[k] = getattr(pl, k).copy()
    return r


@pytest.mark.parametrize("sides", ["no_slip", "periodic"])
@pytest.mark.parametrize("two_phase", [False, True])
@pytest.mark.parametrize("kernel", ["cubic_spline", "bumped"])
def test_per_particle_sums_equal_the_pair_loops_to_the_bit(sides, two_phase, kernel):
    """On the cell list's pairs the parallel per-particle sums (pairloops *_g) add the
    terms of the serial pair-by-pair loops in the same order: the same to the bit, on
    one thread and on two (also with a kernel of no compiled form: numpy geometry)."""
    from sphlab_plugins.kernels import CubicSpline

    class Bumped(CubicSpline):
        def W(self, r, h):
            return 2.0 * super().W(r, h)

    setup = _setup(900, sides=sides, two_phase=two_phase)
    h = 1.3 * setup.dx
    kern = Bumped() if kernel == "bumped" else registry.create("kernels", kernel)
    pc = PairList(setup.bounds, setup.sides, kern, h, skin=0.3 * h, backend="numba")
    assert pc.search == "cell_list"
    before = numba.get_num_threads()
    results = []
    try:
        for t, forced in ((1, False), (1, True), (min(2, numba.config.NUMBA_NUM_THREADS),
                                                  True)):
            numba.set_num_threads(t)
            pc.parallel_threads = 1 if forced else 2
            pc.update(setup.x)
            assert (pc.gather is not None) is forced
            results.append(_operators(pc, setup))
    finally:
        numba.set_num_threads(before)
    serial = results[0]
    for res in results[1:]:
        assert res.keys() == serial.keys()
        for k, v in serial.items():
            assert np.array_equal(res[k], v), k


# --------------------------------------------------------------------------- threads
def test_thread_count_from_config_environment_or_default(monkeypatch):
    from sphlab import pairloops

    top = numba.config.NUMBA_NUM_THREADS
    monkeypatch.delenv(pairloops.THREADS_ENV, raising=False)
    assert pairloops.resolve_threads(None) == 1
    assert pairloops.resolve_threads(0) == top
    assert pairloops.resolve_threads(10**6) == top
    monkeypatch.setenv(pairloops.THREADS_ENV, "0")
    assert pairloops.resolve_threads(None) == top
    assert pairloops.resolve_threads(1) == 1  # the config's value wins
    monkeypatch.setenv(pairloops.THREADS_ENV, "two")
    with pytest.raises(ValueError, match="SPHLAB_THREADS='two'"):
        pairloops.resolve_threads(None)
    with pytest.raises(ValueError, match=">= 0"):
        pairloops.resolve_threads(-1)
    monkeypatch.setattr(pairloops, "numba", None)
    assert pairloops.resolve_threads(4) == 1


def test_runs_on_one_and_two_threads_are_identical_and_record_it(monkeypatch):
    """A short spin-down (shifting, walls, searches) through the configuration: the same
    dataset to the bit on one and two threads; the dataset records the thread count and
    the search."""
    from sphlab import config, pairloops
    from sphlab.simulation import Simulation

    monkeypatch.delenv(pairloops.THREADS_ENV, raising=False)
    top = min(2, numba.config.NUMBA_NUM_THREADS)
    out = {}
    before = numba.get_num_threads()
    try:
        for t in sorted({1, top}):
            cfg = config.resolve({"scene": {"name": "vortex_spindown"},
                                  "shifting": {"method": "fickian"},
                                  "numerics": {"threads": t}},
                                 {"particles.n": 900, "time.t_end": 0.05,
                                  "time.dt": 0.005})
            sim = Simulation(cfg)
            assert sim.run(progress=False).status == "ok"
            assert sim.stepper.plist.n_builds >= 2  # a search during the run
            ds = sim.dataset()
            assert ds.attrs["threads"] == t and ds.attrs["neighbour_search"] == "cell_list"
            out[t] = (sim.state.x.copy(), sim.state.v.copy(), sim.state.p.copy())
    finally:
        numba.set_num_threads(before)
    for u, v in zip(out[1], out[top], strict=True):
        assert np.array_equal(u, v)
    with pytest.raises(config.ConfigError, match="threads"):
        config.resolve({"scene": {"name": "vortex_spindown"}, "numerics": {"threads": -1}})


def test_openmp_threads_wait_passively_unless_the_user_says_otherwise():
    import os
    import subprocess
    import sys

    code = "import os, sphlab.pairloops; print(os.environ['OMP_WAIT_POLICY'])"
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, check=True).stdout.strip()
    assert out == "PASSIVE"
    out = subprocess.run([sys.executable, "-c", code], env={**env, "OMP_WAIT_POLICY": "ACTIVE"},
                         capture_output=True, text=True, check=True).stdout.strip()
    assert out == "ACTIVE"


@pytest.mark.parametrize("sides", ["no_slip", "free_slip", "periodic"])
def test_compiled_point_velocities_equal_the_images_to_the_bit(sides):
    """operators.velocity_components on the numba backend: Images.velocity's values,
    with and without the body-force share of the images."""
    from sphlab import operators as op

    setup = _setup(900, sides=sides)
    _, pc = _pair_lists(setup)
    v = setup.v + 0.1
    for dv in (None, np.array([0.0, -9.81e-3])):
        got = op.velocity_components(pc, v, dv)
        want = pc.images.velocity(v, dv)
        assert np.array_equal(got[0], want[:, 0]) and np.array_equal(got[1], want[:, 1])

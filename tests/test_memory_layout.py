"""The memory-lean layout of the pair list (issue 15, item 3) changes no result.

- the compiled serial path stores dx, dy, inside, W and F only: r^2, r and grad W are
  recomputed by the same operations, to the same bits, and only when read;
- on large (``compact``) lists the PPE matrix holds no zero entries (the skin's
  candidates beyond r_c), so a solver keeps it without a copy; its products equal those
  of the full pattern to the bit; and the pair indices and slots take 4 bytes: the same
  steps to the bit;
- the coefficients' scratch buffer is freed after the assembly;
- glibc's mmap threshold is fixed, unless the user set it.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from test_performance_equivalence import _setup

from sphlab import allocator, registry
from sphlab import operators as op
from sphlab.config import resolve
from sphlab.neighbours import PairList, PairView
from sphlab.simulation import Simulation

numba = pytest.importorskip("numba")

SIDES = ("no_slip", "periodic")


@pytest.fixture(autouse=True)
def _one_thread():
    """The serial compiled loops (a run's default: one thread)."""
    from sphlab import pairloops

    before = pairloops.threads()
    pairloops.set_threads(1)
    yield
    pairloops.set_threads(before)


def _plist(setup, backend: str = "numba", compact: bool = False, **kw) -> PairList:
    h = 1.3 * setup.dx
    kern = registry.create("kernels", "cubic_spline")
    pl = PairList(setup.bounds, setup.sides, kern, h, skin=0.3 * h, backend=backend, **kw)
    if compact:
        pl.compact_pairs = 0
    pl.update(setup.x)
    return pl


@pytest.mark.parametrize("sides", SIDES)
@pytest.mark.parametrize("compact", [False, True])
def test_compiled_path_stores_few_pair_arrays_and_derives_the_rest_to_the_bit(sides,
                                                                             compact):
    setup = _setup(900, sides=sides)
    pl = _plist(setup, compact=compact)
    assert pl.compact is compact
    stored = {k for k in pl._buffers if isinstance(k, str)}
    assert stored == set(PairList._STORED_COMPACT if compact else PairList._STORED)
    assert set(pl._derived) == (set() if compact else {"dx", "dy"})  # nothing derived yet
    # a Laplacian's view reads r and r_ij block by block, without deriving the list's
    view = PairView(pl, block=slice(0, 100))
    xs, ys = pl.x_all
    dx = xs[pl.a[:100]] - xs[pl.b[:100]]
    dy = ys[pl.a[:100]] - ys[pl.b[:100]]
    assert np.array_equal(view.r, np.sqrt(dx * dx + dy * dy))
    assert np.array_equal(view.r_ij, np.column_stack([dx, dy]))
    assert set(pl._derived) <= {"dx", "dy"} and (compact or {"dx", "dy"} <= set(pl._derived))
    # what is derived equals what the geometry pass of the numpy path stores
    ref = _plist(setup, backend="numpy", search="cell_list")  # the same pairs
    for k in ("r2", "r", "gx", "gy", "dx", "dy", "W", "F", "inside"):
        assert np.array_equal(getattr(pl, k), getattr(ref, k)), k
    assert set(pl._derived) == {"dx", "dy", "r2", "r", "gx", "gy"}
    pl.update(setup.x + 1e-4 * setup.dx)  # the next update derives afresh
    assert set(pl._derived) == (set() if compact else {"dx", "dy"})


@pytest.mark.parametrize("sides", SIDES)
def test_operators_on_a_compact_list_equal_the_stored_layout_to_the_bit(sides):
    """The compiled loops take r_ab from the positions on a compact list: the same sums."""
    from sphlab.shifting import fickian_displacement_pairs

    setup = _setup(900, sides=sides, two_phase=True)
    out = []
    for compact in (False, True):
        pl = _plist(setup, compact=compact)
        v_xy = op.velocity_components(pl, setup.v)
        V = setup.m / setup.rho
        p = np.sin(3 * setup.x[:, 0]) * np.cos(2 * setup.x[:, 1])
        r = [op.divergence_pairs(pl, v_xy, V), op.gradient_pairs(pl, p, V),
             op.gradient_of_points(pl, v_xy[0], V),
             op.gradient_symmetric_pairs(pl, p, setup.m, setup.rho),
             op.morris_viscosity_pairs(pl, v_xy, setup.m, setup.rho, setup.mu, 1e-4),
             fickian_displacement_pairs(pl, setup.v, 1e-3, V, setup.dx)]
        for u in (True, False):
            r.append(op.divergence_pairs(pl, v_xy, V, uniform=u))
        assert set(pl._derived) == (set() if compact else {"dx", "dy"})  # none derived
        out.append(r)
    for u, v in zip(*out, strict=True):
        assert np.array_equal(u, v)


@pytest.mark.parametrize("sides", SIDES)
def test_ppe_matrix_has_no_zero_entries_and_the_products_of_the_full_pattern(sides):
    setup = _setup(900, sides=sides)
    lap = registry.create("laplacians", "cleary_monaghan")
    for backend in ("numba", "numpy"):
        pl = _plist(setup, backend=backend, compact=True, search="cell_list")
        assert pl.compact
        K, _ = op.assemble_ppe(pl, lap, setup.m, setup.rho)
        assert K.nnz < pl.n_nz and np.all(K.data != 0.0)  # the skin's zeros are gone
        small = _plist(setup, backend=backend, search="cell_list")
        K_full, _ = op.assemble_ppe(small, lap, setup.m, setup.rho)  # not compact
        assert not small.compact and K_full.nnz == small.n_nz
        assert np.array_equal(K_full.toarray(), K.toarray())
        assert np.all(np.diff(K.indptr) > 0) and K.has_sorted_indices
        full = np.zeros(pl.n_nz)  # the same matrix in the full pattern
        rows = np.repeat(np.arange(pl.n_fluid), np.diff(K.indptr))
        full[[pl.indptr[r] + np.searchsorted(pl.indices[pl.indptr[r]:pl.indptr[r + 1]], c)
              for r, c in zip(rows, K.indices, strict=True)]] = K.data
        F = pl.matrix(full)
        assert np.array_equal(F.toarray(), K.toarray())
        x = np.random.default_rng(0).standard_normal(pl.n_fluid)
        assert np.array_equal(F @ x, K @ x)  # zeros add nothing: the same bits
        assert np.array_equal(K.diagonal(), F.diagonal())


def test_pruning_keeps_not_a_number_entries():
    setup = _setup(400)
    pl = _plist(setup, compact=True)
    data = np.zeros(pl.n_nz + 1)
    data[pl.slot_diag] = 1.0
    data[pl.slot_a[0]] = np.nan
    full = data[:pl.n_nz].copy()
    K = pl.pruned_matrix(data)  # compacts data in place (it owns its memory)
    assert len(data) == K.nnz == pl.n_fluid + 1 and np.isnan(K.data).sum() == 1
    ref = pl.matrix(full).copy()
    ref.eliminate_zeros()
    assert np.array_equal(K.indices, ref.indices) and np.array_equal(K.indptr, ref.indptr)


def _spindown(compact: int, steps: int = 12):
    old = PairList.compact_pairs
    PairList.compact_pairs = compact
    try:
        cfg = resolve({"scene": {"name": "vortex_spindown", "placement": "lattice"},
                       "solver": {"name": "pyamg_rs", "sweep": "forward_backward"}},
                      {"particles.n": 1200, "time.t_end": 100.0, "time.dt": 4e-3})
        sim = Simulation(cfg)
        for _ in range(steps):
            sim.stepper.step(sim.state)
        return sim.state.x.copy(), sim.state.p.copy(), sim.stepper.plist
    finally:
        PairList.compact_pairs = old


def test_four_byte_pair_indices_give_the_same_steps_to_the_bit():
    x8, p8, pl8 = _spindown(compact=2**40)
    x4, p4, pl4 = _spindown(compact=0)
    assert pl8.a.dtype == np.intp and pl4.a.dtype == np.int32
    for k in ("b", "src_b", "slot_a", "slot_b"):
        assert getattr(pl4, k).dtype == np.int32, k
    assert pl4.n_builds >= 2  # a search again, with its own compact indices
    assert np.array_equal(x8, x4) and np.array_equal(p8, p4)


def test_blockwise_assembly_frees_its_scratch_and_equals_one_block():
    setup = _setup(900, two_phase=True)
    lap = registry.create("laplacians", "cleary_monaghan")
    pl = _plist(setup, compact=True)
    K1, _ = op.assemble_ppe(pl, lap, setup.m, setup.rho)
    pl.block_pairs = max(pl.n_pairs // 5, 1)
    K5, _ = op.assemble_ppe(pl, lap, setup.m, setup.rho)
    assert not any(isinstance(k, tuple) and k[0] == "scratch" for k in pl._buffers)
    assert np.array_equal(K1.data, K5.data) and np.array_equal(K1.indices, K5.indices)


def test_mmap_threshold_is_fixed_unless_the_user_sets_it():
    import platform

    if platform.system() != "Linux" or not platform.libc_ver()[0].startswith("glibc"):
        pytest.skip("glibc only")
    assert allocator.release_large_blocks() is True
    assert allocator.release_large_blocks() is True  # once per process
    code = "from sphlab import allocator; print(allocator.release_large_blocks())"
    env = {"MALLOC_MMAP_THRESHOLD_": "131072", "PATH": "/usr/bin:/bin"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, check=True)
    assert out.stdout.strip() == "False"


def test_a_rebuilt_hierarchy_frees_the_old_one_without_the_cyclic_collector():
    """The cycle preconditioner holds no reference cycle: once the solver builds a new
    hierarchy the old one is gone at once (it was kept until gc ran: 0.4 GiB at 10^6)."""
    import gc
    import weakref

    import scipy.sparse as sp
    from sphlab_plugins.solvers import PyAMGRugeStuben

    n = 30
    T = sp.diags([-np.ones(n - 1), 2.0 * np.ones(n), -np.ones(n - 1)], [-1, 0, 1])
    A = (sp.kron(T, sp.identity(n)) + sp.kron(sp.identity(n), T)).tocsr()
    b = np.random.default_rng(1).standard_normal(n * n)
    for engine in ("pyamg", "auto"):
        s = PyAMGRugeStuben(engine=engine, max_coarse=4)
        s.solve(A, b)
        old = weakref.ref(s._ml)
        gc.disable()
        try:
            s.setup(A * 1.5)
            assert s._ml is not None and old() is None, engine
        finally:
            gc.enable()


@pytest.mark.parametrize("sides", SIDES)
@pytest.mark.parametrize("two_phase", [False, True])
@pytest.mark.parametrize("compact", [False, True])
def test_two_gradients_in_one_pass_equal_two_calls_to_the_bit(sides, two_phase, compact):
    """The shift's velocity gradients in one pass over the pairs (``gradients_of_points``)
    equal two calls of ``gradient_of_points``, uniform and weighted."""
    setup = _setup(900, sides=sides, two_phase=two_phase)
    pl = _plist(setup, compact=compact)
    u, w = op.velocity_components(pl, setup.v)
    V = setup.m / setup.rho * (1.0 + 0.2 * np.random.default_rng(5).random(setup.n))
    for uniform in (True, False):
        gu, gw = op.gradients_of_points(pl, u, w, V, uniform=uniform)
        assert np.array_equal(gu, op.gradient_of_points(pl, u, V, uniform=uniform))
        assert np.array_equal(gw, op.gradient_of_points(pl, w, V, uniform=uniform))

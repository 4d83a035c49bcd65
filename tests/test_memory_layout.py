"""The memory-lean layout of the pair list (issue 15, item 3) changes no result.

- the compiled serial path stores dx, dy, inside, W and F only: r^2, r and grad W are
  recomputed by the same operations, to the same bits, and only when read;
- the PPE matrix holds no zero entries (the skin's candidates beyond r_c), so a solver
  keeps it without a copy; its products equal those of the full pattern to the bit;
- large lists store 4-byte pair indices and slots: the same steps to the bit;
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


def _plist(setup, backend: str = "numba", **kw) -> PairList:
    h = 1.3 * setup.dx
    kern = registry.create("kernels", "cubic_spline")
    pl = PairList(setup.bounds, setup.sides, kern, h, skin=0.3 * h, backend=backend, **kw)
    pl.update(setup.x)
    return pl


@pytest.mark.parametrize("sides", SIDES)
def test_compiled_path_stores_five_pair_arrays_and_derives_the_rest_to_the_bit(sides):
    setup = _setup(900, sides=sides)
    pl = _plist(setup)
    assert pl._derived == {}  # nothing derived until asked for
    stored = {k for k in pl._buffers if isinstance(k, str)}
    assert stored == set(PairList._STORED)
    # a Laplacian's view reads r block by block, without deriving the whole list's
    view = PairView(pl, block=slice(0, 100))
    assert np.array_equal(view.r, np.sqrt(pl.dx[:100] ** 2 + pl.dy[:100] ** 2))
    assert pl._derived == {}
    # what is derived equals what the geometry pass of the numpy path stores
    ref = _plist(setup, backend="numpy", search="cell_list")  # the same pairs
    for k in ("r2", "r", "gx", "gy", "dx", "dy", "W", "F", "inside"):
        assert np.array_equal(getattr(pl, k), getattr(ref, k)), k
    assert set(pl._derived) == {"r2", "r", "gx", "gy"}
    pl.update(setup.x + 1e-4 * setup.dx)  # the next update derives afresh
    assert pl._derived == {}


@pytest.mark.parametrize("sides", SIDES)
def test_ppe_matrix_has_no_zero_entries_and_the_products_of_the_full_pattern(sides):
    setup = _setup(900, sides=sides)
    lap = registry.create("laplacians", "cleary_monaghan")
    for backend in ("numba", "numpy"):
        pl = _plist(setup, backend=backend)
        K, _ = op.assemble_ppe(pl, lap, setup.m, setup.rho)
        assert K.nnz < pl.n_nz and np.all(K.data != 0.0)  # the skin's zeros are gone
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
    pl = _plist(setup)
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
    pl = _plist(setup)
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

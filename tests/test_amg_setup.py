"""The memory-lean Ruge-Stuben set-up (plugins/amg_setup.py) against
``pyamg.ruge_stuben_solver``: every level's A, P, R and splitting, the smoothers and the
coarse solver to the bit, on the PPEs of real runs (a Poisson-disk spin-down with its
constant null space, a free-surface drop without one) and on matrices where the lean
steps do not apply (unsorted columns, int64 indices, a strength pattern outside A's
nonzeros), which take pyamg's own; and the solver's solves with it, the same bits."""

from __future__ import annotations

import numpy as np
import pyamg
import pytest
import scipy.sparse as sp
from helpers_ppe import ppe_systems
from sphlab_plugins import amg_setup as L
from sphlab_plugins import solvers as S


def _ppe(config: str, sets: dict, steps: int) -> list[sp.csr_matrix]:
    """The PPE matrices that ``steps`` steps of a run solve."""
    return [K for K, *_ in ppe_systems(config, sets, steps)]


@pytest.fixture(scope="module")
def spin_down():
    return _ppe("configs/vortex_spindown.yaml", {"particles.n": 3000}, 2)


@pytest.fixture(scope="module")
def drop():
    return _ppe("configs/reference/elliptic_drop.yaml",
                {"solver.name": "pyamg_rs", "solver.sweep": "forward_backward"}, 1)


def _same_sparse(a, b):
    assert type(a) is type(b) and a.format == b.format and a.shape == b.shape
    for k in ("indptr", "indices", "data"):
        x, y = getattr(a, k), getattr(b, k)
        assert x.dtype == y.dtype, k
        assert np.array_equal(x, y), k


def _same_hierarchy(ml, ref):
    assert len(ml.levels) == len(ref.levels)
    for lv, lr in zip(ml.levels, ref.levels, strict=True):
        _same_sparse(lv.A, lr.A)
        assert hasattr(lv, "P") == hasattr(lr, "P")
        if hasattr(lr, "P"):
            _same_sparse(lv.P, lr.P)
            _same_sparse(lv.R, lr.R)
            assert lv.splitting.dtype == lr.splitting.dtype
            assert np.array_equal(lv.splitting, lr.splitting)
            assert lv.presmoother.__name__ == lr.presmoother.__name__
    b = np.random.default_rng(0).standard_normal(ml.levels[0].A.shape[0])
    assert np.array_equal(ml.aspreconditioner(cycle="V") @ b,
                          ref.aspreconditioner(cycle="V") @ b)


def _both(A, theta=0.05, second_pass=True, max_coarse=300):
    pre, post = S._smoothers("gauss_seidel", "forward_backward", S.JACOBI_OMEGA)
    kw = dict(presmoother=pre, postsmoother=post, max_coarse=max_coarse,
              coarse_solver=S._coarse_solver(A))
    ref = pyamg.ruge_stuben_solver(A, strength=("classical", {"theta": theta}),
                                   CF=("RS", {"second_pass": second_pass}), **kw)
    del pre, post
    ml = L.ruge_stuben_solver(A, theta=theta, second_pass=second_pass, **kw)
    return ml, ref


@pytest.mark.parametrize("theta", [0.05, 0.25])
@pytest.mark.parametrize("second_pass", [True, False])
def test_same_hierarchy_spin_down(spin_down, theta, second_pass):
    for K in spin_down:
        A = S._pruned(K)
        _same_hierarchy(*_both(A, theta, second_pass, max_coarse=10))


def test_same_hierarchy_drop(drop):
    for K in drop:
        _same_hierarchy(*_both(S._pruned(K)))


def test_lean_steps_apply(spin_down, monkeypatch):
    """The spin-down's levels are built here, not by pyamg's level build, and the finest
    (canonical) one without scipy's entry-wise product (a fall-back would give the same
    bits, not the same memory)."""
    calls = []
    monkeypatch.setattr(L._classical, "_extend_hierarchy",
                        lambda *a, **k: calls.append(1) or (_ for _ in ()).throw(
                            AssertionError("pyamg's level build")))
    products = []
    orig = sp.csr_array.multiply

    def spy(self, other):
        products.append(self.shape[0])
        return orig(self, other)

    monkeypatch.setattr(sp.csr_array, "multiply", spy)
    A = S._pruned(spin_down[0])
    ml = L.ruge_stuben_solver(A, theta=0.05, second_pass=True,
                              presmoother="gauss_seidel", postsmoother="gauss_seidel",
                              max_coarse=10, coarse_solver="pinv")
    assert len(ml.levels) > 2 and not calls
    if L.njit is not None:
        assert A.shape[0] not in products


def test_fallbacks_same_bits(spin_down):
    A = S._pruned(spin_down[0]).tocsr()
    # unsorted columns: pyamg's level build
    U = A.copy()
    U.has_sorted_indices = False
    rng = np.random.default_rng(1)
    for i in rng.choice(A.shape[0], 50, replace=False):
        s = slice(U.indptr[i], U.indptr[i + 1])
        p = rng.permutation(s.stop - s.start)
        U.indices[s], U.data[s] = U.indices[s][p], U.data[s][p]
    assert not L._canonical(U)
    _same_hierarchy(*_both(U))
    # int64 indices
    W = sp.csr_matrix((A.data, A.indices.astype(np.int64), A.indptr.astype(np.int64)),
                      shape=A.shape)
    _same_hierarchy(*_both(W))
    # an explicit zero in A (C keeps no zero, so the lean path still applies) and a
    # csr_array input
    Z = sp.csr_array(A.copy())
    Z.data[Z.indptr[5] + 1] = 0.0
    _same_hierarchy(*_both(Z))


def test_values_step_checks():
    """_inside: C's pattern inside A's nonzeros, A finite (else scipy's product)."""
    if L.njit is None:
        pytest.skip("numba is not installed")
    A = sp.csr_array(np.array([[2.0, -1.0, 0.0], [-1.0, 2.0, -1.0], [0.0, -1.0, 2.0]]))
    C = A.copy()
    assert L._inside(A.indptr, A.indices, A.data, C.indptr, C.indices)
    B = A.copy()
    B.data[1] = 0.0
    assert not L._inside(B.indptr, B.indices, B.data, C.indptr, C.indices)
    B = A.copy()
    B.data[0] = np.inf
    assert not L._inside(B.indptr, B.indices, B.data, C.indptr, C.indices)
    D = sp.csr_array(np.array([[2.0, -1.0, 1.0], [-1.0, 2.0, -1.0], [0.0, -1.0, 2.0]]))
    assert not L._inside(A.indptr, A.indices, A.data, D.indptr, D.indices)


def test_solver_same_solves(spin_down):
    """pyamg_rs with ``build: lean`` (the default) solves as with ``build: pyamg``
    (pyamg.ruge_stuben_solver): the same hierarchy, the same iterates to the bit."""
    out = {}
    for build in ("lean", "pyamg"):
        s = S.PyAMGRugeStuben(theta=0.05, sweep="forward_backward", max_coarse=300,
                              build=build)
        assert s.get_params()["build"] == build
        res = []
        for K in spin_down:
            f = np.random.default_rng(2).standard_normal(K.shape[0])
            f -= f.mean()
            x, info = s.solve(K, f, nullspace=np.ones(K.shape[0]))
            res.append((x, info.iterations, [lv.A.nnz for lv in s._ml.levels]))
        out[build] = res
    for (x, it, nz), (y, jt, mz) in zip(out["lean"], out["pyamg"], strict=True):
        assert it == jt and nz == mz and np.array_equal(x, y)
    assert S.PyAMGRugeStuben().build == "lean"
    with pytest.raises(ValueError, match="build"):
        S.PyAMGRugeStuben(build="fast")

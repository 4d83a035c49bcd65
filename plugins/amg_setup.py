"""pyamg's Ruge-Stuben set-up with less memory, the same hierarchy to the bit.

``pyamg.ruge_stuben_solver`` (classical strength, RS splitting, classical interpolation)
copies the strength matrix C several times per level: the strength routine takes |C| and
the row-scaled |C| as new matrices, the splitting goes through a COO copy of C without
its diagonal and a transpose with values, the interpolation copies C and multiplies it
entry-wise by A (scipy's product allocates nnz(C) + nnz(A) entries and prunes into a
third copy), and C is still alive during the Galerkin product R A P. At 10^6 spin-down
particles (21 M entries in A, 13 M in C) the build's memory rose 0.61 GiB above its
start, and set the run's peak (benchmarks/peak_memory.py, issue 15 item 3); here 0.35.

:func:`ruge_stuben_solver` runs the same pyamg core routines (``amg_core``) on the same
arrays in the same order, and does the rest in place:

- strength: |S| and the scaling by each row's largest entry overwrite S (the products
  are the ones ``scale_rows`` computes);
- splitting: the graph of S without its diagonal and its transpose are built as index
  arrays with 1-byte values (the splitting reads no values);
- interpolation: the strong F-F connections are removed from C itself (it is not used
  afterwards), and A's values are written into C's pattern where pyamg multiplies a
  copy of C (all ones) by A: the same entries, 1.0 * a_ij = a_ij exactly. This step is
  compiled (numba); without numba, or where a level's matrix is not in canonical form
  (sorted, unique column indices: the Galerkin products R A P are not) or C's pattern
  is not inside A's nonzeros, the level takes scipy's product, as pyamg (without the
  copy of C);
- C is released before R A P.

The result (every level's A, P, R and splitting, the smoothers, the coarse solver) is
identical to pyamg's; ``tests/test_amg_setup.py`` compares the two bit by bit. A level
whose matrix is not float64 CSR with int32 indices, or whose strength graph repeats an
entry, is built by pyamg's own ``_extend_hierarchy``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp
from pyamg import amg_core
from pyamg.classical import classical as _classical
from pyamg.multilevel import MultilevelSolver
from pyamg.relaxation.smoothing import change_smoothers
from scipy.sparse import _sparsetools as _st  # as pyamg.util.utils imports it

try:  # optional (sphlab[fast])
    from numba import njit
except ImportError:  # pragma: no cover - exercised without numba
    njit = None


def _canonical(M: Any) -> bool:
    """Whether every row's column indices are strictly increasing: scipy's test of the
    canonical CSR format (sorted, no duplicates), the one its entry-wise product makes."""
    return bool(_st.csr_has_canonical_format(M.shape[0], M.indptr, M.indices))


def strength(A: sp.csr_array, theta: float) -> sp.csr_array:
    """``pyamg.strength.classical_strength_of_connection(A, theta)`` for a CSR matrix
    (norm ``abs``), with |S| and its row scaling computed in place."""
    if theta < 0 or theta > 1:
        raise ValueError("expected theta in [0,1]")
    n = A.shape[0]
    Sp = np.empty_like(A.indptr)
    Sj = np.empty_like(A.indices)
    Sx = np.empty_like(A.data)
    amg_core.classical_strength_of_connection_abs(n, theta, A.indptr, A.indices, A.data,
                                                  Sp, Sj, Sx)
    S = sp.csr_array((Sx, Sj, Sp), shape=[n, n])
    del Sp, Sj, Sx
    np.abs(S.data, out=S.data)
    # scale_rows_by_largest_entry, in place (csr_scale_rows: Ax[jj] *= v[i])
    largest = np.zeros((n,), dtype=S.dtype)
    amg_core.maximum_row_value(n, largest, S.indptr, S.indices, S.data)
    nz = largest != 0
    largest[nz] = 1.0 / largest[nz]
    del nz
    _st.csr_scale_rows(n, n, S.indptr, S.indices, S.data, largest)
    S.eliminate_zeros()
    return S


def rs_splitting(S: sp.csr_array, second_pass: bool) -> np.ndarray | None:
    """``pyamg.classical.split.RS(S, second_pass)``: the graph of S without its diagonal,
    and its transpose, as index arrays (no values, no COO). pyamg's COO round trip sorts
    the columns of a row where S's are not sorted; so is the graph here. None where the
    graph has a repeated entry (pyamg would sum it: the caller takes pyamg's path)."""
    n = S.shape[0]
    rows = np.repeat(np.arange(n, dtype=S.indices.dtype), np.diff(S.indptr))
    off = S.indices != rows
    counts = np.bincount(rows[off], minlength=n)
    del rows
    Gj = S.indices[off]
    del off
    Gp = np.zeros(n + 1, dtype=S.indptr.dtype)
    np.cumsum(counts, out=Gp[1:])
    del counts
    # 1-byte values: scipy's sort and transpose (csr_tocsc, as S.T.tocsr() computes it)
    G = sp.csr_array((np.ones(Gj.size, dtype=np.int8), Gj, Gp), shape=(n, n))
    if not _canonical(G):
        G.sort_indices()
        if not _canonical(G):
            return None
        Gj, Gp = G.indices, G.indptr
    T = G.T.tocsr()
    del G
    Tp, Tj = T.indptr, T.indices
    del T
    splitting = np.empty(n, dtype=Gp.dtype)
    influence = np.zeros((n,), dtype=Gp.dtype)
    amg_core.rs_cf_splitting(n, Gp, Gj, Tp, Tj, influence, splitting)
    del Tp, Tj, influence
    if second_pass:
        amg_core.rs_cf_splitting_pass2(n, Gp, Gj, splitting)
    return splitting


if njit is not None:
    @njit(cache=True, nogil=True)
    def _inside(a_ptr, a_idx, a_val, c_ptr, c_idx):
        """Whether A is finite and every entry of C's pattern a nonzero of A (rows of both
        sorted); then 1.0 * A on C's pattern is scipy's C.multiply(A), C all ones."""
        for k in range(a_val.shape[0]):
            if not np.isfinite(a_val[k]):
                return False
        n = c_ptr.shape[0] - 1
        for i in range(n):
            k = a_ptr[i]
            end = a_ptr[i + 1]
            for jj in range(c_ptr[i], c_ptr[i + 1]):
                j = c_idx[jj]
                while k < end and a_idx[k] < j:
                    k += 1
                if k == end or a_idx[k] != j or a_val[k] == 0.0:
                    return False
                k += 1
        return True

    @njit(cache=True, nogil=True)
    def _take_values(a_ptr, a_idx, a_val, c_ptr, c_idx, c_val):
        """c_val = A's value at each entry of C's pattern (checked by _inside)."""
        n = c_ptr.shape[0] - 1
        for i in range(n):
            k = a_ptr[i]
            for jj in range(c_ptr[i], c_ptr[i + 1]):
                j = c_idx[jj]
                while a_idx[k] < j:
                    k += 1
                c_val[jj] = 1.0 * a_val[k]
                k += 1


def classical_interpolation(A: sp.csr_array, C: sp.csr_array,
                            splitting: np.ndarray) -> sp.csr_array:
    """``pyamg.classical.interpolate.classical_interpolation(A, C, splitting)`` (theta
    None, modified), overwriting C (which the caller gives up)."""
    n = A.shape[0]
    nc = np.sum(splitting)
    amg_core.remove_strong_FF_connections(n, C.indptr, C.indices, C.data, splitting)
    C.eliminate_zeros()
    if njit is not None and _canonical(A) and _canonical(C) \
            and _inside(A.indptr, A.indices, A.data, C.indptr, C.indices):
        # A's pattern and C's sorted: scipy's C.multiply(A) with C all ones is A on C's
        # pattern (a nonzero of A times 1.0, each)
        _take_values(A.indptr, A.indices, A.data, C.indptr, C.indices, C.data)
    else:
        C.data[:] = 1.0
        C = C.multiply(A)
    P_indptr = np.empty_like(A.indptr)
    amg_core.rs_classical_interpolation_pass1(n, C.indptr, C.indices, splitting, P_indptr)
    nnz = P_indptr[-1]
    P_indices = np.empty(nnz, dtype=P_indptr.dtype)
    P_data = np.empty(nnz, dtype=A.dtype)
    amg_core.rs_classical_interpolation_pass2(n, A.indptr, A.indices, A.data, C.indptr,
                                              C.indices, C.data, splitting, P_indptr,
                                              P_indices, P_data, True)
    return sp.csr_array((P_data, P_indices, P_indptr), shape=[n, nc])


def _extend(levels: list, theta: float, second_pass: bool) -> bool:
    """pyamg.classical.classical._extend_hierarchy (classical strength, RS, classical
    interpolation, keep=False), leanly; True at the bottom."""
    A = levels[-1].A

    def pyamg_level():
        return _classical._extend_hierarchy(
            levels, ("classical", {"theta": theta}), ("RS", {"second_pass": second_pass}),
            "classical", False)

    if not (A.format == "csr" and A.indptr.dtype == np.int32
            and A.indices.dtype == np.int32 and A.dtype == np.float64):
        return pyamg_level()
    C = strength(A, theta)
    splitting = rs_splitting(C, second_pass)
    if splitting is None:
        del C
        return pyamg_level()
    num_fpts = np.sum(splitting)
    if num_fpts == len(splitting) or num_fpts == 0:
        return True
    P = classical_interpolation(A, C, splitting)
    del C
    R = P.T.tocsr()
    levels[-1].splitting = splitting.astype(bool)
    levels[-1].P = P
    levels[-1].R = R
    levels.append(MultilevelSolver.Level())
    levels[-1].A = R @ A @ P
    return False


def ruge_stuben_solver(A: sp.csr_matrix, *, theta: float, second_pass: bool,
                       presmoother: Any, postsmoother: Any, max_coarse: int,
                       coarse_solver: Any, max_levels: int = 30) -> MultilevelSolver:
    """``pyamg.ruge_stuben_solver(A, strength=("classical", {"theta": theta}),
    CF=("RS", {"second_pass": second_pass}), presmoother=..., postsmoother=...,
    max_coarse=..., coarse_solver=...)``, the same hierarchy with less memory."""
    if not (sp.issparse(A) and A.format == "csr") or A.dtype != np.float64 \
            or A.shape[0] != A.shape[1]:
        return _classical.ruge_stuben_solver(
            A, strength=("classical", {"theta": theta}),
            CF=("RS", {"second_pass": second_pass}), presmoother=presmoother,
            postsmoother=postsmoother, max_levels=max_levels, max_coarse=max_coarse,
            coarse_solver=coarse_solver)
    levels = [MultilevelSolver.Level()]
    levels[-1].A = A
    while len(levels) < max_levels and levels[-1].A.shape[0] > max_coarse:
        if _extend(levels, theta, second_pass):
            break
    ml = MultilevelSolver(levels, coarse_solver=coarse_solver)
    change_smoothers(ml, presmoother, postsmoother)
    return ml

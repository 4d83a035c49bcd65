"""Compiled neighbour search of the pair list (optional: numba, ``pip install 'sphlab[fast]'``).

A cell list over the fluid particles and their images emits the undirected candidate
pairs of :class:`sphlab.neighbours.PairList` already sorted (fluid-fluid pairs (a, b),
a < b < n, by a then b; then the fluid-image pairs, b >= n, by a then b) and the CSR
pattern of every pair sum directly (rows sorted, no duplicates, with the pair -> slot
maps), instead of a k-d tree search, a sort of its pairs and a COO -> CSR conversion.

The pairs are those of ``cKDTree.query_pairs(r)`` (distance at most r, the squared
distance compared as ``dx*dx + dy*dy <= r*r``) and the pattern is the same CSR
matrix; only the order of the pairs of one particle differs from the k-d tree's, so
the sums over a particle's pairs agree with the k-d tree path to round-off
(tests/test_cell_list.py).

Every loop over particles is a count pass and a fill pass into offsets from a prefix
sum, so the output does not depend on how the loops are split among threads
(``prange``; the thread count is numba's, :func:`sphlab.threads.set_threads`).
"""

from __future__ import annotations

import numpy as np

try:  # pragma: no cover - depends on the environment
    import numba
    from numba import njit, prange
except ImportError:  # pragma: no cover
    numba = None


def available() -> bool:
    """Whether numba is installed (the compiled search can run)."""
    return numba is not None


if numba is not None:
    _jit = njit(cache=True, nogil=True)
    _pjit = njit(cache=True, nogil=True, parallel=True)

    @_jit
    def _bin(xs, ys, cell):
        """Counting sort of the points into square cells of side ``cell``: (cell of each
        point, start of each cell in ``order``, points by cell, in index order within a
        cell, grid origin and shape)."""
        m = xs.shape[0]
        x0 = xs.min()
        y0 = ys.min()
        nx = int((xs.max() - x0) / cell) + 1
        ny = int((ys.max() - y0) / cell) + 1
        cid = np.empty(m, np.int64)
        counts = np.zeros(nx * ny + 1, np.int64)
        for p in range(m):
            cx = min(int((xs[p] - x0) / cell), nx - 1)
            cy = min(int((ys[p] - y0) / cell), ny - 1)
            c = cy * nx + cx
            cid[p] = c
            counts[c + 1] += 1
        for c in range(nx * ny):
            counts[c + 1] += counts[c]
        fill = counts[:-1].copy()
        order = np.empty(m, np.int64)
        for p in range(m):
            c = cid[p]
            order[fill[c]] = p
            fill[c] += 1
        return cid, counts, order, nx, ny

    @_jit
    def _scan(a, xa, ya, cx, cy, nx, ny, start, order, sx, sy, r2, n, buf, fill):
        """Partners b > a of point a within r2 in the 3 x 3 cells around (cx, cy):
        returns (count, count of fluid partners b < n); with ``fill`` they go into
        ``buf`` (room for every point of the cells) in the cells' order. Branch-free: a
        row of three cells is one contiguous run of the cell-sorted coordinates."""
        k = 0
        kf = 0
        x_lo = max(cx - 1, 0)
        x_hi = min(cx + 1, nx - 1)
        for yy in range(max(cy - 1, 0), min(cy + 2, ny)):
            for e in range(start[yy * nx + x_lo], start[yy * nx + x_hi + 1]):
                dx = xa - sx[e]
                dy = ya - sy[e]
                b = order[e]
                hit = (dx * dx + dy * dy <= r2) & (b > a)
                if fill:
                    buf[k] = b
                k += hit
                kf += hit & (b < n)
        return k, kf

    @_jit
    def _find(indices, lo, hi, j):
        """Position of column j in the sorted indices[lo:hi] (binary search)."""
        while lo < hi:
            mid = (lo + hi) // 2
            if indices[mid] < j:
                lo = mid + 1
            else:
                hi = mid
        return lo

    @_jit
    def _room(cx, cy, nx, ny, start):
        """Points in the 3 x 3 cells around (cx, cy)."""
        x_lo = max(cx - 1, 0)
        x_hi = min(cx + 1, nx - 1)
        m = 0
        for yy in range(max(cy - 1, 0), min(cy + 2, ny)):
            m += start[yy * nx + x_hi + 1] - start[yy * nx + x_lo]
        return m

    @_pjit
    def _pairs(xs, ys, n, r2, cid, start, order, nx, ny, chunk):
        """The candidate pairs (a < n, b > a, |x_a - x_b|^2 <= r2): a count pass and a
        fill pass over fixed chunks of particles, each particle's partners in
        ascending order."""
        sx = xs[order]
        sy = ys[order]
        n_ff = np.zeros(n + 1, np.int64)
        n_all = np.zeros(n + 1, np.int64)
        n_chunks = (n + chunk - 1) // chunk
        dummy = np.empty(0, np.int64)
        for q in prange(n_chunks):
            for a in range(q * chunk, min((q + 1) * chunk, n)):
                c = cid[a]
                k, kf = _scan(a, xs[a], ys[a], c % nx, c // nx, nx, ny, start, order,
                              sx, sy, r2, n, dummy, False)
                n_ff[a + 1] = kf
                n_all[a + 1] = k
        for a in range(n):
            n_ff[a + 1] += n_ff[a]
            n_all[a + 1] += n_all[a]
        F = n_ff[n]
        P = n_all[n]
        A = np.empty(P, np.int64)
        B = np.empty(P, np.int64)
        for q in prange(n_chunks):
            buf = np.empty(64, np.int64)
            for a in range(q * chunk, min((q + 1) * chunk, n)):
                c = cid[a]
                cx = c % nx
                cy = c // nx
                room = _room(cx, cy, nx, ny, start)
                if room > buf.shape[0]:
                    buf = np.empty(2 * room, np.int64)
                k, kf = _scan(a, xs[a], ys[a], cx, cy, nx, ny, start, order, sx, sy,
                              r2, n, buf, True)
                for e in range(1, k):  # insertion sort (a dozen or two partners)
                    v = buf[e]
                    j = e
                    while j > 0 and buf[j - 1] > v:
                        buf[j] = buf[j - 1]
                        j -= 1
                    buf[j] = v
                f0 = n_ff[a]
                i0 = F + (n_all[a] - n_ff[a])
                for e in range(kf):  # ascending: the fluid partners first
                    A[f0 + e] = a
                    B[f0 + e] = buf[e]
                for e in range(k - kf):
                    A[i0 + e] = a
                    B[i0 + e] = buf[kf + e]
        return A, B, F

    @_pjit
    def _pattern(a, b, src_b, n_ff, n):
        """CSR pattern (rows sorted, unique) of an (n, n) matrix with entries (a, b) and
        (b, a) of the fluid-fluid pairs, the diagonal, and (a, src b) of the image pairs
        whose source is not a; with each pair's slots (``nnz``: none).

        With the fluid-fluid pairs sorted by a then b, row i is already sorted without
        its image entries: the a's of the pairs whose b is i (ascending), i, the b's of
        the pairs whose a is i (ascending). Only the rows with image entries (particles
        near a side) are sorted, their duplicates removed and their slots looked up."""
        P = a.shape[0]
        lower = np.zeros(n, np.int64)
        upper = np.zeros(n, np.int64)
        extra = np.zeros(n, np.int64)
        for k in range(n_ff):
            lower[b[k]] += 1
            upper[a[k]] += 1
        for k in range(n_ff, P):
            if src_b[k] != a[k]:
                extra[a[k]] += 1
        raw = np.empty(n + 1, np.int64)  # row starts before duplicates are removed
        ff0 = np.empty(n + 1, np.int64)  # first fluid-fluid pair of each a
        raw[0] = 0
        ff0[0] = 0
        for i in range(n):
            raw[i + 1] = raw[i] + lower[i] + 1 + upper[i] + extra[i]
            ff0[i + 1] = ff0[i] + upper[i]
        cols = np.empty(raw[n], np.int32)
        pos_a = np.empty(P, np.int64)  # raw position of each pair's (a, .) entry
        pos_b = np.empty(n_ff, np.int64)  # raw position of (b, a)
        fill = raw[:-1].copy()
        for k in range(n_ff):  # the lower parts, in pair order (ascending a)
            j = b[k]
            cols[fill[j]] = a[k]
            pos_b[k] = fill[j]
            fill[j] += 1
        for i in prange(n):  # the diagonal and the upper part
            d = raw[i] + lower[i]
            cols[d] = i
            for k in range(ff0[i], ff0[i + 1]):
                e = d + 1 + k - ff0[i]
                cols[e] = b[k]
                pos_a[k] = e
            fill[i] = d + 1 + upper[i]
        for k in range(n_ff, P):  # image entries appended to their rows
            if src_b[k] != a[k]:
                i = a[k]
                cols[fill[i]] = src_b[k]
                fill[i] += 1
        length = np.empty(n, np.int64)
        for i in prange(n):
            if extra[i] == 0:
                length[i] = raw[i + 1] - raw[i]
                continue
            r0 = raw[i]
            for e in range(r0 + 1, raw[i + 1]):  # insertion sort (a few dozen entries)
                v = cols[e]
                q = e
                while q > r0 and cols[q - 1] > v:
                    cols[q] = cols[q - 1]
                    q -= 1
                cols[q] = v
            m = 0
            for e in range(r0, raw[i + 1]):  # duplicates (image sources) removed
                if m == 0 or cols[e] != cols[r0 + m - 1]:
                    cols[r0 + m] = cols[e]
                    m += 1
            length[i] = m
        indptr = np.empty(n + 1, np.int64)
        indptr[0] = 0
        for i in range(n):
            indptr[i + 1] = indptr[i] + length[i]
        nnz = indptr[n]
        indices = np.empty(nnz, np.int32)
        slot_diag = np.empty(n, np.int64)
        for i in prange(n):
            for e in range(length[i]):
                indices[indptr[i] + e] = cols[raw[i] + e]
            if extra[i] == 0:
                slot_diag[i] = indptr[i] + lower[i]
            else:
                slot_diag[i] = _find(indices, indptr[i], indptr[i + 1], i)
        slot_a = np.empty(P, np.int64)
        slot_b = np.empty(n_ff, np.int64)
        for k in prange(P):
            i = a[k]
            if k < n_ff:
                if extra[i] == 0:
                    slot_a[k] = indptr[i] + pos_a[k] - raw[i]
                    continue
                j = b[k]
            else:
                j = src_b[k]
                if j == i:
                    slot_a[k] = nnz
                    continue
            slot_a[k] = _find(indices, indptr[i], indptr[i + 1], j)
        for k in prange(n_ff):
            i = b[k]
            if extra[i] == 0:
                slot_b[k] = indptr[i] + pos_b[k] - raw[i]
            else:
                slot_b[k] = _find(indices, indptr[i], indptr[i + 1], a[k])
        return indptr.astype(np.int32), indices, slot_a, slot_b, slot_diag


    @_pjit
    def _gather(a, b, n_ff, n, slot_b):
        """Each particle's pairs, for the per-particle sums (sphlab.pairloops *_g):
        [ff0[i], ff0[i+1]) the fluid-fluid pairs with a = i, [fi0[i], fi0[i+1]) the image
        pairs with a = i, bk[bptr[i]:bptr[i+1]] the fluid-fluid pairs with b = i in pair
        order (the transposed order; tpos its inverse, aT and slot_bT a and slot_b in
        that order). ``a`` sorted (the cell list's order)."""
        P = a.shape[0]
        n_a = np.zeros(n, np.int64)
        n_i = np.zeros(n, np.int64)
        n_b = np.zeros(n, np.int64)
        for k in range(n_ff):
            n_a[a[k]] += 1
            n_b[b[k]] += 1
        for k in range(n_ff, P):
            n_i[a[k]] += 1
        ff0 = np.empty(n + 1, np.int64)
        fi0 = np.empty(n + 1, np.int64)
        bptr = np.empty(n + 1, np.int64)
        ff0[0] = 0
        fi0[0] = n_ff
        bptr[0] = 0
        for i in range(n):
            ff0[i + 1] = ff0[i] + n_a[i]
            fi0[i + 1] = fi0[i] + n_i[i]
            bptr[i + 1] = bptr[i] + n_b[i]
        fill = bptr[:-1].copy()
        bk = np.empty(n_ff, np.int64)
        tpos = np.empty(n_ff, np.int64)
        for k in range(n_ff):
            e = fill[b[k]]
            bk[e] = k
            tpos[k] = e
            fill[b[k]] += 1
        aT = np.empty(n_ff, np.int64)
        slot_bT = np.empty(n_ff, np.int64)
        for e in prange(n_ff):
            aT[e] = a[bk[e]]
            slot_bT[e] = slot_b[bk[e]]
        return ff0, fi0, bptr, bk, tpos, aT, slot_bT

    @_jit
    def _pairs_serial(xs, ys, n, r2, cid, start, order, nx, ny, chunk):
        """:func:`_pairs` in one pass (one thread): each particle's partners appended as
        they are found (the same pairs in the same order)."""
        sx = xs[order]
        sy = ys[order]
        cap = 8 * n + 64
        Af = np.empty(cap, np.int64)
        Bf = np.empty(cap, np.int64)
        Ai = np.empty(cap // 4 + 64, np.int64)
        Bi = np.empty(cap // 4 + 64, np.int64)
        F = 0
        G = 0
        buf = np.empty(64, np.int64)
        for a in range(n):
            c = cid[a]
            cx = c % nx
            cy = c // nx
            room = _room(cx, cy, nx, ny, start)
            if room > buf.shape[0]:
                buf = np.empty(2 * room, np.int64)
            k, kf = _scan(a, xs[a], ys[a], cx, cy, nx, ny, start, order, sx, sy, r2, n,
                          buf, True)
            for e in range(1, k):
                v = buf[e]
                j = e
                while j > 0 and buf[j - 1] > v:
                    buf[j] = buf[j - 1]
                    j -= 1
                buf[j] = v
            if F + kf > Af.shape[0]:
                m = 2 * (F + kf)
                Af2 = np.empty(m, np.int64)
                Bf2 = np.empty(m, np.int64)
                Af2[:F] = Af[:F]
                Bf2[:F] = Bf[:F]
                Af = Af2
                Bf = Bf2
            if G + k - kf > Ai.shape[0]:
                m = 2 * (G + k - kf)
                Ai2 = np.empty(m, np.int64)
                Bi2 = np.empty(m, np.int64)
                Ai2[:G] = Ai[:G]
                Bi2[:G] = Bi[:G]
                Ai = Ai2
                Bi = Bi2
            for e in range(kf):
                Af[F + e] = a
                Bf[F + e] = buf[e]
            for e in range(k - kf):
                Ai[G + e] = a
                Bi[G + e] = buf[kf + e]
            F += kf
            G += k - kf
        A = np.empty(F + G, np.int64)
        B = np.empty(F + G, np.int64)
        A[:F] = Af[:F]
        B[:F] = Bf[:F]
        A[F:] = Ai[:G]
        B[F:] = Bi[:G]
        return A, B, F

    # the same functions compiled without threads, for one thread (they compile in a
    # third of the time: a first run compiles only what it uses)
    _pattern_serial = _jit(_pattern.py_func)


def _serial() -> bool:
    from . import pairloops

    return pairloops.threads() < 2


def search(x: np.ndarray, n: int, r: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Candidate pairs of the points x (the n fluid particles first, then the images)
    within distance r (at most r, as ``cKDTree.query_pairs``): (a, b, n_ff), fluid-fluid
    pairs (a < b < n) first, sorted by a then b, then the fluid-image pairs sorted by
    a then b. Image-image pairs are left out."""
    xs = np.ascontiguousarray(x[:, 0], dtype=float)
    ys = np.ascontiguousarray(x[:, 1], dtype=float)
    if not (np.isfinite(xs).all() and np.isfinite(ys).all()):  # as cKDTree
        raise ValueError("data must be finite, check for nan or inf values")
    if n == 0:
        e = np.empty(0, np.intp)
        return e, e.copy(), 0
    # cells a little wider than r: two points within r are in the same or adjacent
    # cells whatever the rounding of (x - x0) / cell; wider still if the points are so
    # spread out that the grid would have more cells than about 4 per point
    cell = float(r) * (1.0 + 1e-9)
    span = max(float(np.ptp(xs)), float(np.ptp(ys)), cell)
    cell = max(cell, span / max(np.sqrt(4.0 * len(xs)), 1.0))
    cid, start, order, nx, ny = _bin(xs, ys, cell)
    pairs = _pairs_serial if _serial() else _pairs
    a, b, n_ff = pairs(xs, ys, n, float(r) * float(r), cid, start, order, nx, ny, 1024)
    return a.astype(np.intp, copy=False), b.astype(np.intp, copy=False), int(n_ff)


def pattern(a: np.ndarray, b: np.ndarray, src_b: np.ndarray, n_ff: int, n: int):
    """(indptr int32, indices int32, slot_a, slot_b, slot_diag) of the pair list's CSR
    pattern (see :meth:`sphlab.neighbours.PairList._build_pattern`); ``a`` must be
    sorted (the cell list's order)."""
    return (_pattern_serial if _serial() else _pattern)(a, b, src_b, int(n_ff), int(n))


def gather_index(a: np.ndarray, b: np.ndarray, n_ff: int, n: int, slot_b: np.ndarray):
    """(ff0, fi0, bptr, bk, tpos, aT, slot_bT): each particle's pairs for the parallel
    per-particle sums (see ``_gather``); ``a`` sorted (the cell list's order)."""
    return _gather(a, b, int(n_ff), int(n), slot_b)

"""Neighbour pairs and image particles (wall ghosts and periodic copies).

Every sum of the method runs over directed pairs (i, j): i a fluid particle, j a fluid
particle or an image. An image is a copy of a fluid particle ``src``: mirrored across a
wall (a ghost) or shifted by the period. Its pressure, mass, density and viscosity are
those of its source; its velocity is ``a * v[src] + b`` (component-wise), which encodes
the prescribed wall velocity (no-slip), the antisymmetric mirror, free slip or a periodic
copy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from . import allocator, cell_list, pairloops
from .interfaces import Kernel, Side

SIDES = ("left", "right", "bottom", "top")
#: (axis, sign of outward normal) per side
_SIDE_AXIS = {"left": (0, -1), "right": (0, 1), "bottom": (1, -1), "top": (1, 1)}
WALL_KINDS = ("no_slip", "free_slip", "periodic", "open")
#: tangential velocity of a no-slip ghost: the wall's (the chapter) or 2 v_wall - v_j
GHOST_VELOCITIES = ("wall", "mirror")
#: normal velocity of a no-slip ghost: -v_n (antisymmetric: the wall carries no flux) or
#: the wall's (0, the chapter's literal choice: the wall then lets half the flux through)
GHOST_NORMALS = ("antisymmetric", "wall")
#: candidate searches of the pair list (PairList ``search``)
SEARCHES = ("auto", "kdtree", "cell_list")


@dataclass
class Images:
    """Fluid particles followed by their images: positions, source index, velocity map."""

    x: np.ndarray  # (N+G, 2)
    src: np.ndarray  # (N+G,) int, identity on the fluid part
    a: np.ndarray  # (N+G, 2) velocity factor
    b: np.ndarray  # (N+G, 2) velocity offset
    n_fluid: int
    #: position map x_image = sign * x[src] + shift (component-wise), (N+G, 2) each;
    #: None for a cloud built by hand (then only the fluid part can be moved)
    sign: np.ndarray | None = None
    shift: np.ndarray | None = None

    @property
    def n_images(self) -> int:
        return len(self.src) - self.n_fluid

    def positions(self, x: np.ndarray) -> np.ndarray:
        """Positions of every point (N+G, 2) when the fluid particles are at x (N, 2):
        the images follow their sources (a mirror or a shift is an isometry)."""
        if self.n_images == 0:
            return np.asarray(x, dtype=float)
        if self.sign is None or self.shift is None:
            raise ValueError("these images have no position map (sign/shift)")
        return self.sign * x[self.src] + self.shift

    def velocity(self, v: np.ndarray, dv_body: np.ndarray | None = None) -> np.ndarray:
        """Velocity of every point given the fluid velocity v (N, 2).

        With ``dv_body`` (= dt g, when the walls carry the hydrostatic pressure) the images
        get the mirror of v - dv_body plus dv_body: the body force's share of v* is
        uniform across the wall, because the hydrostatic image pressure already imposes
        dp/dn = rho g . n (imaging it antisymmetrically as well would ask the PPE for the
        wall's hydrostatic pressure jump twice)."""
        v_all = self.a * v[self.src] + self.b
        if dv_body is not None and self.n_images:
            v_all[self.n_fluid:] += (1.0 - self.a[self.n_fluid:]) * dv_body
        return v_all

    def scalar(self, q: np.ndarray) -> np.ndarray:
        """A scalar copied from the source (pressure, mass, density, viscosity)."""
        return q[self.src]


def make_images(
    x: np.ndarray,
    bounds: tuple[float, float, float, float],
    sides: dict[str, Side],
    r_c: float,
    tangential: str = "mirror",
    normal: str = "antisymmetric",
) -> Images:
    """Images of the fluid particles within ``r_c`` of each side of the box.

    Walls mirror (x' = 2 x_wall - x); periodic pairs of sides shift by the period.
    Corners are handled by imaging the x-images again across the y-sides.
    A no-slip ghost's tangential velocity is 2 v_wall - v_j (``tangential="mirror"``, the
    default of the ghost plugins) or the wall's (``wall``, the chapter); its normal velocity is -v_n
    (``normal="antisymmetric"``: no flux through the wall) or 0 (``wall``: the chapter's
    literal ghost, through which half of a normal flux passes). Free-slip ghosts mirror
    the normal velocity and keep the tangential one.
    """
    if tangential not in GHOST_VELOCITIES:
        raise ValueError(f"tangential ghost velocity {tangential!r}; accepted: "
                         f"{', '.join(GHOST_VELOCITIES)}")
    if normal not in GHOST_NORMALS:
        raise ValueError(f"normal ghost velocity {normal!r}; accepted: "
                         f"{', '.join(GHOST_NORMALS)}")
    n = len(x)
    X = [x]
    src = [np.arange(n)]
    A = [np.ones((n, 2))]
    B = [np.zeros((n, 2))]
    SG = [np.ones((n, 2))]
    SH = [np.zeros((n, 2))]
    lo = (bounds[0], bounds[2])
    hi = (bounds[1], bounds[3])
    for axis, (s_lo, s_hi) in enumerate((("left", "right"), ("bottom", "top"))):
        xa = np.concatenate(X)
        sa = np.concatenate(src)
        aa = np.concatenate(A)
        ba = np.concatenate(B)
        ga = np.concatenate(SG)
        ha = np.concatenate(SH)
        period = hi[axis] - lo[axis]
        for side_name, wall, sign in ((s_lo, lo[axis], -1), (s_hi, hi[axis], 1)):
            side = sides[side_name]
            if side.kind == "open":  # no wall: nothing beyond it (a free surface)
                continue
            d = sign * (wall - xa[:, axis])  # distance inside the wall (>=0 in the box)
            sel = np.flatnonzero(d < r_c)
            if side.kind == "periodic":
                sel = np.flatnonzero(d < r_c)
                xi = xa[sel].copy()
                xi[:, axis] -= sign * period
                X.append(xi)
                src.append(sa[sel])
                A.append(aa[sel])
                B.append(ba[sel])
                hi_ = ha[sel].copy()
                hi_[:, axis] -= sign * period
                SG.append(ga[sel])
                SH.append(hi_)
                continue
            xi = xa[sel].copy()
            xi[:, axis] = 2.0 * wall - xi[:, axis]
            t_axis = 1 - axis
            a_new = np.zeros((len(sel), 2))
            b_new = np.zeros((len(sel), 2))
            if side.kind == "no_slip":
                if tangential == "wall":
                    b_new[:, t_axis] = side.velocity
                else:
                    a_new[:, t_axis] = -1.0
                    b_new[:, t_axis] = 2.0 * side.velocity
                if normal == "antisymmetric":
                    a_new[:, axis] = -1.0
            elif side.kind == "free_slip":
                a_new[:, t_axis] = 1.0
                a_new[:, axis] = -1.0
            else:
                raise ValueError(f"side {side_name}: kind {side.kind!r}; accepted: "
                                 f"{', '.join(WALL_KINDS)}")
            # compose with the transform of the point being imaged (corner images)
            X.append(xi)
            src.append(sa[sel])
            A.append(a_new * aa[sel])
            B.append(a_new * ba[sel] + b_new)
            # position map: x' = 2 wall - (g x_src + s) on this axis
            g_new = ga[sel].copy()
            h_new = ha[sel].copy()
            g_new[:, axis] = -g_new[:, axis]
            h_new[:, axis] = 2.0 * wall - h_new[:, axis]
            SG.append(g_new)
            SH.append(h_new)
    return Images(x=np.concatenate(X), src=np.concatenate(src).astype(np.intp),
                  a=np.concatenate(A), b=np.concatenate(B), n_fluid=n,
                  sign=np.concatenate(SG), shift=np.concatenate(SH))


@dataclass
class Pairs:
    """Directed neighbour pairs (i fluid, j fluid or image) with kernel geometry.

    r_ij = x_i - x_j (N_pairs, 2), r = |r_ij|, W = W(r), grad_W = grad_i W_ij,
    F = (r_ij . grad_W) / r^2 = W'(r)/r (the Taylor-Laplacian factor, <= 0).
    """

    i: np.ndarray
    j: np.ndarray
    r_ij: np.ndarray
    r: np.ndarray
    W: np.ndarray
    grad_W: np.ndarray
    F: np.ndarray
    h: float
    images: Images
    kernel: Kernel
    #: two fluids with ``numerics.interface_density: segment``: the density of each pair
    #: (sphlab.interface_density); None: the Laplacians use rho_i and rho_j
    rho_pair: np.ndarray | None = None

    @property
    def n_fluid(self) -> int:
        return self.images.n_fluid

    @property
    def src(self) -> np.ndarray:
        return self.images.src

    def sum_i(self, values: np.ndarray) -> np.ndarray:
        """Sum a per-pair quantity over j for each fluid particle i."""
        n = self.n_fluid
        if values.ndim == 1:
            return np.bincount(self.i, weights=values, minlength=n)
        return np.stack([np.bincount(self.i, weights=values[:, c], minlength=n)
                         for c in range(values.shape[1])], axis=1)


def find_pairs(images: Images, r_c: float) -> tuple[np.ndarray, np.ndarray]:
    """Directed pairs within r_c: fluid-fluid in both directions, fluid-image once."""
    n = images.n_fluid
    tree = cKDTree(images.x)
    ab = tree.query_pairs(r_c, output_type="ndarray")
    a, b = ab[:, 0], ab[:, 1]
    lo = np.minimum(a, b)
    hi = np.maximum(a, b)
    ff = hi < n
    fi = (lo < n) & ~ff
    i = np.concatenate([lo[ff], hi[ff], lo[fi]])
    j = np.concatenate([hi[ff], lo[ff], hi[fi]])
    order = np.argsort(i, kind="stable")
    return i[order].astype(np.intp), j[order].astype(np.intp)


def build_pairs(images: Images, kernel: Kernel, h: float) -> Pairs:
    """Neighbour pairs of ``images`` with the kernel evaluated on them."""
    r_c = kernel.radius(h)
    i, j = find_pairs(images, r_c)
    r_ij = images.x[i] - images.x[j]
    r = np.sqrt(np.einsum("ij,ij->i", r_ij, r_ij))
    dW = kernel.dW_dr(r, h)
    with np.errstate(invalid="ignore", divide="ignore"):
        F = np.where(r > 0, dW / np.where(r > 0, r, 1.0), 0.0)
    grad_W = r_ij * F[:, None]
    return Pairs(i=i, j=j, r_ij=r_ij, r=r, W=kernel.W(r, h), grad_W=grad_W, F=F, h=h,
                 images=images, kernel=kernel)


# --------------------------------------------------------------------------- pair list
#: an empty array: "not given" for the compiled loops' optional arrays
_EMPTY = np.empty(0)


class PairView:
    """Directed pairs (i, j) over one block of a :class:`PairList`, with the attribute
    names of :class:`Pairs` (what a Laplacian plugin's ``pair_coefficients`` reads).

    ``reverse`` views the fluid-fluid block from the other end (i = b, j = a):
    r, W and F are symmetric; r_ij and grad_W change sign. ``block`` restricts the view
    to a slice of the pairs (of the fluid-fluid ones when ``reverse``).
    """

    def __init__(self, plist: PairList, reverse: bool = False,
                 block: slice | None = None) -> None:
        self._pl = plist
        self._reverse = reverse
        k = plist.n_ff if reverse else plist.n_pairs
        s = slice(0, k) if block is None else slice(*block.indices(k))
        self._block = s
        self.i = plist.b[s] if reverse else plist.a[s]
        self.j = plist.a[s] if reverse else plist.b[s]
        self.W = plist.W[s]
        self.F = plist.F[s]
        self.h = plist.h
        self.kernel = plist.kernel
        self.images = plist.images
        self.rho_pair = None if plist.rho_pair is None else plist.rho_pair[s]

    @property
    def n_fluid(self) -> int:
        return self._pl.n_fluid

    @property
    def r(self) -> np.ndarray:
        """|r_ij| over the block: the pair list's when it has it, else computed here by
        the same operations (a block's worth of memory, not the whole list's)."""
        stored = self._pl._derived.get("r")
        if stored is not None:
            return stored[self._block]
        dx, dy = self._pl.r_ab_block(self._block)
        return np.sqrt(dx * dx + dy * dy)

    @property
    def src(self) -> np.ndarray:
        return self._pl.images.src

    @property
    def r_ij(self) -> np.ndarray:
        s = -1.0 if self._reverse else 1.0
        return s * np.column_stack(self._pl.r_ab_block(self._block))

    @property
    def grad_W(self) -> np.ndarray:
        return self.r_ij * self.F[:, None]


class PairList:
    """Verlet list of undirected neighbour pairs with a skin, and the fixed sparsity
    pattern of every pair sum built from it.

    A pair (a, b) has a fluid particle a and a point b that is a fluid particle (a < b,
    the first ``n_ff`` pairs: fluid-fluid, both ends receive) or an image (only a
    receives). Candidates are searched within ``r_c + skin`` (images too, out to
    r_c + skin from the sides) and reused while every particle stays within skin/2 of its
    position at the search: a pair closer than r_c now was closer than r_c + skin then.
    Each :meth:`update` recomputes the geometry of the candidates at the new positions
    and masks the pairs beyond r_c (W = F = 0 there), so the sums are those of the pairs
    within r_c exactly (adding zeros is exact). ``skin = 0`` searches at every update.

    Per-step arrays over the candidates: dx, dy (r_ab = x_a - x_b), r2, r, W, F
    (= W'(r)/r), gx, gy (grad_a W_ab), ``inside`` (r < r_c). The compiled serial path
    stores dx, dy, inside, W and F only (on a ``compact`` list inside, W and F); the
    rest is computed from them and the positions when first read after an update (the
    same bits: the same operations).

    **Backends.** ``backend="numba"`` runs the geometry (built-in kernels) and the
    operators of ``sphlab.operators`` as compiled loops, one pass over the pairs each
    (:mod:`sphlab.pairloops`), into the same buffers; ``numpy`` as below.

    **Blocks.** Above ``block_pairs`` candidates the per-step pair loops run block by
    block into buffers kept from one step to the next (:meth:`blockwise`): each
    pair-sized temporary of numpy would otherwise be a fresh ``mmap`` of ~100 MB at
    10^6 particles, faulted in page by page at every step (the allocator maps every
    block above 32 MB afresh). Elementwise arithmetic does not depend on the blocking,
    so the results are the same to the bit (test).
    """

    #: candidates per block of the per-step pair loops: 256 KiB of float64 temporaries,
    #: which stay in a core's L2 cache (2^15 against 2^16 / 2^18 / 2^20 at 10^6
    #: particles: 2.67 / 2.71 / 3.02 / 3.43 s a step; at 14k no difference)
    block_pairs: int = 2**15
    #: scratch buffers for :meth:`blockwise` (operators use slots 0, 1, 2)
    n_scratch: int = 3
    #: from this many candidate pairs on the list is ``compact``: the cell list's pair
    #: indices (a, b, src_b) and PPE slots are stored as 4-byte integers, and the PPE
    #: matrix is handed out without its zero entries (:meth:`pruned_matrix`). Below,
    #: 8-byte indices (numpy's gathers would convert 4-byte ones at every call) and the
    #: full pattern (compacting it costs more than the products save on small lists).
    #: The results are the same either way, to the bit
    compact_pairs: int = 2**21
    #: whether a compact list also leaves dx and dy out (0.18 GiB at 10^6 particles; the
    #: loops then read the positions instead, 40-70 % slower each at 10^6)
    compact_geometry: bool = True
    #: the compiled loops sum per particle in parallel (``gather``) from this many
    #: threads on; below, pair by pair (serially, faster on one thread: no transposed
    #: copies); both give the same sums to the bit
    parallel_threads: int = 2

    def __init__(self, bounds: tuple[float, float, float, float], sides: dict[str, Side],
                 kernel: Kernel, h: float, skin: float = 0.0,
                 boundary=None, backend: str = "numpy", search: str = "auto") -> None:
        if skin < 0:
            raise ValueError(f"skin must be >= 0, got {skin}")
        allocator.release_large_blocks()  # freed pair-sized arrays go back (10^6 particles)
        #: the density of each candidate pair across a fluid interface, set by the step
        #: (``numerics.interface_density: segment``), None otherwise
        self.rho_pair: np.ndarray | None = None
        #: ``numpy`` or ``numba`` (sphlab.pairloops): how the per-step pair loops run
        self.backend = pairloops.resolve(backend)
        #: how candidates are searched: ``cell_list`` (compiled, sphlab.cell_list: the
        #: pairs come sorted and the CSR pattern directly) or ``kdtree`` (cKDTree, then
        #: numpy/scipy sorting and a COO -> CSR conversion); ``auto``: the cell list
        #: with the numba backend. Same pairs and pattern, the pairs of a particle in
        #: another order: equal to round-off (tests/test_cell_list.py)
        if search not in SEARCHES:
            raise ValueError(f"search {search!r}; accepted: {', '.join(SEARCHES)}")
        if search == "cell_list" and not cell_list.available():
            raise ValueError("search 'cell_list' needs numba (pip install 'sphlab[fast]')")
        if search == "auto":
            search = "cell_list" if self.backend == "numba" else "kdtree"
        self.search = search
        self._kernel_code = pairloops.kernel_code(kernel)
        # the normalisation a compiled form takes (the built-ins' sigma(h))
        self._kernel_sigma = (float(kernel._sigma(h)) if self._kernel_code >= 0 else 0.0)
        self.bounds = bounds
        self.sides = sides
        self.kernel = kernel
        self.h = float(h)
        self.r_c = float(kernel.radius(h))
        self.skin = float(skin)
        #: the wall treatment (a :class:`sphlab.interfaces.Boundary`; None: the mirror
        #: images of make_images' defaults, those of ``mirror_ghosts``)
        self.boundary = boundary
        self.n_builds = 0
        #: whether the last search made the list compact (``compact_pairs``)
        self.compact = False
        self.x_build: np.ndarray | None = None
        self._constants: dict[int, np.ndarray] = {}  # see set_constants
        self._cache: dict[tuple, np.ndarray] = {}
        self._buffers: dict | None = None  # see buffer
        self._S_a = self._S_b = None  # see S_a, S_b
        #: each particle's pairs (cell-list search, built when the sums first run in
        #: parallel after a search; sphlab.cell_list.gather_index), None: not built
        self.gather_index: tuple | None = None
        self._parallel = False  # see gather

    #: attributes of one search, and of one update (released before the next search)
    _PER_BUILD = ("a", "b", "src_b", "_S_a", "_S_b", "indptr", "indices", "slot_a", "slot_b",
                  "slot_diag", "sign", "shift", "_dir", "_buffers", "gather_index")
    _PER_STEP = ("x_all", "inside", "W", "F", "_derived")

    # ------------------------------------------------------------- search
    @property
    def n_pairs(self) -> int:
        return len(self.a)

    @property
    def n_fluid(self) -> int:
        return self.images.n_fluid

    def unwrap(self, x: np.ndarray) -> np.ndarray:
        """x with each particle that a periodic side wrapped since the last search moved
        back by the period: the positions the search's pairs and images are consistent
        with (without it every wrap is a displacement of a whole period, and a fast flow
        in a periodic box searches again at nearly every step). The other particles are
        unchanged to the bit; returns ``x`` itself when none wrapped."""
        if self.x_build is None or len(x) != len(self.x_build):
            return x
        x0, x1, y0, y1 = self.bounds
        out = None
        for axis, side, period in ((0, "left", x1 - x0), (1, "bottom", y1 - y0)):
            if self.sides[side].kind != "periodic":
                continue
            jump = np.rint((x[:, axis] - self.x_build[:, axis]) / period)
            k = np.flatnonzero(jump)
            if k.size:
                if out is None:
                    out = np.array(x, dtype=float)
                out[k, axis] -= jump[k] * period
        return x if out is None else out

    def needs_rebuild(self, x: np.ndarray) -> bool:
        """Whether some particle moved skin/2 or more since the last search."""
        if self.x_build is None or len(x) != len(self.x_build):
            return True
        if self.skin == 0.0:
            return True
        d = x - self.x_build
        return bool(4.0 * np.max(np.einsum("ij,ij->i", d, d), initial=0.0) >= self.skin**2)

    def rebuild(self, x: np.ndarray) -> None:
        """Search the candidate pairs at x and build the fixed patterns."""
        x = np.asarray(x, dtype=float)
        n = len(x)
        r_s = self.r_c + self.skin
        # free the previous list and geometry first (peak memory at 10^6 particles)
        for k in self._PER_BUILD + self._PER_STEP:
            setattr(self, k, None)
        self._cache = {}  # pair arrays of constants belong to the previous candidates
        if self.boundary is None:
            images = make_images(x, self.bounds, self.sides, r_s)
        else:
            images = self.boundary.images(x, self.bounds, self.sides, r_s)
        self.images = images
        if self.search == "cell_list":  # compiled: pairs sorted, pattern direct
            a, b, self.n_ff = cell_list.search(images.x, n, r_s)
            self.a, self.b = a, b
            self.src_b = images.src[b].astype(np.intp)
            (self.indptr, self.indices, self.slot_a, self.slot_b,
             self.slot_diag) = cell_list.pattern(a, b, self.src_b, self.n_ff, n)
            self.n_nz = len(self.indices)
            self.compact = (len(a) >= self.compact_pairs
                            and max(len(images.x), self.n_nz + 1) < 2**31)
            if self.compact:
                # 4-byte pair indices and slots (12 bytes a pair less: 0.13 GiB at 10^6
                # particles); the compiled loops read either kind alike
                for k in ("a", "b", "src_b", "slot_a", "slot_b"):
                    setattr(self, k, getattr(self, k).astype(np.int32))
                del a, b
        else:
            self._search_kdtree(images, n, r_s)
            self._build_pattern(n)
            self.compact = False
        self.sign = images.sign[n:]
        self.shift = images.shift[n:]
        self.x_build = x.copy()
        self.n_builds += 1

    def _search_kdtree(self, images: Images, n: int, r_s: float) -> None:
        """The candidate pairs by a k-d tree (the ``kdtree`` search): fluid-fluid pairs
        stably sorted by a, then the fluid-image pairs in the tree's order."""
        ab = cKDTree(images.x).query_pairs(r_s, output_type="ndarray")
        lo, hi = ab[:, 0], ab[:, 1]  # query_pairs gives i < j
        ff = hi < n
        fi = (lo < n) & ~ff
        # intp indices: numpy gathers with int32 indices convert them to intp first
        a = np.concatenate([lo[ff], lo[fi]]).astype(np.intp)
        b = np.concatenate([hi[ff], hi[fi]]).astype(np.intp)
        self.n_ff = n_ff = int(np.count_nonzero(ff))
        del ab, lo, hi, ff, fi
        # fluid-fluid pairs ordered by a (memory locality of the gathers)
        order = np.argsort(a[:n_ff], kind="stable")
        a[:n_ff] = a[:n_ff][order]
        b[:n_ff] = b[:n_ff][order]
        del order
        self.a, self.b = a, b
        self.src_b = images.src[b].astype(np.intp)

    def _build_pattern(self, n: int) -> None:
        """CSR pattern of an (n, n) matrix with an entry per pair end and the diagonal:
        (a, src b) for every pair whose b is not a's own image, (b, a) for the fluid-fluid
        pairs. ``slot_a`` / ``slot_b`` give each pair's data index (n_nz = none)."""
        a, b, src_b, n_ff = self.a, self.b, self.src_b, self.n_ff
        diag = np.arange(n, dtype=np.int32)
        # image entries (a, src b): already present for mirror images (the source is
        # nearer to a than its mirror); periodic copies may add new ones (looked up
        # below, added when missing)
        img = np.arange(n_ff, len(a))
        img = img[src_b[img] != a[img]]
        keys_img = a[img].astype(np.int64) * n + src_b[img]
        rows_img = np.unique(a[img])  # the rows to look in (particles near a side)
        # a purely periodic copy (shifted, not mirrored) of src b near a, in a box whose
        # period exceeds 2 (r_c + skin) along the shift, has its source farther than
        # r_c + skin from a inside the box: its entry is certainly missing, so add it to
        # the first pass (the others are looked up as before; a second pass, with its
        # COO -> CSR conversion and sort, is then only for what this leaves out)
        extra = np.empty(0, dtype=np.int64)
        im = self.images
        if im.sign is not None and im.shift is not None and len(img):
            sign_b, shift_b = im.sign[b[img]], im.shift[b[img]]
            far = (shift_b == 0) | (np.abs(shift_b) > 2.0 * (self.r_c + self.skin))
            periodic = np.all(sign_b == 1, axis=1) & np.any(shift_b != 0, axis=1)
            extra = np.unique(keys_img[periodic & np.all(far, axis=1)])
        id_type = np.int32 if 2 * n_ff + n + len(img) < 2**31 else np.int64
        for _ in range(2):
            # the unique entries: fluid-fluid both ways, the diagonal, missing images
            rows = np.concatenate([a[:n_ff], b[:n_ff], diag, extra // n]).astype(np.int32)
            cols = np.concatenate([b[:n_ff], a[:n_ff], diag, extra % n]).astype(np.int32)
            ids = np.arange(len(rows), dtype=id_type)
            M = sp.coo_matrix((ids, (rows, cols)), shape=(n, n)).tocsr()
            del rows, cols, ids
            M.sort_indices()
            # keys (row * n + column) of the rows holding image entries, in CSR order
            starts, ends = M.indptr[rows_img], M.indptr[rows_img + 1]
            lens = ends - starts
            where = np.repeat(starts - np.cumsum(lens) + lens, lens) + np.arange(lens.sum())
            keys = np.repeat(rows_img.astype(np.int64), lens) * n + M.indices[where]
            pos = np.minimum(np.searchsorted(keys, keys_img), max(len(keys) - 1, 0))
            found = keys[pos] == keys_img if len(keys) else np.zeros(len(img), bool)
            pos = where[pos] if len(keys) else pos
            if found.all():
                break
            extra = np.concatenate([extra, np.unique(keys_img[~found])])
        slot_of = np.empty(len(M.data), dtype=np.int64)
        slot_of[M.data] = np.arange(len(M.data))
        nnz = M.nnz
        self.n_nz = nnz
        self.indptr = M.indptr.astype(np.int32)
        self.indices = M.indices.astype(np.int32)
        slot_a = np.full(len(a), nnz, dtype=np.int64)
        slot_a[:n_ff] = slot_of[:n_ff]
        slot_a[img] = pos
        self.slot_a = slot_a
        self.slot_b = slot_of[n_ff:2 * n_ff]
        self.slot_diag = slot_of[2 * n_ff:2 * n_ff + n]

    # ------------------------------------------------------------- geometry
    def update(self, x: np.ndarray) -> bool:
        """Geometry of the candidate pairs at positions x (searching again when the
        particles moved too far); returns whether it searched."""
        x_box = x
        x = self.unwrap(np.asarray(x, dtype=float))
        rebuilt = self.needs_rebuild(x)
        if rebuilt:  # the search takes the positions in the box
            self.rebuild(x_box)
            x = np.asarray(x_box, dtype=float)
        n = len(x)
        xs = np.ascontiguousarray(x[:, 0])
        ys = np.ascontiguousarray(x[:, 1])
        if self.images.n_images:
            src = self.images.src[n:]
            xs = np.concatenate([xs, self.sign[:, 0] * xs[src] + self.shift[:, 0]])
            ys = np.concatenate([ys, self.sign[:, 1] * ys[src] + self.shift[:, 1]])
        self.x_all = (xs, ys)
        blocks = self.blocks()
        if self.backend == "numba" and self._kernel_code >= 0:  # one compiled pass
            self._parallel = self._use_parallel()
            if not self._parallel:  # dx, dy (not on a compact list), inside, W and F
                lean = self.compact and self.compact_geometry
                dx, dy = ((_EMPTY, _EMPTY) if lean
                          else self._geometry_buffers(("dx", "dy")))
                self.inside, self.W, self.F = self._geometry_buffers(self._STORED_COMPACT)
                pairloops.geometry_lean(xs, ys, self.a, self.b, self.r_c**2, self.h,
                                        self._kernel_code, self._kernel_sigma, dx, dy,
                                        self.inside, self.W, self.F)
                self._derived = {} if lean else {"dx": dx, "dy": dy}
                return rebuilt
            # pairs in parallel (the same), with the transposed copies
            values = self._geometry_buffers()
            pairloops.geometry_p(xs, ys, self.a, self.b, self.r_c**2, self.h,
                                 self._kernel_code, self._kernel_sigma, *values,
                                 self.gather_index[4], *self._transposed_buffers())
        elif len(blocks) == 1:
            values = self._geometry(xs, ys, blocks[0])
        else:  # into the buffers of this search, block by block
            values = self._geometry_buffers()
            for s in blocks:
                for buf, v in zip(values, self._geometry(xs, ys, s), strict=True):
                    buf[s] = v
        for k, v in zip(self._GEOMETRY, values, strict=True):
            if k not in self._DERIVED:
                setattr(self, k, v)
        self._derived = {k: v for k, v in zip(self._GEOMETRY, values, strict=True)
                         if k in self._DERIVED}
        if not (self.backend == "numba" and self._kernel_code >= 0):
            self._parallel = self._use_parallel()
        if self._parallel and not (self.backend == "numba" and self._kernel_code >= 0):
            bk = self.gather_index[3]
            for buf, k in zip(self._transposed_buffers(), self._TRANSPOSED, strict=True):
                np.take(getattr(self, k), bk, out=buf)
        return rebuilt

    _GEOMETRY = ("dx", "dy", "r2", "inside", "r", "W", "F", "gx", "gy")
    #: the geometry the compiled serial path stores (33 bytes a pair instead of 65:
    #: 0.36 GiB less at 10^6 particles); its loops recompute r^2 and grad W from it by
    #: the same operations
    _STORED = ("dx", "dy", "inside", "W", "F")
    #: what it stores on a ``compact`` list with ``compact_geometry`` (17 bytes a pair:
    #: 0.18 GiB less again): the loops take r_ab from the positions (``r_ab_args``)
    _STORED_COMPACT = ("inside", "W", "F")
    #: the geometry that is derived from the rest, by the operations of the geometry
    #: pass (the same bits), when it is not stored: on first use after an update
    _DERIVED = {"dx": lambda g, s: g._from_positions(0, s),
                "dy": lambda g, s: g._from_positions(1, s),
                "r2": lambda g, s: g.dx[s] * g.dx[s] + g.dy[s] * g.dy[s],
                "r": lambda g, s: np.sqrt(g.r2[s]),
                "gx": lambda g, s: g.dx[s] * g.F[s],
                "gy": lambda g, s: g.dy[s] * g.F[s]}

    def _from_positions(self, axis: int, s: slice) -> np.ndarray:
        """Component ``axis`` of r_ab = x_a - x_b over the pairs s, from the positions of
        every point (as the geometry pass computes it)."""
        q = self.x_all[axis]
        return np.take(q, self.a[s]) - np.take(q, self.b[s])

    def r_ab_block(self, s: slice) -> tuple[np.ndarray, np.ndarray]:
        """(dx, dy) over the pairs s: the stored arrays' slices, or from the positions
        (a block's worth of memory, not the whole list's)."""
        dx, dy = self._derived.get("dx"), self._derived.get("dy")
        if dx is not None and dy is not None:
            return dx[s], dy[s]
        return self._from_positions(0, s), self._from_positions(1, s)

    def r_ab_args(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(dx, dy, xs, ys) for the compiled loops (``pairloops._r_ab``): the stored
        dx and dy with empty positions, or, on a compact list, empty dx and dy with the
        positions of every point."""
        dx, dy = self._derived.get("dx"), self._derived.get("dy")
        if dx is not None and dy is not None:
            return dx, dy, _EMPTY, _EMPTY
        return _EMPTY, _EMPTY, self.x_all[0], self.x_all[1]

    def _derived_value(self, key: str) -> np.ndarray:
        """dx, dy, r2, r, gx or gy of the last update: stored, or computed now into a
        buffer kept until the next search (and kept for this update)."""
        value = self._derived.get(key)
        if value is None:
            value = self.buffer(("derived", key))
            expr = self._DERIVED[key]
            for s in self.blocks():
                value[s] = expr(self, s)
            self._derived[key] = value
        return value

    dx = property(lambda self: self._derived_value("dx"),
                  doc="x component of r_ab = x_a - x_b of each candidate pair (length)")
    dy = property(lambda self: self._derived_value("dy"),
                  doc="y component of r_ab (length)")
    r2 = property(lambda self: self._derived_value("r2"),
                  doc="|r_ab|^2 of each candidate pair (length^2)")
    r = property(lambda self: self._derived_value("r"),
                 doc="|r_ab| of each candidate pair (length)")
    gx = property(lambda self: self._derived_value("gx"),
                  doc="x component of grad_a W_ab = F r_ab (1/length^3)")
    gy = property(lambda self: self._derived_value("gy"),
                  doc="y component of grad_a W_ab = F r_ab (1/length^3)")

    def _use_parallel(self) -> bool:
        """Whether this update's sums run per particle in parallel: the cell list's
        pairs and at least ``parallel_threads`` threads (the gather index is built on
        first use after a search)."""
        if self.search != "cell_list" or pairloops.threads() < self.parallel_threads:
            return False
        if self.gather_index is None:
            self.gather_index = cell_list.gather_index(self.a, self.b, self.n_ff,
                                                       self.n_fluid, self.slot_b)
        return True
    #: per-pair values the per-particle sums read at the b end of the fluid-fluid
    #: pairs, copied into the transposed order (``gather_index``) at every update
    _TRANSPOSED = ("gx", "gy", "F", "r2", "W")

    def _transposed_buffers(self) -> tuple[np.ndarray, ...]:
        return tuple(self.buffer(("T", k))[:self.n_ff] for k in self._TRANSPOSED)

    @property
    def gather(self) -> tuple | None:
        """(ff0, fi0, bptr, aT, gxT, gyT, FT, r2T, WT): what the per-particle sums of
        sphlab.pairloops (``*_g``) read, when the compiled loops run on more than one
        thread (decided at the last update) on the cell list's pairs; None otherwise
        (the serial loops: the same sums, in the same order, to the bit)."""
        gi = self.gather_index
        if gi is None or not self._parallel:
            return None
        return (gi[0], gi[1], gi[2], gi[5], *self._transposed_buffers())

    def _geometry_buffers(self, keys: tuple[str, ...] | None = None
                          ) -> tuple[np.ndarray, ...]:
        """The arrays of ``keys`` (default ``_GEOMETRY``), kept until the next search."""
        return tuple(self.buffer(k, bool if k == "inside" else float)
                     for k in (self._GEOMETRY if keys is None else keys))

    def _geometry(self, xs: np.ndarray, ys: np.ndarray, s: slice) -> tuple:
        """The arrays of ``_GEOMETRY`` over the candidates ``s``."""
        a, b = self.a[s], self.b[s]
        dx = np.take(xs, a) - np.take(xs, b)
        dy = np.take(ys, a) - np.take(ys, b)
        r2 = dx * dx + dy * dy
        inside = r2 < self.r_c**2
        r = np.sqrt(r2)
        W, dW = self.kernel.W_and_dW_dr(r, self.h)
        F = np.divide(dW, r, out=np.zeros_like(r), where=r > 0)
        F *= inside
        W = np.asarray(W, dtype=float)
        W *= inside
        return dx, dy, r2, inside, r, W, F, dx * F, dy * F

    # ------------------------------------------------------------- blocks
    def blocks(self, stop: int | None = None) -> list[slice]:
        """The candidates [0, stop) (all of them by default) in blocks of
        ``block_pairs``."""
        P = self.n_pairs if stop is None else stop
        step = max(int(self.block_pairs), 1)
        return [slice(k, min(k + step, P)) for k in range(0, P, step)] or [slice(0, 0)]

    def buffer(self, key, dtype=float) -> np.ndarray:
        """A pair-sized array kept until the next search (contents undefined)."""
        if self._buffers is None:
            self._buffers = {}
        buf = self._buffers.get(key)
        if buf is None:
            buf = self._buffers[key] = np.empty(self.n_pairs, dtype=dtype)
        return buf

    def release_scratch(self) -> None:
        """Free the scratch buffers of :meth:`blockwise` (allocated again when next
        used): for a pair-sized buffer that is needed once a step, such as the PPE
        coefficients, while the solve needs the memory more."""
        if self._buffers:
            for key in [k for k in self._buffers if isinstance(k, tuple)
                        and k[0] == "scratch"]:
                del self._buffers[key]

    def blockwise(self, slot: int, expr, stop: int | None = None) -> np.ndarray:
        """``expr(s)`` over the candidates [0, stop), a float per pair.

        With one block this is ``expr`` of all of them (a new array); with several, each
        block's values go into scratch buffer ``slot`` (< ``n_scratch``), which the next
        ``blockwise`` into the same slot overwrites: use the result before that.
        """
        blocks = self.blocks(stop)
        if len(blocks) == 1:
            return np.asarray(expr(blocks[0]), dtype=float)
        if not 0 <= slot < self.n_scratch:
            raise ValueError(f"scratch slot {slot}; accepted: 0 to {self.n_scratch - 1}")
        out = self.buffer(("scratch", slot))[:blocks[-1].stop]
        for s in blocks:
            out[s] = expr(s)
        return out

    def counts(self) -> tuple[int, int]:
        """(directed pairs within r_c, images) as :class:`Pairs` would count them."""
        n_in_ff = int(np.count_nonzero(self.inside[:self.n_ff]))
        n_in_fi = int(np.count_nonzero(self.inside[self.n_ff:]))
        return 2 * n_in_ff + n_in_fi, self.images.n_images

    # ------------------------------------------------------------- sums over pairs
    @property
    def S_a(self) -> sp.csr_matrix:
        """Incidence matrix of the a ends, (n, P): (S_a q)_i = sum of q over the pairs
        with a = i (built on first use after a search: the compiled loops need none)."""
        if self._S_a is None:
            P = self.n_pairs
            self._S_a = sp.csr_matrix((np.ones(P), (self.a, np.arange(P))),
                                      shape=(self.n_fluid, P))
        return self._S_a

    @property
    def S_b(self) -> sp.csr_matrix:
        """Incidence matrix of the b ends of the fluid-fluid pairs, (n, n_ff)."""
        if self._S_b is None:
            n_ff = self.n_ff
            self._S_b = sp.csr_matrix((np.ones(n_ff), (self.b[:n_ff], np.arange(n_ff))),
                                      shape=(self.n_fluid, n_ff))
        return self._S_b

    def sum_sym(self, q: np.ndarray) -> np.ndarray:
        """Per fluid particle: sum of q over the pairs it is an end of (both ends get +q)."""
        return self.S_a @ q + self.S_b @ q[:self.n_ff]

    def sum_anti(self, q: np.ndarray) -> np.ndarray:
        """Per fluid particle: a gets +q, b gets -q."""
        return self.S_a @ q - self.S_b @ q[:self.n_ff]

    def scatter(self, q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray:
        """Per fluid particle: a gets q_a, b gets q_b (length n_ff)."""
        return self.S_a @ q_a + self.S_b @ q_b[:self.n_ff]

    def at_b(self, q: np.ndarray) -> np.ndarray:
        """A per-particle scalar at the b end (images carry their source's value)."""
        return self.cached("b", lambda: np.take(q, self.src_b), q)

    def at_a(self, q: np.ndarray) -> np.ndarray:
        """A per-particle scalar at the a end."""
        return self.cached("a", lambda: np.take(q, self.a), q)

    def at_a_ff(self, q: np.ndarray) -> np.ndarray:
        """A per-particle scalar at the a end of the fluid-fluid pairs."""
        return self.cached("a_ff", lambda: np.take(q, self.a[:self.n_ff]), q)

    # ------------------------------------------------------------- constants
    def set_constants(self, *arrays: np.ndarray) -> None:
        """Declare per-particle arrays that never change (masses, densities, viscosities,
        volumes, by identity): what is gathered or computed from them over the pairs is
        kept until the next search (read-only) instead of being redone every step."""
        self._constants = {id(q): q for q in arrays}
        self._cache = {}

    def is_constant(self, q: np.ndarray) -> bool:
        return self._constants.get(id(q)) is q

    def cached(self, key: str, make, *depends: np.ndarray) -> np.ndarray:
        """``make()``, kept until the next search when every array it ``depends`` on is
        a declared constant (computed afresh otherwise)."""
        if not depends or not all(self.is_constant(q) for q in depends):
            return make()
        k = (key, *(id(q) for q in depends))
        value = self._cache.get(k)
        if value is None:
            value = np.asarray(make())
            value.setflags(write=False)
            self._cache[k] = value
        return value

    # ------------------------------------------------------------- views
    def matrix(self, data: np.ndarray) -> sp.csr_matrix:
        """The (n, n) CSR matrix of the pattern with these data (no copy)."""
        n = self.n_fluid
        return sp.csr_matrix((data, self.indices, self.indptr), shape=(n, n), copy=False)

    def pruned_matrix(self, data: np.ndarray) -> sp.csr_matrix:
        """The (n, n) CSR matrix of the pattern with these data (``n_nz`` long, or one
        more: the entry that takes what is dropped), without its zero entries (the
        candidates beyond r_c, about a quarter of them with a skin of 0.3 h): what
        ``eliminate_zeros`` gives, in arrays of the kept size. A product with it equals
        one with the full pattern to the bit (the zeros add nothing), and an AMG
        hierarchy is built from it without a copy. On the compiled path ``data`` (an
        array that owns its memory) is compacted in place and shrunk, so no second copy
        of the values exists at any time (0.2 GiB at 10^6 particles)."""
        n = self.n_fluid
        if self.backend == "numba" and data.flags.owndata:
            kept = int(np.count_nonzero(data[:self.n_nz]))
            ptr = np.empty(n + 1, dtype=self.indptr.dtype)
            idx = np.empty(kept, dtype=self.indices.dtype)
            pairloops.compact_csr(self.indptr, self.indices, data, ptr, idx)
            data.resize(kept, refcheck=False)  # realloc: the tail's pages go back
            return sp.csr_matrix((data, idx, ptr), shape=(n, n), copy=False)
        data = data[:self.n_nz]
        keep = data != 0.0
        kept = np.zeros(len(data) + 1, dtype=np.int64)
        np.cumsum(keep, out=kept[1:])
        ptr = kept[self.indptr].astype(self.indptr.dtype)
        return sp.csr_matrix((data[keep], self.indices[keep], ptr), shape=(n, n),
                             copy=False)

    def directed(self) -> Pairs:
        """The directed :class:`Pairs` within r_c (fluid-fluid both ways, fluid-image
        once), sorted by i, the form :func:`build_pairs` returns."""
        i, j, sel, rev = self._directed_index()
        keep = np.flatnonzero(np.take(self.inside, sel))
        i, j, sel = np.take(i, keep), np.take(j, keep), np.take(sel, keep)
        sgn = 1.0 - 2.0 * np.take(rev, keep)
        r_ij = np.empty((len(sel), 2))
        r_ij[:, 0] = np.take(self.dx, sel) * sgn
        r_ij[:, 1] = np.take(self.dy, sel) * sgn
        F = np.take(self.F, sel)
        grad_W = np.empty_like(r_ij)
        grad_W[:, 0] = np.take(self.gx, sel) * sgn
        grad_W[:, 1] = np.take(self.gy, sel) * sgn
        return Pairs(i=i, j=j, r_ij=r_ij, r=np.take(self.r, sel), W=np.take(self.W, sel),
                     grad_W=grad_W, F=F, h=self.h, images=self._images_at(),
                     kernel=self.kernel)

    def _directed_index(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The directed candidates sorted by i, built once per search when first asked
        for: (i, j, index of the undirected pair, whether it is the reverse end)."""
        if getattr(self, "_dir", None) is None:
            n_ff, P = self.n_ff, self.n_pairs
            a, b = self.a, self.b
            i = np.concatenate([a[:n_ff], b[:n_ff], a[n_ff:]])
            order = np.argsort(i, kind="stable")
            j = np.concatenate([b[:n_ff], a[:n_ff], b[n_ff:]])[order]
            sel = np.concatenate([np.arange(n_ff), np.arange(n_ff), np.arange(n_ff, P)])
            rev = np.zeros(len(i))
            rev[n_ff:2 * n_ff] = 1.0
            self._dir = (i[order], j, sel[order], rev[order])
        return self._dir

    def _images_at(self) -> Images:
        """The images with their positions at the last update."""
        im = self.images
        return Images(x=np.column_stack(self.x_all), src=im.src, a=im.a, b=im.b,
                      n_fluid=im.n_fluid, sign=im.sign, shift=im.shift)

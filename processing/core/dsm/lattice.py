"""The correction lattice with a checked bound (method.md §9).

For a fixed pair the correction is a smooth function of the cell position and the
height, so it is computed exactly (cells.exact_corrections) at the nodes of a
regular 3D lattice over the raster's extent (fractional cell indices i, j) and its
height range, and interpolated per cell (bilinear across, cubic along the height:
see :class:`Lattice`).  The lattice is used only with
a bound that was checked against exact correction:

1. Refinement per axis: the error of interpolating at the midpoints between nodes
   along one axis (the other two at nodes) is measured for i, j and h in the boxes
   that are not exact anyway (2.); an axis whose error exceeds half the requested
   accuracy has its intervals halved, until no axis does or the node budget is
   spent.  (With the ray-traced model the height levels are those of the
   corrector's table: see :class:`Lattice`.)
2. Boxes: every box (the cell of the lattice between 8 nodes) is checked at its
   centre, where the interpolation of a smooth function errs most.  A box is
   *exact* (its cells are corrected one by one) when a node is missing (a node not
   seen by both photos), when its centre check fails, or when a kink of a radial
   distortion table (piecewise linear Δr(r): the correction has a kink along the
   circle r = table radius in each photo) may cross its stencil: the range of image
   radii of the stencil's nodes, widened by 5 % and 0.01 mm, holds a table radius.
   The stencil need not be centred on the box: of the 3 × 3 placements of a cubic
   stencil that hold the box as one of their intervals, each box takes the most
   centred one that no kink crosses (one-sided next to a kink), so only the boxes a
   kink actually runs through, or nearly, are exact.
3. The block runner checks a sample of real cells of every block against exact
   correction (blocks.py), and corrects a block exactly when one fails.
4. Only where the raster has cells (given its height summary, heights.py): a box
   column of ~30 × 30 cells holds terrain spanning a few of the height intervals.
   A box is *occupied* when a cell may land in it (its interval of s meets the
   column's heights, shifted: :func:`_occupied`); the others are exact (a cell
   that lands there anyway is corrected by itself: only slower), their nodes are
   not corrected unless an occupied box's stencil needs them (:func:`_settle`),
   and the checks of 1. and 2. and the refinement's decisions concern the
   occupied boxes only.  An occupied box gets the stencil, the node values and
   the centre check the full lattice of the same nodes gives it (_settle).

Errors are measured in metres: the largest of |Δd_east|, |Δd_north|, |Δd_up|,
|Δdh| and the horizontal shift |Δdi|, |Δdj| times the cell size.
"""
import math

import numpy as np

from . import cells, kernels
from . import kinks as kink_model
from ..physics import refraction

__all__ = ["Lattice", "build_lattice", "difference_m", "IMAGE_FIELDS"]

#: the node values after cells.FIELDS: image coordinates (mm) of the straight
#: back-projection into the left and right photo
IMAGE_FIELDS = ("x1", "y1", "x2", "y2")

#: at most this many nodes (each holds len(cells.FIELDS) float64 values)
MAX_NODES = 1_500_000
#: the lattice must be this much sparser than the raster to pay
CELLS_PER_NODE = 8
#: refine across while more than this fraction of the boxes with all their nodes
#: are exact because a distortion kink may cross them
KINK_FRACTION = 0.1
#: ... but only up to this many nodes (the band of exact boxes along a kink narrows
#: with the boxes, the nodes grow with their square)
KINK_NODES = 1_000_000
#: what a cell of a kinked box costs more through the linearized lattice (kinks.py)
#: than a plainly interpolated one, in exact corrections (measured on the bench:
#: 0.75 µs against 0.1 µs a cell, an exact correction ~1.9 µs a cell in a block)
LINEARIZED_CELL_COST = 0.35
#: at most this many points per axis check
AXIS_CHECK_POINTS = 40000


def difference_m(a, b, metres_per_cell):
    """Per point, the largest difference (m) between two sets of cells.FIELDS values
    (len(FIELDS), N); NaN compares as infinitely different."""
    mi, mj = metres_per_cell
    d = np.abs(a - b)
    d[0] *= mi
    d[1] *= mj
    d = d[:6].max(axis=0)
    return np.where(np.isfinite(d), d, np.inf)


def _lagrange(t, m):
    """Weights (m, N) of m-point Lagrange interpolation on unit-spaced nodes 0..m−1
    at positions t (N,)."""
    w = np.ones((m, t.size))
    for a in range(m):
        for b in range(m):
            if a != b:
                w[a] *= (t - b) / (a - b)
    return w


class Lattice:
    """Nodes ``i_nodes``, ``j_nodes``, ``h_nodes`` (regular), node values
    (len(FIELDS) + len(IMAGE_FIELDS), nz, ny, nx) (NaN where a node could not be
    corrected), and
    ``exact_box`` (nz−1, ny−1, nx−1): boxes whose cells are corrected exactly.

    Interpolation: Lagrange through the ``orders`` = (i, j, h) nodes nearest the
    point along each axis (cubic across; along h cubic too unless ``h_order`` says
    otherwise).  Cubic, not linear: the correction bends over the model (its
    second derivative is ~1e-9 /m), and linear interpolation would need nodes every
    ~450 m to follow it to 0.1 mm, cubic every few km.  The height dependence
    follows the atmosphere's density (exponential, scale ~8 km).  With the
    ray-traced model the corrector's own table is linear in the ground height
    between its levels (every 100 m): the lattice then puts its levels there and
    interpolates linearly along h (h_order 2), since a cubic across the table's
    kinks would miss them."""

    ORDER = 4

    def __init__(self, i_nodes, j_nodes, h_nodes, values, h_order=ORDER, shift=None):
        self.i_nodes, self.j_nodes, self.h_nodes = i_nodes, j_nodes, h_nodes
        self.values = values
        #: the vertical axis is s = h + shift(i, j) (m), shift given at the node columns
        #: (ny, nx) and interpolated across like the values; None: s = h
        self.shift = shift
        self.orders = tuple(min(o, n.size) for o, n in
                            ((self.ORDER, i_nodes), (self.ORDER, j_nodes),
                             (int(h_order), h_nodes)))
        shape = (h_nodes.size - 1, j_nodes.size - 1, i_nodes.size - 1)
        self.exact_box = np.zeros(shape, bool)
        #: per box, the offsets (i, j) of its Lagrange stencil (int8 arrays like
        #: exact_box), None: centred; chosen so that no kink crosses the stencil
        self.off = None
        self.checked_m = 0.0          # largest difference found at checked points
        #: boxes (as exact_box) whose every interpolated image point lies surely
        #: inside both formats (set by build_lattice; None: none known)
        self.inside_box = None
        self.n_checks = 0
        #: boxes (as exact_box) where a cell of the raster may land (build_lattice
        #: with a height summary); None: not known (all may be)
        self.occupied = None
        #: exact corrections made to build the lattice (nodes and checks)
        self.n_corrections = 0
        #: a lower bound of max_shift_cells (cells) known otherwise (build_lattice:
        #: the coarse pass's, when the lattice corrects only some of its nodes)
        self.shift_floor_cells = 0.0
        #: the linearized lattice of the exact boxes a distortion kink crosses
        #: (kinks.KinkModel; None: none)
        self.kinks = None

    @property
    def n_nodes(self):
        return self.i_nodes.size * self.j_nodes.size * self.h_nodes.size

    def max_shift_cells(self):
        """Largest |di|, |dj| at the nodes (cells), and at least ``shift_floor_cells``;
        0 when no node was corrected."""
        s = np.abs(self.values[:2])
        s = s[np.isfinite(s)]
        return max(float(s.max()) if s.size else 0.0, self.shift_floor_cells)

    @staticmethod
    def _locate(x, nodes):
        n = nodes.size - 1
        t = (np.asarray(x, float) - nodes[0]) * (n / (nodes[-1] - nodes[0]))
        k = np.clip(np.floor(t).astype(np.intp), 0, n - 1)
        return k, t - k, t

    @staticmethod
    def stencil_start(k, order, n_nodes, offset=None):
        """First node of the Lagrange stencil of the boxes k (of n_nodes − 1): the box
        is the stencil's interval ``offset`` (default: the middle one)."""
        off = (order - 1) // 2 if offset is None else offset
        return np.clip(np.asarray(k) - off, 0, n_nodes - order)

    def _axis(self, x, axis, offset=None):
        nodes = (self.i_nodes, self.j_nodes, self.h_nodes)[axis]
        m = self.orders[axis]
        k, _, t = self._locate(x, nodes)
        k0 = self.stencil_start(k, m, nodes.size, offset)
        return k, k0, _lagrange(t - k0, m)

    def offsets(self):
        """The stencil offsets (i, j) to try, the centred one first."""
        oi, oj = self.orders[:2]
        ci, cj = (oi - 1) // 2, (oj - 1) // 2
        # the box must be one of the stencil's m − 1 intervals (no extrapolation)
        pairs = [(a, b) for a in range(max(oi - 1, 1)) for b in range(max(oj - 1, 1))]
        return sorted(pairs, key=lambda p: (abs(p[0] - ci) + abs(p[1] - cj), p))

    def box_offsets(self, k, b, a):
        """The stencil offsets (along i, along j) of the boxes (k, b, a): per box
        ``off`` when set (a stencil clear of the distortion kinks), else centred."""
        if self.off is None:
            return None, None
        return self.off[0][k, b, a], self.off[1][k, b, a]

    def to_s(self, i, j, h):
        """The vertical coordinate s of points (i, j, h)."""
        if self.shift is None:
            return np.asarray(h, float)
        _, a0, wa = self._axis(i, 0)
        _, b0, wb = self._axis(j, 1)
        nx = self.i_nodes.size
        v = self.shift.reshape(-1)
        out = np.array(h, float)
        for r in range(wb.shape[0]):
            for c in range(wa.shape[0]):
                out += v[(b0 + r) * nx + a0 + c] * (wb[r] * wa[c])
        return out

    def interpolate(self, i, j, h, fields=None):
        """Interpolate the node values at points (i, j, h) (arrays (N,)); ``fields``:
        indices into cells.FIELDS (default all).  Returns (len(fields), N); NaN where a
        node of the stencil is NaN."""
        fields = list(range(len(cells.FIELDS)) if fields is None else fields)
        if kernels.enabled():                     # the same, compiled
            return kernels.interpolate(self, i, j, h, fields)
        v = self.values[fields].reshape(len(fields), -1)
        return self.stencil_sums(i, j, h, lambda nodes: v[:, nodes], len(fields))[0]

    def stencil_sums(self, i, j, h, take, n_fields):
        """Σ over the stencil of each point (i, j, h) (arrays (N,)) of take(nodes)
        (n_fields, N) (the values at the flat node indices ``nodes`` (N,)) times the
        node's weight, in the order of sums the compiled loops keep
        (kernels.lattice_points); returns (sums, the points' boxes (k, b, a))."""
        h = self.to_s(i, j, h)
        k, _, _ = self._locate(h, self.h_nodes)
        b, _, _ = self._locate(j, self.j_nodes)
        a, _, _ = self._locate(i, self.i_nodes)
        off_i, off_j = self.box_offsets(k, b, a)
        _, a0, wa = self._axis(i, 0, off_i)
        _, b0, wb = self._axis(j, 1, off_j)
        _, k0, wk = self._axis(h, 2)
        nx, ny = self.i_nodes.size, self.j_nodes.size
        out = np.zeros((n_fields, a0.size))
        for q in range(wk.shape[0]):
            for r in range(wb.shape[0]):
                w_qr = wk[q] * wb[r]
                base = ((k0 + q) * ny + b0 + r) * nx + a0
                for c in range(wa.shape[0]):
                    out += take(base + c) * (w_qr * wa[c])
        return out, (k, b, a)

    def window(self, c0, r0, ncols, nrows, jj, ii, h):
        """The plan of a window whose cell (0, 0) is global (c0, r0), for its cells
        (jj, ii) (window-local row and column, arrays (N,)) at heights h: a
        :class:`Window`, which tells the cells that may be interpolated (``usable``)
        and interpolates them."""
        return Window(self, c0, r0, ncols, nrows, jj, ii, h)

    def lebesgue(self):
        """Largest sum of |weights| of the interpolation (the product over the axes of
        the largest Σ|Lagrange weight| over the stencil's span): an interpolated value
        lies within L · (range of the stencil's node values) / 2 of their midrange."""
        out = 1.0
        for m in self.orders:
            t = np.linspace(0.0, m - 1.0, 2001)
            out *= float(np.abs(_lagrange(t, m)).sum(axis=0).max())
        return out


class Window:
    """Interpolation of the lattice at the cells of one raster window (see
    :meth:`Lattice.window`).  Per level the nodes are interpolated along i to the
    window's columns (over the window's node rows, once per stencil offset along i
    in use), then each cell takes its j stencil and its h
    stencil from those rows by flat index: orders_j × orders_h gathers of all
    fields at once, no dense plane per level (memory stays a few arrays of the
    cells)."""

    def __init__(self, lat, c0, r0, ncols, nrows, jj, ii, h):
        self.lat = lat
        self.ncols = ncols
        cols = np.arange(c0, c0 + ncols, dtype=float)
        rows = np.arange(r0, r0 + nrows, dtype=float)
        # the node columns and rows any stencil of the window may use
        a_all = lat._locate(cols, lat.i_nodes)[0]
        b_all = lat._locate(rows, lat.j_nodes)[0]
        mj = lat.orders[1]
        self.blo = int(lat.stencil_start(b_all.min(), mj, lat.j_nodes.size, mj - 1))
        self.bhi = int(lat.stencil_start(b_all.max(), mj, lat.j_nodes.size, 0)) + mj
        self.cols = cols
        self.rows = rows
        self.rows_plan = None
        self.jj, self.ii = jj, ii
        s = np.asarray(h, float)
        if lat.shift is not None:
            shw = _along_i(lat, lat.shift, cols, None)            # (ny, ncols)
            _, b0_rows, wb_rows = lat._axis(rows, 1)
            plane = np.zeros((nrows, ncols))
            for r in range(wb_rows.shape[0]):
                plane += wb_rows[r][:, None] * shw[b0_rows + r]
            s = s + plane[jj, ii]
        self.s = s
        gi = ii + float(c0)
        gj = jj + float(r0)
        a = a_all[ii]
        b = b_all[jj]
        k, _, t = lat._locate(s, lat.h_nodes)
        self.box = (k, b, a)
        inside = ((s >= lat.h_nodes[0]) & (s <= lat.h_nodes[-1])
                  & (gi >= lat.i_nodes[0]) & (gi <= lat.i_nodes[-1])
                  & (gj >= lat.j_nodes[0]) & (gj <= lat.j_nodes[-1]))
        #: the cells that may be interpolated (in range, box not exact)
        self.usable = inside & ~lat.exact_box[k, b, a]
        m = lat.orders[2]
        self.k0 = lat.stencil_start(k, m, lat.h_nodes.size)
        self.wk = _lagrange(t - self.k0, m)
        self.gj = gj
        self.off_i, self.off_j = lat.box_offsets(k, b, a)

    def _rows(self, sel):
        """The j stencils (first node, weights (m, len(sel))) of the cells ``sel``:
        per window row and stencil offset, then picked per cell."""
        lat = self.lat
        if self.rows_plan is None:
            offs = [None] if self.off_j is None else list(range(max(lat.orders[1] - 1, 1)))
            per = [lat._axis(self.rows, 1, o)[1:] for o in offs]
            self.rows_plan = (np.stack([p[0] for p in per]), np.stack([p[1] for p in per]))
        b0s, wbs = self.rows_plan                  # (n_off, nrows), (n_off, m, nrows)
        o = 0 if self.off_j is None else self.off_j[sel].astype(np.intp)
        r = self.jj[sel]
        return b0s[o, r], wbs[o, :, r].T

    def interpolate(self, sel, fields):
        """Values (len(fields), len(sel)) of the node fields ``fields`` (indices into
        the lattice's values) at the cells ``sel`` (indices into the plan's cells)."""
        lat = self.lat
        fields = list(fields)
        nf = len(fields)
        if len(sel) == 0:
            return np.zeros((nf, 0))
        k0 = self.k0[sel]
        m = self.wk.shape[0]
        lo, hi = int(k0.min()), int(k0.max()) + m
        nyb = self.bhi - self.blo
        ncols = self.ncols
        offs = [None] if self.off_i is None else np.unique(self.off_i[sel]).tolist()
        v = lat.values[fields][:, lo:hi, self.blo:self.bhi]
        v = np.where(np.isfinite(v), v, 0.0)               # (see the note below)
        parts = [_along_i(lat, v, self.cols, o).reshape(nf, -1)   # (nf, levels·nyb·ncols)
                 for o in offs]
        t = parts[0] if len(parts) == 1 else np.concatenate(parts, axis=1)
        plane = (hi - lo) * nyb * ncols
        b0, wb = self._rows(sel)
        base = ((k0 - lo) * nyb + (b0 - self.blo)) * ncols + self.ii[sel]
        if len(offs) > 1:
            base = base + np.searchsorted(offs, self.off_i[sel]) * plane
        wk = self.wk[:, sel]
        out = np.zeros((nf, base.size))
        tmp = np.empty_like(out)
        w = np.empty(base.size)
        for q in range(m):
            for r in range(wb.shape[0]):
                np.take(t, base + (q * nyb + r) * ncols, axis=1, out=tmp)
                np.multiply(wk[q], wb[r], out=w)
                tmp *= w
                out += tmp
        # (missing nodes, not seen by the photos, would spread NaN through the
        # products; the cells asked for are usable, so no stencil of theirs holds one)
        return out


def _along_i(lat, v, cols, offset):
    """The node array ``v`` (..., nx) interpolated along i to the columns ``cols``
    (..., len(cols)), stencils of ``offset`` (sparse: m gathers, no matrix product,
    whose BLAS threads would spin against the block workers)."""
    _, a0, wa = lat._axis(cols, 0, offset)
    out = np.take(v, a0, axis=-1) * wa[0]
    for q in range(1, wa.shape[0]):
        out += np.take(v, a0 + q, axis=-1) * wa[q]
    return out


def _stencil_reduce(a, lat, func, init, offset=(None, None)):
    """Per box, ``func`` (np.minimum / np.maximum / np.logical_and) of the node array
    ``a`` (nz, ny, nx) over the box's Lagrange stencil, of offsets ``offset`` (i, j)
    (None: centred; "box": each box's own, :attr:`Lattice.off`)."""
    if offset == "box":
        if lat.off is None:
            return _stencil_reduce(a, lat, func, init)
        out = np.full(lat.exact_box.shape, init, dtype=a.dtype)
        for o in lat.offsets():
            here = (lat.off[0] == o[0]) & (lat.off[1] == o[1])
            if np.any(here):
                out[here] = _stencil_reduce(a, lat, func, init, o)[here]
        return out
    nz, ny, nx = a.shape
    (oi, oj, oh) = lat.orders
    out = a
    # separable: the reduction over the box's m_k × m_j × m_i stencil, axis by axis
    for axis, m, n, off in ((0, oh, nz, None), (1, oj, ny, offset[1]),
                            (2, oi, nx, offset[0])):
        starts = Lattice.stencil_start(np.arange(n - 1), m, n, off)
        red = np.take(out, starts, axis=axis)
        for c in range(1, m):
            func(red, np.take(out, starts + c, axis=axis), out=red)
        out = red
    return out


def _kink_radii(spec):
    """Image radii (mm, from the principal point) where a camera's distortion has a
    kink: the ideal and the distorted nodes of a radial table (not 0: Δr is linear
    there, and so is the displacement (x, y)·Δr/r); per photo."""
    out = []
    for cam in (spec.camera_left, spec.camera_right):
        dist = cam.distortion
        r = getattr(dist, "table_radius_mm", None)
        if not spec.distortion or r is None:
            out.append(None)
            continue
        r = np.asarray(r, float)
        dr = np.asarray(dist.radial_dr_mm(r), float)
        radii = np.unique(np.concatenate([r, r + dr]))
        out.append(radii[radii > 0])
    return out


def _node_values(spec, grid, i_nodes, j_nodes, h_nodes, shift=None, workers=1):
    """The node values: cells.FIELDS, then the straight back-projection of the node
    into both photos (x1, y1, x2, y2, mm: IMAGE_FIELDS), which lets the block runner
    tell the cells both photos see without transforming each cell."""
    nodes = _Nodes(spec, grid, i_nodes, j_nodes, h_nodes, shift)
    nodes.correct(None, workers)
    return nodes.values, None


class _Nodes:
    """The nodes of one lattice: their values (as :func:`_node_values`), the image
    coordinates of all of them (``reach``: of those only) at once (a straight
    back-projection: cheap), the exact corrections only where asked
    (:meth:`correct`; NaN elsewhere)."""

    def __init__(self, spec, grid, i_nodes, j_nodes, h_nodes, shift=None, reach=None):
        kk, jj, ii = np.meshgrid(h_nodes, j_nodes, i_nodes, indexing="ij")
        if shift is not None:
            kk = kk - shift[None]
        shape = kk.shape
        self.spec, self.grid = spec, grid
        self.index = (np.arange(kk.size) if reach is None
                      else np.flatnonzero(reach))        # the nodes of the arrays below
        self.ii, self.jj, self.kk = (x.reshape(-1)[self.index] for x in (ii, jj, kk))
        self.ecef = grid.to_ecef(self.ii, self.jj, self.kk)
        nf = len(cells.FIELDS)
        values = np.full((nf + len(IMAGE_FIELDS), kk.size), np.nan)
        images = cells.image_points(spec, self.ecef)
        (x1, y1), (x2, y2) = images
        values[nf:, self.index] = np.stack([x1, y1, x2, y2])
        self.values = values.reshape((values.shape[0],) + shape)
        #: the nodes both photos see: the others the corrector rejects (cells._exact)
        self.seen = np.zeros(shape, bool)
        self.seen.reshape(-1)[self.index] = cells.seen_in_images(spec, images)
        #: the nodes corrected so far
        self.done = np.zeros(shape, bool)

    def correct(self, need, workers=1):
        """Correct the nodes ``need`` (bool, node shape; None: all) not yet done;
        returns how many were corrected now."""
        todo = ~self.done if need is None else need & ~self.done
        # (positions in self.index: need lies within the reach)
        sel = np.flatnonzero(todo.reshape(-1)[self.index])
        if sel.size:
            _, _, ex = cells.exact_corrections(self.spec, self.grid, self.ii[sel],
                                               self.jj[sel], self.kk[sel], self.ecef[sel],
                                               workers)
            flat = self.values.reshape(self.values.shape[0], -1)
            flat[:len(cells.FIELDS), self.index[sel]] = ex
            self.done.reshape(-1)[self.index[sel]] = True
        return int(sel.size)

    def ok(self):
        """Node validity for the choice of the stencils: a node corrected is ok when
        its correction succeeded; one not (yet) corrected when both photos see it
        (the corrector rejects the others: they are known to fail; see
        :func:`_settle`)."""
        return np.where(self.done, np.all(np.isfinite(self.values[:len(cells.FIELDS)]),
                                          axis=0), self.seen)


def _axis_error(lat, spec, grid, axis, mpc, rng, exact, workers=1):
    """Largest difference at the midpoints along ``axis`` (0: i, 1: j, 2: h), in the
    boxes that are not ``exact``, and the number of points checked."""
    nodes = [lat.i_nodes, lat.j_nodes, lat.h_nodes]
    mids = [nodes[axis][:-1] + 0.5 * np.diff(nodes[axis])]
    grids = [nodes[a] if a != axis else mids[0] for a in range(3)]
    kk, jj, ii = np.meshgrid(grids[2], grids[1], grids[0], indexing="ij")
    ii, jj, kk = ii.ravel(), jj.ravel(), kk.ravel()
    a = lat._locate(ii, lat.i_nodes)[0]
    b = lat._locate(jj, lat.j_nodes)[0]
    k = lat._locate(kk, lat.h_nodes)[0]
    keep = np.flatnonzero(~exact[k, b, a])
    if keep.size > AXIS_CHECK_POINTS:
        keep = rng.choice(keep, AXIS_CHECK_POINTS, replace=False)
    ii, jj, kk = ii[keep], jj[keep], kk[keep]
    kk = 2 * kk - lat.to_s(ii, jj, kk)             # s -> h
    ok, _, ex = cells.exact_corrections(spec, grid, ii, jj, kk, workers=workers)
    approx = lat.interpolate(ii, jj, kk, range(len(cells.FIELDS)))
    good = ok & np.all(np.isfinite(approx), axis=0)
    if not np.any(good):
        return 0.0, int(keep.size)
    return float(difference_m(approx[:, good], ex[:, good], mpc).max()), int(keep.size)


def _table_heights(spec):
    """(first level, step) (m) of the corrector's ray-trace table in ground height
    when the corrector uses it (raytrace model, geocentric zenith), else None."""
    opt = spec.options()
    if opt.zenith != "geocentric" or not isinstance(opt.model, refraction.RayTraceModel):
        return None
    tab = opt.model.table(float(spec.left.h_m) - spec.geoid_undulation_m)
    return float(tab.hg0), float(tab.dhg)


def build_lattice(spec, grid, h_min, h_max, accuracy_m, max_nodes=MAX_NODES, seed=0,
                  progress=None, n_cells=None, workers=1, heights=None):
    """The lattice for ``grid`` (dsm.grid.RasterGrid) over heights [h_min, h_max] (m)
    whose interpolation agrees with exact correction to ``accuracy_m`` (m) at the
    checked points (see the module docstring).  ``accuracy_m`` 0: a coarse lattice
    whose boxes are all exact (it serves only to bound the horizontal shift).
    ``n_cells``: the raster's valid cells; the nodes and their checks cost about
    twice the nodes' number in exact corrections, so the lattice gets at most
    n_cells / CELLS_PER_NODE nodes (a lattice that does not fit: all boxes exact).
    ``workers``: threads for the exact corrections of the nodes and checks (the
    same lattice whatever their number).

    ``heights``: the raster's height summary (heights.HeightSummary), None: not
    known.  With it the lattice is computed and checked only where the raster has
    cells: a box is *occupied* when a cell may land in it (:func:`_occupied`); the
    others are exact (a cell landing there anyway would be corrected cell by cell)
    and their nodes are corrected only when an occupied box's stencil needs them
    (:func:`_settle`); the centre and axis checks and the refinement's decisions
    concern the occupied boxes (``Lattice.occupied``; None without a summary).
    ``Lattice.n_corrections`` counts the exact corrections made (nodes, checks)."""
    if n_cells is not None:
        max_nodes = min(max_nodes, int(n_cells // CELLS_PER_NODE))
    rng = np.random.default_rng(seed)
    mpc = grid.metres_per_cell()
    if not h_max - h_min >= 1.0:
        mid = 0.5 * (h_min + h_max)
        h_min, h_max = mid - 0.5, mid + 0.5
    lo_i, hi_i = -0.5, grid.width - 0.5
    lo_j, hi_j = -0.5, grid.height - 0.5
    # start with boxes about 1/8 of the extent's longer side, square on the ground
    side = max(grid.width * mpc[0], grid.height * mpc[1])
    n = [max(1, math.ceil(grid.width * mpc[0] / side * 8)),
         max(1, math.ceil(grid.height * mpc[1] / side * 8)), 1]
    coarse = [np.linspace(lo_i, hi_i, n[0] + 1), np.linspace(lo_j, hi_j, n[1] + 1),
              np.array([h_min, h_max])]
    values, _ = _node_values(spec, grid, *coarse, workers=workers)
    coarse_values = values
    n_corrections = int(np.prod(values.shape[1:]))
    if accuracy_m <= 0:
        lat = Lattice(*coarse, values)
        lat.exact_box[:] = True
        return _finish(lat, heights, n_corrections)
    table = _table_heights(spec)
    h_order = Lattice.ORDER
    h_nodes = None
    shift_of = None
    if table is not None:
        # levels where the corrector's table has its own: it is entered at the
        # corrected height h + dh, so the vertical axis is s = h + dh0(i, j), dh0
        # the mean height correction of the node column (from the coarse pass)
        hg0, dhg = table
        coarse_lat = Lattice(*coarse, values)
        fin = np.isfinite(values[2])
        count = fin.sum(axis=0)
        dh0 = np.where(fin, values[2], 0.0).sum(axis=0) / np.maximum(count, 1)
        fill = float(dh0[count > 0].mean()) if np.any(count) else 0.0
        dh0 = np.where(count > 0, dh0, fill)
        lo = h_min + float(dh0.min())
        hi = h_max + float(dh0.max())
        k_lo = math.floor((lo - hg0) / dhg)
        k_hi = math.ceil((hi - hg0) / dhg)
        h_nodes = hg0 + dhg * np.arange(k_lo, max(k_hi, k_lo + 1) + 1)
        h_order = 2
        coarse_lat.shift = dh0

        def shift_of(i_nodes, j_nodes):
            jj, ii = np.meshgrid(j_nodes, i_nodes, indexing="ij")
            return coarse_lat.to_s(ii.ravel(), jj.ravel(), np.zeros(ii.size)).reshape(ii.shape)
    n_levels = h_nodes.size if h_nodes is not None else 2
    if (n[0] + 1) * (n[1] + 1) * n_levels > max_nodes:
        lat = Lattice(*coarse, values)             # too fine a raster: all exact
        lat.exact_box[:] = True
        return _finish(lat, heights, n_corrections)
    rounds = 0
    while True:
        rounds += 1
        nodes = [np.linspace(lo_i, hi_i, n[0] + 1), np.linspace(lo_j, hi_j, n[1] + 1),
                 h_nodes if h_nodes is not None else np.linspace(h_min, h_max, n[2] + 1)]
        shift = shift_of(nodes[0], nodes[1]) if shift_of else None
        if heights is None:
            values, _ = _node_values(spec, grid, *nodes, shift, workers)
            lat = Lattice(nodes[0], nodes[1], nodes[2], values, h_order, shift)
            exact = _static_exact(lat, spec, grid)
            n_corrections += lat.n_nodes
            seen = _complete(lat)
            checked = exact
        else:
            lat = Lattice(nodes[0], nodes[1], nodes[2], None, h_order, shift)
            occupied = _occupied(lat, heights)
            # the nodes any stencil of an occupied box may use: only they are
            # back-projected (the other nodes serve no cell)
            pts = _Nodes(spec, grid, *nodes, shift, _reach(lat, occupied))
            lat.values = pts.values
            kinks = _Kinks(lat, spec)
            # the kink test on the nodes both photos see (the others fail for sure)
            # decides on halving the boxes before any node is corrected
            exact = _static_exact(lat, spec, grid, pts.seen, kinks, occupied)
            seen = _complete(lat, pts.seen) & occupied
            settled = False
        # boxes too big for the kink test (their radius range is wide) are exact:
        # halve them while more than KINK_FRACTION of the seen boxes are
        kinked = np.count_nonzero(exact & seen) / max(np.count_nonzero(seen), 1)
        kink_grow = False
        if kinked > KINK_FRACTION and 4 * lat.n_nodes < KINK_NODES and n_cells:
            # halving the boxes halves the band along the kinks: worth it when the
            # exact corrections the cells saved would cost outnumber the new nodes
            # (about 3 × the old) and their checks (about as many again); cells the
            # linearized lattice will take cost LINEARIZED_CELL_COST of one
            per_cell = LINEARIZED_CELL_COST if kink_model.has_kinks(spec) else 1.0
            kink_grow = 0.5 * kinked * n_cells * per_cell > 2 * 3 * lat.n_nodes
        sizes = [nodes[0].size, nodes[1].size, nodes[2].size]
        # the axis checks that decide: not h on the table's levels, nor i and j when
        # the kinks halve them anyway (unless that would be the last round)
        skip = {2} if h_nodes is not None else set()
        if (kink_grow and rounds <= 12
                and (2 * sizes[0] - 1) * (2 * sizes[1] - 1) * sizes[2] <= max_nodes):
            skip |= {0, 1}
        if heights is not None and skip != {0, 1, 2}:
            # a round that checks: its nodes are corrected where the occupied boxes
            # need them (a round that only halves the boxes corrects none)
            exact = _settle(lat, pts, spec, grid, occupied, workers, kinks)
            n_corrections += int(np.count_nonzero(pts.done))
            checked = exact | ~occupied           # the checks only in occupied boxes
            settled = True
        errors = []
        for a in range(3):
            e, n_axis = (0.0, 0) if a in skip else _axis_error(lat, spec, grid, a, mpc, rng,
                                                               checked, workers)
            errors.append(e)
            n_corrections += n_axis
        if progress is not None:
            progress(rounds, lat.n_nodes, errors)
        grow = [e > 0.5 * accuracy_m for e in errors]
        if kink_grow:
            grow[0] = grow[1] = True
        new = [2 * k if g else k for k, g in zip(n, grow)]
        new_total = np.prod([(2 * s - 1) if g else s for s, g in zip(sizes, grow)])
        if not any(grow) or new_total > max_nodes or rounds > 12:
            break
        n = new
    if heights is not None and not settled:
        exact = _settle(lat, pts, spec, grid, occupied, workers, kinks)
        n_corrections += int(np.count_nonzero(pts.done))
        checked = exact | ~occupied
    lat.exact_box = checked
    _check_boxes(lat, spec, grid, accuracy_m, mpc, workers)
    with np.errstate(invalid="ignore"):    # (boxes beyond the reach: no image point)
        lat.inside_box = _inside_boxes(lat, spec)
    if heights is not None:
        lat.occupied = occupied
        # the block runner's halo follows the largest shift: the nodes corrected
        # need not span the raster (none when every occupied box is exact), the
        # coarse pass does (its extent and height range)
        lat.shift_floor_cells = Lattice(*coarse, coarse_values).max_shift_cells()
    # the exact boxes a kink crosses: linearized in the image displacement
    lat.kinks, n_kink, kink_checked = kink_model.build(lat, spec, grid, accuracy_m, workers, seed)
    lat.checked_m = max(lat.checked_m, kink_checked)
    lat.n_corrections = n_corrections + n_kink + lat.n_checks
    return lat


def _finish(lat, heights, n_corrections):
    """A lattice whose boxes are all exact: its occupied boxes (when the heights are
    known) and the count of its exact corrections."""
    if heights is not None:
        lat.occupied = _occupied(lat, heights)
    lat.n_corrections = n_corrections
    return lat


#: interpolated image coordinates this far (mm) inside a format edge are surely
#: inside (their interpolation errs by far less), this far outside surely outside
EDGE_MM = 0.01


def proven_inside(vmin, vmax, lam, half):
    """Where every value interpolated from stencils whose node values span [vmin,
    vmax] lies within ±half: it lies within lam·(vmax − vmin)/2 of their midrange
    (lam: Lattice.lebesgue).  A NaN or infinite bound is never inside."""
    with np.errstate(invalid="ignore"):
        mid, rad = 0.5 * (vmin + vmax), 0.5 * lam * (vmax - vmin)
        return np.isfinite(mid + rad) & (mid + rad <= half) & (mid - rad >= -half)


def _inside_boxes(lat, spec):
    """The boxes whose interpolated image coordinates are all at least EDGE_MM inside
    both formats, proven from the stencil's node values: an interpolated value lies
    within L·range/2 of the nodes' midrange (L: :meth:`Lattice.lebesgue`).  Their
    cells pass the block runner's format test without interpolating the image
    coordinates."""
    n = len(cells.FIELDS)
    lam = lat.lebesgue()
    out = np.ones(lat.exact_box.shape, bool)
    compiled = kernels.enabled()
    if compiled:
        # only the boxes whose cells are interpolated use the answer (the others'
        # stays False): their stencils' ranges, compiled
        out[:] = False
        boxes = tuple(np.ascontiguousarray(x, np.int64) for x in np.nonzero(~lat.exact_box))
        arrays = kernels.lattice_arrays(lat)
        inside = np.ones(boxes[0].size, bool)
    for f, cam, axis in ((n, spec.camera_left, 0), (n + 1, spec.camera_left, 1),
                         (n + 2, spec.camera_right, 0), (n + 3, spec.camera_right, 1)):
        v = lat.values[f]
        half = 0.5 * cam.format_mm[axis] - EDGE_MM
        if compiled:
            vmin, vmax = np.empty(boxes[0].size), np.empty(boxes[0].size)
            kernels.box_ranges(np.ascontiguousarray(v), *boxes, arrays["orders"],
                               arrays["off_i"], arrays["off_j"], arrays["has_off"], vmin, vmax)
        else:
            vmin = _stencil_reduce(np.where(np.isfinite(v), v, np.inf), lat, np.minimum,
                                   np.inf, "box")
            vmax = _stencil_reduce(np.where(np.isfinite(v), v, -np.inf), lat, np.maximum,
                                   -np.inf, "box")
        ok = proven_inside(vmin, vmax, lam, half)
        if compiled:
            inside &= ok
        else:
            out &= ok
    if compiled:
        out[boxes] = inside
    return out


def _complete(lat, nodes_ok=None):
    """The boxes whose stencil nodes are all corrected (``nodes_ok``: the node
    validity when not that of the values, see _Nodes.ok)."""
    if nodes_ok is None:
        nodes_ok = np.all(np.isfinite(lat.values[:len(cells.FIELDS)]), axis=0)
    return _stencil_reduce(nodes_ok, lat, np.logical_and, True)


class _Reduction:
    """Stencil reductions (``func``: np.minimum / np.maximum / np.logical_and) of a
    node array for several stencil offsets, as :func:`_stencil_reduce` makes them
    (the same steps, axis by axis: h, j, i), sharing the step along h (the same for
    every offset) and along j (per offset along j)."""

    def __init__(self, lat, a, func):
        self.lat, self.func = lat, func
        self.along_h = self._step(a, 0, lat.orders[2], None)
        self.along_j = {}

    def _step(self, a, axis, m, offset):
        # the reduction over every run of m nodes (views: no gather), then one
        # gather of the boxes' runs
        n = a.shape[axis]
        starts = Lattice.stencil_start(np.arange(n - 1), m, n, offset)

        def run(c):
            index = [slice(None)] * a.ndim
            index[axis] = slice(c, n - m + 1 + c)
            return a[tuple(index)]

        runs = run(0)
        if m > 1:
            runs = self.func(runs, run(1))
            for c in range(2, m):
                self.func(runs, run(c), out=runs)
        return np.take(runs, starts, axis=axis)

    def __call__(self, offset):
        off_i, off_j = offset
        oi, oj = self.lat.orders[:2]
        if off_j not in self.along_j:
            self.along_j[off_j] = self._step(self.along_h, 1, oj, off_j)
        return self._step(self.along_j[off_j], 2, oi, off_i)


class _Kinks:
    """The kink test of the stencils of a lattice (module docstring, 2.): per stencil
    offset (``combos``: :meth:`Lattice.offsets`, the centred one first; only the
    centred one without radial tables), the boxes no kink of a radial distortion
    table may cross (:meth:`free`, None: no kinks), computed once per offset."""

    def __init__(self, lat, spec):
        nf = len(cells.FIELDS)
        self.fields = []
        for side, (cam, radii) in enumerate(zip((spec.camera_left, spec.camera_right),
                                                _kink_radii(spec))):
            if radii is None:
                continue
            # the straight back-projection of the nodes (IMAGE_FIELDS)
            x, y = lat.values[nf + 2 * side], lat.values[nf + 2 * side + 1]
            pp = cam.principal_point_mm
            r = np.hypot(x - pp[0], y - pp[1])
            r = np.where(np.isfinite(r), r, -1e9)
            r_lo = np.where(r >= 0, r, np.inf)
            self.fields.append((_Reduction(lat, r_lo, np.minimum),
                                _Reduction(lat, r, np.maximum), radii, r_lo.reshape(-1),
                                r.reshape(-1)))
        self.combos = lat.offsets() if self.fields else [(None, None)]
        self._free = {}

    @staticmethod
    def _clear(rmin, rmax, radii):
        # the radius is nearly linear over a stencil away from the principal point
        margin = 0.05 * (rmax - rmin) + 0.01
        lo = rmin - margin
        hi = rmax + margin
        # a table radius in [lo, hi]: the count of radii below hi exceeds those below lo
        return ~(np.searchsorted(radii, hi, side="right")
                 > np.searchsorted(radii, lo, side="left"))

    def free(self, n):
        """The boxes (as exact_box) that stencil offset n keeps clear of the kinks."""
        if not self.fields:
            return None
        if n not in self._free:
            o = self.combos[n]
            ok = None
            for r_lo, r_hi, radii, _, _ in self.fields:
                clear = self._clear(r_lo(o), r_hi(o), radii)
                ok = clear if ok is None else ok & clear
            self._free[n] = ok
        return self._free[n]

    def free_at(self, index):
        """:meth:`free` of a few boxes from their stencils' flat node indices
        (boxes × stencil nodes, :func:`_stencil_index`)."""
        ok = np.ones(index.shape[0], bool)
        for _, _, radii, r_lo, r_hi in self.fields:
            ok &= self._clear(r_lo[index].min(axis=1), r_hi[index].max(axis=1), radii)
        return ok


def _stencil_index(lat, boxes, offset):
    """The flat node indices (len(boxes), stencil nodes) of the stencils of offsets
    ``offset`` (i, j; centred along h) of the boxes ``boxes`` (flat indices)."""
    nz, ny, nx = (a.size for a in (lat.h_nodes, lat.j_nodes, lat.i_nodes))
    oi, oj, oh = lat.orders
    k, b, a = np.unravel_index(boxes, (nz - 1, ny - 1, nx - 1))
    k0 = Lattice.stencil_start(k, oh, nz)[:, None, None, None] + np.arange(oh)[:, None, None]
    b0 = Lattice.stencil_start(b, oj, ny, offset[1])[:, None, None, None] \
        + np.arange(oj)[:, None]
    a0 = Lattice.stencil_start(a, oi, nx, offset[0])[:, None, None, None] + np.arange(oi)
    return ((k0 * ny + b0) * nx + a0).reshape(len(boxes), -1)


def _static_exact(lat, spec, grid, nodes_ok=None, kinks=None, boxes=None):
    """The boxes that are exact whatever the check: every stencil (offsets
    :meth:`Lattice.offsets`, the centred one first) has a node missing or may be
    crossed by a kink of a radial distortion table (module docstring, 2.).  Sets
    ``lat.off`` to the first stencil of each box that is clear of both.
    ``nodes_ok``: the node validity (default: the node's correction is finite);
    ``kinks``: the lattice's :class:`_Kinks` when already made; ``boxes``: the
    boxes that matter (as exact_box; None: all): the others not clear with the
    centred stencil are exact, the stencils after it are tried box by box."""
    nf = len(cells.FIELDS)
    if nodes_ok is None:
        nodes_ok = np.all(np.isfinite(lat.values[:nf]), axis=0)
    if kinks is None:
        kinks = _Kinks(lat, spec)
    combos = kinks.combos
    valid = _Reduction(lat, nodes_ok, np.logical_and)
    chosen = np.full(lat.exact_box.shape, -1, np.int16)
    flat_ok = nodes_ok.reshape(-1)
    for n, o in enumerate(combos):
        if n and boxes is not None:
            # the few boxes left: their stencils gathered (the same reductions)
            left = np.flatnonzero((boxes & (chosen < 0)).reshape(-1))
            if not left.size:
                break
            index = _stencil_index(lat, left, o)
            ok = flat_ok[index].all(axis=1) & kinks.free_at(index)
            chosen.reshape(-1)[left[ok]] = n
            continue
        ok = valid(o)
        free = kinks.free(n)
        if free is not None:
            ok &= free
        chosen[ok & (chosen < 0)] = n
        if np.all(chosen >= 0):
            break
    exact = chosen < 0
    if kinks.fields:
        table = np.array([c for c in combos], np.int8)           # (n, 2)
        pick = np.where(exact, 0, chosen)
        lat.off = (table[pick, 0], table[pick, 1])
    return exact


def _check_boxes(lat, spec, grid, accuracy_m, mpc, workers=1):
    """Check the centre of every box not yet exact; mark those that fail exact and
    record the largest difference found in the boxes that stay interpolated."""
    exact = lat.exact_box
    k, b, a = np.nonzero(~exact)
    if k.size:
        ci = 0.5 * (lat.i_nodes[a] + lat.i_nodes[a + 1])
        cj = 0.5 * (lat.j_nodes[b] + lat.j_nodes[b + 1])
        ch = 0.5 * (lat.h_nodes[k] + lat.h_nodes[k + 1])
        ch = 2 * ch - lat.to_s(ci, cj, ch)             # s -> h
        good, _, ex = cells.exact_corrections(spec, grid, ci, cj, ch, workers=workers)
        approx = lat.interpolate(ci, cj, ch, range(len(cells.FIELDS)))
        diff = difference_m(approx, ex, mpc)
        fail = ~good | (diff > 0.5 * accuracy_m)
        exact[k[fail], b[fail], a[fail]] = True
        kept = diff[~fail]
        lat.checked_m = float(kept.max()) if kept.size else 0.0
        lat.n_checks = int(k.size)
    lat.exact_box = exact


#: the occupancy test widens each box column's range of s by this much (m): s of a
#: cell is its height (the raster's value, exactly as the summary holds it) plus the
#: interpolated shift, bounded below; their rounding (~1e-12 m) and that of the
#: box search (_locate) are many orders of magnitude smaller
OCCUPANCY_MARGIN_M = 0.01
#: ... and each box column by this many cells each way (cells)
OCCUPANCY_PAD_CELLS = 1


def _occupied(lat, heights):
    """The boxes (as exact_box) where a cell of the raster may land: the box's
    interval of s meets the range of s over its column, which is the range of the
    heights of the summary's tiles overlapping the column (heights.HeightSummary,
    widened by one tile: a cell on a column's edge may be located in the
    neighbouring column by rounding) plus the range of the shift over the column
    (:func:`_shift_bounds`), widened by OCCUPANCY_MARGIN_M."""
    i_n, j_n = lat.i_nodes, lat.j_nodes
    pad = OCCUPANCY_PAD_CELLS
    lo, hi = heights.column_ranges(np.ceil(i_n[:-1]) - pad, np.floor(i_n[1:]) + pad,
                                   np.ceil(j_n[:-1]) - pad, np.floor(j_n[1:]) + pad)
    if lat.shift is not None:
        s_lo, s_hi = _shift_bounds(lat)
        lo, hi = lo + s_lo, hi + s_hi
    lo = lo - OCCUPANCY_MARGIN_M
    hi = hi + OCCUPANCY_MARGIN_M
    h = lat.h_nodes
    return (h[:-1, None, None] <= hi[None]) & (h[1:, None, None] >= lo[None])


def _shift_bounds(lat):
    """Per box column (ny − 1, nx − 1), bounds (m) of the shift s − h interpolated
    anywhere in the column.  The shift at a point is Σ w·shift over its stencil
    (Lattice.to_s: centred, the column's own) with Σ w = 1, so it lies within
    L · max|shift − mid| of any mid, L ≥ Σ|w| (Lattice.lebesgue, which bounds the
    product of the axes' sums); mid and the radius are taken over the stencil's
    nodes widened by one node each way (the neighbouring columns' stencils too)."""
    sh = lat.shift
    ny, nx = sh.shape
    mi, mj = lat.orders[:2]

    def spans(n_nodes, m):
        k0 = Lattice.stencil_start(np.arange(n_nodes - 1), m, n_nodes)
        return np.maximum(k0 - 1, 0), np.minimum(k0 + m, n_nodes - 1)

    a0, a1 = spans(nx, mi)
    b0, b1 = spans(ny, mj)
    lo = np.stack([sh[:, a:b + 1].min(axis=1) for a, b in zip(a0, a1)], axis=1)
    hi = np.stack([sh[:, a:b + 1].max(axis=1) for a, b in zip(a0, a1)], axis=1)
    lo = np.stack([lo[a:b + 1].min(axis=0) for a, b in zip(b0, b1)])
    hi = np.stack([hi[a:b + 1].max(axis=0) for a, b in zip(b0, b1)])
    mid, rad = 0.5 * (lo + hi), 0.5 * (hi - lo) * lat.lebesgue()
    return mid - rad, mid + rad


def _dilate(boxes, axis, m, n_nodes, offset):
    """The nodes along ``axis`` of the stencils (order m, offset ``offset``) of the
    boxes ``boxes`` (bool, n_nodes − 1 along axis): node q is one when a box k with
    start(k) ≤ q ≤ start(k) + m − 1 is set (the starts grow with k, so those boxes
    are a run, counted from a cumulative sum)."""
    starts = Lattice.stencil_start(np.arange(n_nodes - 1), m, n_nodes, offset)
    q = np.arange(n_nodes)
    k_lo = np.searchsorted(starts + (m - 1), q, side="left")
    k_hi = np.searchsorted(starts, q, side="right")          # one past the last
    c = np.cumsum(boxes, axis=axis, dtype=np.int64)
    pad = [(0, 0)] * boxes.ndim
    pad[axis] = (1, 0)
    c = np.pad(c, pad)
    k_hi = np.maximum(k_hi, k_lo)
    return (np.take(c, k_hi, axis=axis) - np.take(c, k_lo, axis=axis)) > 0


def _reach(lat, boxes):
    """The nodes (bool, nz × ny × nx) of all the stencils the boxes ``boxes`` may take
    (every offset of :meth:`Lattice.offsets`; centred along h)."""
    nz, ny, nx = (a.size for a in (lat.h_nodes, lat.j_nodes, lat.i_nodes))
    oi, oj, oh = lat.orders
    d = _dilate(boxes, 0, oh, nz, None)
    d = np.logical_or.reduce([_dilate(d, 1, oj, ny, o) for o in range(max(oj - 1, 1))])
    return np.logical_or.reduce([_dilate(d, 2, oi, nx, o) for o in range(max(oi - 1, 1))])


def _stencil_nodes(lat, boxes):
    """The nodes (bool, nz × ny × nx) of the stencils of the boxes ``boxes`` (each
    box with its own offsets, :attr:`Lattice.off`): what interpolating in them,
    and checking them, reads (the inverse of _stencil_reduce)."""
    nz, ny, nx = lat.values.shape[1:]
    oi, oj, oh = lat.orders
    if lat.off is None:
        groups = [((None, None), boxes)]
    else:
        groups = [(o, boxes & (lat.off[0] == o[0]) & (lat.off[1] == o[1]))
                  for o in lat.offsets()]
    out = np.zeros((nz, ny, nx), bool)
    for (off_i, off_j), sel in groups:
        if not np.any(sel):
            continue
        d = _dilate(sel, 0, oh, nz, None)
        d = _dilate(d, 1, oj, ny, off_j)
        out |= _dilate(d, 2, oi, nx, off_i)
    return out


def _settle(lat, nodes, spec, grid, occupied, workers=1, kinks=None):
    """The static exact boxes (_static_exact) of a lattice whose nodes are corrected
    only where the occupied boxes' stencils need them; corrects those nodes.

    A node not yet corrected counts as ok in the choice of the stencils when both
    photos see it (_Nodes.ok: the others fail for sure); the nodes of the chosen
    stencils of the occupied boxes that are not exact are then corrected.  When
    all of them succeed, each occupied box has the stencil it gets with every node
    corrected: the stencils tried before it fail on a kink or a node known to
    fail, whatever the nodes not corrected; otherwise (a new node failed) the
    choice is made again.  Returns the static exact boxes; sets ``lat.off``.
    ``kinks``: the lattice's _Kinks when already made."""
    kinks = _Kinks(lat, spec) if kinks is None else kinks
    while True:
        exact = _static_exact(lat, spec, grid, nodes.ok(), kinks, occupied)
        need = _stencil_nodes(lat, occupied & ~exact) & ~nodes.done
        if not np.any(need):
            return exact
        nodes.correct(need, workers)
        if np.all(np.isfinite(nodes.values[:len(cells.FIELDS)][:, need])):
            return exact

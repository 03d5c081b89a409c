"""Compiled per-cell loops of the DSM correction (numba), for when numba is importable.

The numpy code of lattice.py (Window.interpolate) and resample.py (inverse_map,
sample) is the reference; these loops compute the same formulas cell by cell in
one pass (no index arrays, no temporaries), in the same order of operations where
that was cheap to keep (Lagrange weights, the stencil sums), so the two agree to
the last bits or nearly (tests/test_dsm_kernels.py pins them together at 1e-9 m).

- :func:`lattice_window`: the lattice interpolation of a window's cells (method.md
  §9), with each cell's state: nodata, interpolated, to be corrected exactly (its
  box is exact, it lies outside the lattice, or its image point is too close to a
  format edge to tell) or not seen by both photos.
- :func:`lattice_points`: the same interpolation at scattered points (the checks).
- :func:`resample_window`: the fixed-point inverse mapping and the sampling of the
  corrected surface at the uncorrected positions (resample.py), and the
  correction in ENU at each output cell (blocks._enu_of_shift).

numba is optional: without it (or with STEREO_REFRACTION_NUMBA=0 in the
environment) the numpy code runs, with the same results and several times slower.
The loops release the GIL (``nogil``), so the block runner's threads run them in
parallel; they are compiled once and cached beside this file (``cache``).
"""
import math
import os

import numpy as np

try:
    import numba
except ImportError:            # optional: the numpy code serves
    numba = None

__all__ = ["enabled", "describe", "lattice_arrays", "interpolate", "lattice_window", "lattice_points", "kink_points", "kink_combine",
           "resample_window", "sum_squares", "tile_reduce", "interp2", "box_ranges", "INVALID", "INTERPOLATED", "EXACT", "UNSEEN"]

#: the cell states of lattice_window
INVALID, INTERPOLATED, EXACT, UNSEEN = 0, 1, 2, 3


def enabled():
    """True when the compiled loops are used (numba importable and not disabled by
    STEREO_REFRACTION_NUMBA=0)."""
    return numba is not None and os.environ.get("STEREO_REFRACTION_NUMBA", "1") != "0"


def _can_cache():
    """numba caches compiled loops in __pycache__ beside this file, else in the user's
    cache folder; with neither writable it would fail at the first call: compile
    without caching then (a few seconds per process)."""
    home_cache = os.path.join(os.path.expanduser("~"), ".cache")
    return (bool(os.environ.get("NUMBA_CACHE_DIR"))
            or os.access(os.path.dirname(os.path.abspath(__file__)), os.W_OK)
            or os.access(home_cache if os.path.isdir(home_cache) else os.path.expanduser("~"),
                         os.W_OK))


def describe():
    """What runs the per-cell loops, for the log and the report."""
    if numba is None:
        return "numpy (numba is not installed)"
    if not enabled():
        return "numpy (STEREO_REFRACTION_NUMBA=0)"
    return f"compiled (numba {numba.__version__})"


if numba is not None:
    _jit = numba.njit(cache=_can_cache(), nogil=True)
    #: the helpers of the loops, inlined into them (a call that passes arrays
    #: costs reference counting per call, more than the helper's work)
    _inline = numba.njit(inline="always", nogil=True)
else:                          # the functions stay importable (and uncalled)
    def _jit(f):
        return f

    _inline = _jit


def lattice_arrays(lat):
    """The arrays of a lattice.Lattice as the loops take them (no copies of
    contiguous arrays): ``values``, ``geo`` (3, 2) per axis i, j, s the first node
    and the intervals per unit (lattice.Lattice._locate), ``lows``/``highs`` the
    first and last nodes, ``nint`` the intervals, ``orders``, ``exact_box``,
    ``inside_box``/``has_inside``, ``off_i``/``off_j``/``has_off``,
    ``shift``/``has_shift`` (placeholders where the lattice has None)."""
    nodes = (lat.i_nodes, lat.j_nodes, lat.h_nodes)
    no_box = np.zeros((1, 1, 1), bool)
    off = lat.off if lat.off is not None else (np.zeros((1, 1, 1), np.int8),) * 2
    return dict(
        values=np.ascontiguousarray(lat.values, float),
        geo=np.array([(n[0], (n.size - 1) / (n[-1] - n[0])) for n in nodes]),
        lows=np.array([n[0] for n in nodes]), highs=np.array([n[-1] for n in nodes]),
        nint=np.array([n.size - 1 for n in nodes], np.int64),
        orders=np.array(lat.orders, np.int64),
        exact_box=np.ascontiguousarray(lat.exact_box),
        inside_box=np.ascontiguousarray(lat.inside_box if lat.inside_box is not None
                                        else no_box),
        has_inside=lat.inside_box is not None,
        off_i=np.ascontiguousarray(off[0]), off_j=np.ascontiguousarray(off[1]),
        has_off=lat.off is not None,
        shift=np.ascontiguousarray(lat.shift if lat.shift is not None else np.zeros((1, 1)),
                                   float),
        has_shift=lat.shift is not None)


def interpolate(lat, i, j, h, fields, arrays=None, lattice_order=True):
    """Lattice.interpolate through :func:`lattice_points`: (len(fields), N) at points
    (i, j, h) (N,); ``arrays``: :func:`lattice_arrays` of ``lat`` when known;
    ``lattice_order`` False: lattice.Window's order of sums (as the block runner's
    numpy code)."""
    a = lattice_arrays(lat) if arrays is None else arrays
    i, j, h = (np.ascontiguousarray(np.ravel(x), float) for x in (i, j, h))
    out = np.full((len(fields), i.size), np.nan)
    lattice_points(i, j, h, a["values"], np.asarray(fields, np.int64), a["geo"], a["lows"],
                   a["highs"], a["nint"], a["orders"], a["off_i"], a["off_j"], a["has_off"],
                   a["shift"], a["has_shift"], bool(lattice_order), out)
    return out


@_jit
def _weights(t, m, w):
    """m-point Lagrange weights on unit nodes 0..m−1 at t into w (lattice._lagrange;
    for m = 2 its products (t − 1)/(0 − 1) and t/1, which are 1 − t and t exactly)."""
    if m == 2:
        w[0] = 1.0 - t
        w[1] = t
        return
    if m == 4:
        # the same products, each factor (t − b)/(a − b) with a − b = ±1 or ±2 as
        # the negation or halving it rounds to exactly: two divisions instead of
        # twelve (kink_points takes up to four sets a point)
        t1 = t - 1.0
        t2 = t - 2.0
        t3 = t - 3.0
        w[0] = ((-t1) * (t2 * -0.5)) * (t3 / -3.0)
        w[1] = (t * -t2) * (t3 * -0.5)
        w[2] = ((t * 0.5) * t1) * (-t3)
        w[3] = ((t / 3.0) * (t1 * 0.5)) * t2
        return
    for a in range(m):
        v = 1.0
        for b in range(m):
            if a != b:
                v *= (t - b) / (a - b)
        w[a] = v


@_jit
def _locate(x, x0, scale, n):
    """Box (0..n−1) and position t (in intervals) of x on regular nodes (lattice._locate)."""
    t = (x - x0) * scale
    k = int(math.floor(t))
    if k < 0:
        k = 0
    elif k > n - 1:
        k = n - 1
    return k, t


@_jit
def _start(k, m, n_nodes, off):
    """First node of a stencil (Lattice.stencil_start)."""
    s = k - off
    if s < 0:
        s = 0
    if s > n_nodes - m:
        s = n_nodes - m
    return s


@_jit
def _axis_tables(x, x0, scale, n_nodes, m, n_off):
    """Per position x (n,) and stencil offset (0 … n_off − 1; the centred one is
    (m − 1)//2): its box, the stencil's first node and its Lagrange weights
    (Lattice._axis), so that a window computes them once per row and column."""
    box = np.empty(x.size, np.int64)
    first = np.empty((n_off, x.size), np.int64)
    w = np.empty((n_off, x.size, m))
    for n in range(x.size):
        k, t = _locate(x[n], x0, scale, n_nodes - 1)
        box[n] = k
        for o in range(n_off):
            k0 = _start(k, m, n_nodes, o)
            first[o, n] = k0
            _weights(t - k0, m, w[o, n])
    return box, first, w


@_jit
def _interp(flat, fields, out, col, a0, w_a, oi, ic, b0, w_b, oj, jr, k0, wk, mi, mj, mh,
            ny, nx, acc):
    """Interpolate ``fields`` of the node values ``flat`` (fields, nz·ny·nx) with the
    stencils along i (first node a0, weights w_a[oi, ic]), along j (b0, w_b[oj,
    jr]) and along s (k0, wk) into out[:, col], per field in Window.interpolate's
    order of sums (the fields interleaved: their sums are independent, the
    processor overlaps them); ``acc``: scratch (≥ len(fields)).  No array views
    here: each would cost reference counting per cell."""
    nf = fields.size
    for f in range(nf):
        acc[f] = 0.0
    for q in range(mh):
        for r in range(mj):
            base = ((k0 + q) * ny + b0 + r) * nx + a0
            w = wk[q] * w_b[oj, jr, r]
            if mi == 4:
                w0, w1, w2, w3 = w_a[oi, ic, 0], w_a[oi, ic, 1], w_a[oi, ic, 2], w_a[oi, ic, 3]
                for f in range(nf):
                    g = fields[f]
                    row = flat[g, base] * w0
                    row += flat[g, base + 1] * w1
                    row += flat[g, base + 2] * w2
                    row += flat[g, base + 3] * w3
                    acc[f] += row * w
            else:
                for f in range(nf):
                    g = fields[f]
                    row = flat[g, base] * w_a[oi, ic, 0]
                    for c in range(1, mi):
                        row += flat[g, base + c] * w_a[oi, ic, c]
                    acc[f] += row * w
    for f in range(nf):
        out[f, col] = acc[f]


@_jit
def _shift_at(shift, a0, wa, b0, wb, mi, mj):
    """shift(i, j) (lattice.Window: along i, then along j, centred stencils)."""
    plane = 0.0
    for r in range(mj):
        row = shift[b0 + r, a0] * wa[0]
        for c in range(1, mi):
            row += shift[b0 + r, a0 + c] * wa[c]
        plane += wb[r] * row
    return plane


@_inline
def _format_state(img, half_mm, edge_mm):
    """INTERPOLATED when the image points img[:, 0] (x1, y1, x2, y2, mm) are surely
    inside both formats, UNSEEN when surely outside one, else EXACT
    (blocks._format_test)."""
    sure_in = True
    sure_out = False
    for p in range(2):
        ax, ay = abs(img[2 * p, 0]), abs(img[2 * p + 1, 0])
        hw, hh = half_mm[2 * p], half_mm[2 * p + 1]
        sure_in = sure_in and ax <= hw - edge_mm and ay <= hh - edge_mm
        sure_out = sure_out or ax > hw + edge_mm or ay > hh + edge_mm
    if sure_in:
        return INTERPOLATED
    return UNSEEN if sure_out else EXACT


@_jit
def lattice_window(h, c0, r0, values, fields, image_fields, geo, lows, highs, nint, orders,
                   exact_box, inside_box, has_inside, off_i, off_j, has_off, shift,
                   has_shift, half_mm, edge_mm, out, state):
    """The lattice at the cells of a window: h (rows, cols) heights (NaN: nodata),
    cell (0, 0) at global (c0, r0); ``geo`` (3, 2): per axis i, j, s the first
    node and intervals per unit; ``lows``/``highs`` (3,): the first and last
    nodes; ``nint`` (3,): intervals; ``orders`` (3,); ``half_mm`` (4,): half
    format (x, y) of the left then the right camera.  Fills out (len(fields), rows,
    cols) at the interpolated cells and state (rows, cols) with INVALID,
    INTERPOLATED, EXACT or UNSEEN.

    As lattice.Window: the node values are first interpolated along i to the
    window's columns (per stencil offset in use, level and node row the window
    reaches), then each cell sums its j × s stencil of those (mj·mh products a
    field instead of mi·mj·mh)."""
    rows, cols = h.shape
    mi, mj, mh = orders[0], orders[1], orders[2]
    ni_off, nj_off = max(mi - 1, 1), max(mj - 1, 1)
    ci, cj = (mi - 1) // 2, (mj - 1) // 2
    nf = fields.size
    gis = np.arange(cols) + float(c0)
    gjs = np.arange(rows) + float(r0)
    box_a, first_a, w_a = _axis_tables(gis, geo[0, 0], geo[0, 1], nint[0] + 1, mi, ni_off)
    box_b, first_b, w_b = _axis_tables(gjs, geo[1, 0], geo[1, 1], nint[1] + 1, mj, nj_off)
    img = np.empty((4, 1))
    flat = out.reshape(out.shape[0], rows * cols)
    ny, nx = values.shape[2], values.shape[3]
    vflat = values.reshape(values.shape[0], values.shape[1] * ny * nx)
    acc = np.empty(max(nf, image_fields.size, 1))
    # the node rows any stencil of the window's rows takes
    blo = first_b[0, 0]
    bhi = first_b[0, 0]
    for o in range(nj_off):
        for jr in range(rows):
            blo = min(blo, first_b[o, jr])
            bhi = max(bhi, first_b[o, jr])
    bhi += mj
    # the shift along i at those node rows, then along j per cell (Window)
    shw = np.zeros((bhi - blo if has_shift else 1, cols))
    if has_shift:
        for brow in range(blo, bhi):
            for ic in range(cols):
                a0 = first_a[ci, ic]
                row = shift[brow, a0] * w_a[ci, ic, 0]
                for c in range(1, mi):
                    row += shift[brow, a0 + c] * w_a[ci, ic, c]
                shw[brow - blo, ic] = row
    # pass 1: each cell's state, and the stencils of those to interpolate
    # (compact: 14 bytes a cell instead of 40; pass 3 makes the weights again from
    # t, the same bits)
    cell_k0 = np.empty((rows, cols), np.int32)
    cell_oi = np.empty((rows, cols), np.int8)
    cell_oj = np.empty((rows, cols), np.int8)
    cell_t = np.empty((rows, cols))
    wk_cell = np.empty(mh)
    used_i = np.zeros(ni_off, np.bool_)
    klo = nint[2] + 1
    khi = 0
    shift_row = np.zeros(cols)
    for jr in range(rows):
        gj = gjs[jr]
        b = box_b[jr]
        in_j = gj >= lows[1] and gj <= highs[1]
        if has_shift:
            # the shift along j, the row's columns at once (each the same sum in the
            # same order as per cell; per cell it was a third of this pass)
            b0 = first_b[cj, jr]
            shift_row[:] = 0.0
            for r in range(mj):
                w = w_b[cj, jr, r]
                for ic in range(cols):
                    shift_row[ic] += w * shw[b0 + r - blo, ic]
        for ic in range(cols):
            hv = h[jr, ic]
            if not np.isfinite(hv):
                state[jr, ic] = INVALID
                continue
            gi = gis[ic]
            s = hv
            if has_shift:
                s = hv + shift_row[ic]
            a = box_a[ic]
            k, tk = _locate(s, geo[2, 0], geo[2, 1], nint[2])
            inside = (s >= lows[2] and s <= highs[2] and gi >= lows[0] and gi <= highs[0]
                      and in_j)
            if not inside or exact_box[k, b, a]:
                state[jr, ic] = EXACT
                continue
            oi = np.int64(off_i[k, b, a]) if has_off else ci
            oj = np.int64(off_j[k, b, a]) if has_off else cj
            k0 = _start(k, mh, nint[2] + 1, (mh - 1) // 2)
            cell_t[jr, ic] = tk - k0
            if not (has_inside and inside_box[k, b, a]):
                _weights(tk - k0, mh, wk_cell)
                _interp(vflat, image_fields, img, 0, first_a[oi, ic], w_a, oi, ic,
                        first_b[oj, jr], w_b, oj, jr, k0, wk_cell, mi, mj, mh, ny, nx, acc)
                st = _format_state(img, half_mm, edge_mm)
                if st != INTERPOLATED:
                    state[jr, ic] = st
                    continue
            state[jr, ic] = INTERPOLATED
            cell_k0[jr, ic] = k0
            cell_oi[jr, ic] = oi
            cell_oj[jr, ic] = oj
            used_i[oi] = True
            klo = min(klo, k0)
            khi = max(khi, k0 + mh)
    if khi <= klo or nf == 0:
        return
    # pass 2: along i, per offset in use, field, level and node row
    nlev = khi - klo
    nrow = bhi - blo
    # (the fields innermost: a cell's stencil reads them together)
    t = np.empty((ni_off, nlev, nrow, cols, nf))
    plane = ny * nx
    for o in range(ni_off):
        if not used_i[o]:
            continue
        for f in range(nf):
            v = vflat[fields[f]]
            for q in range(nlev):
                for r in range(nrow):
                    base = (klo + q) * plane + (blo + r) * nx
                    for ic in range(cols):
                        a0 = base + first_a[o, ic]
                        row = v[a0] * w_a[o, ic, 0]
                        for c in range(1, mi):
                            row += v[a0 + c] * w_a[o, ic, c]
                        t[o, q, r, ic, f] = row
    # pass 3: along j and s per cell (Window.interpolate's order of sums)
    for jr in range(rows):
        for ic in range(cols):
            if state[jr, ic] != INTERPOLATED:
                continue
            oi = np.int64(cell_oi[jr, ic])
            oj = np.int64(cell_oj[jr, ic])
            q0 = np.int64(cell_k0[jr, ic]) - klo
            r0b = first_b[oj, jr] - blo
            tq = cell_t[jr, ic]
            if mh == 2:
                wk_cell[0] = 1.0 - tq
                wk_cell[1] = tq
            else:
                _weights(tq, mh, wk_cell)
            if nf == 3:
                # the DSM's three fields in registers (the same sums, in order)
                t0 = t1 = t2 = 0.0
                for q in range(mh):
                    wq = wk_cell[q]
                    for r in range(mj):
                        w = wq * w_b[oj, jr, r]
                        t0 += t[oi, q0 + q, r0b + r, ic, 0] * w
                        t1 += t[oi, q0 + q, r0b + r, ic, 1] * w
                        t2 += t[oi, q0 + q, r0b + r, ic, 2] * w
                flat[0, jr * cols + ic] = t0
                flat[1, jr * cols + ic] = t1
                flat[2, jr * cols + ic] = t2
                continue
            for f in range(nf):
                acc[f] = 0.0
            for q in range(mh):
                wq = wk_cell[q]
                for r in range(mj):
                    w = wq * w_b[oj, jr, r]
                    for f in range(nf):
                        acc[f] += t[oi, q0 + q, r0b + r, ic, f] * w
            for f in range(nf):
                flat[f, jr * cols + ic] = acc[f]


@_jit
def lattice_points(gi, gj, h, values, fields, geo, lows, highs, nint, orders, off_i,
                   off_j, has_off, shift, has_shift, lattice_order, out):
    """The lattice's interpolation at points (gi, gj, h) (N,) into out (len(fields),
    N); NaN where a stencil node is NaN.  ``lattice_order``: the sums in the order
    of Lattice.interpolate and Lattice.to_s (whose s, rounded the same, puts a
    point on a node plane in the same box: the lattice's own checks lie on such
    planes, and a box next to it may be an exact one whose stencil crosses a kink),
    else in lattice.Window's (the block runner's checks)."""
    mi, mj, mh = orders[0], orders[1], orders[2]
    ni_off, nj_off = max(mi - 1, 1), max(mj - 1, 1)
    ci, cj = (mi - 1) // 2, (mj - 1) // 2
    wk = np.empty(mh)
    ny, nx = values.shape[2], values.shape[3]
    vflat = values.reshape(values.shape[0], values.shape[1] * ny * nx)
    acc = np.empty(max(fields.size, 1))
    for n in range(gi.size):
        box_a, first_a, w_a = _axis_tables(gi[n:n + 1], geo[0, 0], geo[0, 1], nint[0] + 1,
                                           mi, ni_off)
        box_b, first_b, w_b = _axis_tables(gj[n:n + 1], geo[1, 0], geo[1, 1], nint[1] + 1,
                                           mj, nj_off)
        s = h[n]
        if has_shift:
            a0, b0 = first_a[ci, 0], first_b[cj, 0]
            if lattice_order:
                for r in range(mj):
                    for c in range(mi):
                        s += shift[b0 + r, a0 + c] * (w_b[cj, 0, r] * w_a[ci, 0, c])
            else:
                s = h[n] + _shift_at(shift, a0, w_a[ci, 0], b0, w_b[cj, 0], mi, mj)
        a, b = box_a[0], box_b[0]
        k, tk = _locate(s, geo[2, 0], geo[2, 1], nint[2])
        oi = np.int64(off_i[k, b, a]) if has_off else ci
        oj = np.int64(off_j[k, b, a]) if has_off else cj
        k0 = _start(k, mh, nint[2] + 1, (mh - 1) // 2)
        _weights(tk - k0, mh, wk)
        if not lattice_order:
            _interp(vflat, fields, out, n, first_a[oi, 0], w_a, oi, 0, first_b[oj, 0],
                    w_b, oj, 0, k0, wk, mi, mj, mh, ny, nx, acc)
            continue
        a0, b0 = first_a[oi, 0], first_b[oj, 0]
        for f in range(fields.size):
            v = vflat[fields[f]]
            total = 0.0
            for q in range(mh):
                for r in range(mj):
                    w_qr = wk[q] * w_b[oj, 0, r]
                    base = ((k0 + q) * ny + b0 + r) * nx + a0
                    for c in range(mi):
                        total += v[base + c] * (w_qr * w_a[oi, 0, c])
            out[f, n] = total


#: kink_points sums this many fields per pass over a stencil (in registers)
KINK_LANES = 12


@_jit
def kink_points(gi, gj, h, columns, nf, node_index, box, geo, nint, orders, off_i,
                off_j, has_off, shift, has_shift, out):
    """kinks.py's linearized lattice at points (gi, gj, h) (N,): the first ``nf``
    columns of ``columns`` (M, KINK_LANES·k: the fields wanted, node-major, padded;
    KinkModel.columns) through ``node_index`` (node -> row, −1: none) with the
    lattice's stencils in Lattice.interpolate's order of sums (as
    :func:`lattice_points` with lattice_order) into out (nf, N), left as it is (NaN)
    where the point's box is not in ``box``.  Nothing is allocated per point
    (lattice_points' tables cost ~1 µs a point); each field's sum is its own chain,
    KINK_LANES of them at a time over a node's contiguous row (the processor
    overlaps them: 11 fields in 3 passes of 4 were 1.5× slower)."""
    mi, mj, mh = orders[0], orders[1], orders[2]
    ci, cj = (mi - 1) // 2, (mj - 1) // 2
    wa, wb, wk = np.empty(mi), np.empty(mj), np.empty(mh)
    ny, nx = nint[1] + 1, nint[0] + 1
    cols = np.empty(mh * mj * mi, np.int64)
    wts = np.empty(mh * mj * mi)
    # (the lanes' index constant: columns[row, f0 + l] with f0 a variable was 1.7×
    # slower, its bounds and sign checks not folded away)
    groups = columns.shape[1] // KINK_LANES
    lanes = columns.reshape(columns.shape[0], groups, KINK_LANES)
    for n in range(gi.size):
        ka, ta = _locate(gi[n], geo[0, 0], geo[0, 1], nint[0])
        kb, tb = _locate(gj[n], geo[1, 0], geo[1, 1], nint[1])
        s = h[n]
        a0 = b0 = -1
        if has_shift:
            a0 = _start(ka, mi, nx, ci)
            b0 = _start(kb, mj, ny, cj)
            _weights(ta - a0, mi, wa)
            _weights(tb - b0, mj, wb)
            for r in range(mj):
                for c in range(mi):
                    s += shift[b0 + r, a0 + c] * (wb[r] * wa[c])
        k, tk = _locate(s, geo[2, 0], geo[2, 1], nint[2])
        if not box[k, kb, ka]:
            continue
        oi = np.int64(off_i[k, kb, ka]) if has_off else ci
        oj = np.int64(off_j[k, kb, ka]) if has_off else cj
        a1 = _start(ka, mi, nx, oi)
        b1 = _start(kb, mj, ny, oj)
        if not has_shift or a1 != a0:
            _weights(ta - a1, mi, wa)
        if not has_shift or b1 != b0:
            _weights(tb - b1, mj, wb)
        a0, b0 = a1, b1
        k0 = _start(k, mh, nint[2] + 1, (mh - 1) // 2)
        _weights(tk - k0, mh, wk)
        m = 0
        missing = False
        for q in range(mh):
            for r in range(mj):
                w_qr = wk[q] * wb[r]
                base = ((k0 + q) * ny + b0 + r) * nx + a0
                for c in range(mi):
                    col = node_index[base + c]
                    missing = missing or col < 0
                    cols[m] = col
                    wts[m] = w_qr * wa[c]
                    m += 1
        if missing:
            continue
        for g in range(groups):
            t0 = t1 = t2 = t3 = t4 = t5 = t6 = t7 = t8 = t9 = t10 = t11 = 0.0
            for p in range(m):
                row = cols[p]
                w = wts[p]
                t0 += lanes[row, g, 0] * w
                t1 += lanes[row, g, 1] * w
                t2 += lanes[row, g, 2] * w
                t3 += lanes[row, g, 3] * w
                t4 += lanes[row, g, 4] * w
                t5 += lanes[row, g, 5] * w
                t6 += lanes[row, g, 6] * w
                t7 += lanes[row, g, 7] * w
                t8 += lanes[row, g, 8] * w
                t9 += lanes[row, g, 9] * w
                t10 += lanes[row, g, 10] * w
                t11 += lanes[row, g, 11] * w
            f0 = g * KINK_LANES
            _put(out, f0, n, nf, t0, t1, t2, t3, t4, t5, t6, t7, t8, t9, t10, t11)


@_inline
def _table_u(r, inv_cell, first, after, alpha, beta):
    """kinks.radial_factor of one radius r (mm) through a monotone radial table's
    look-up (RadialTableDistortion.scale_grid; _scale_grid's operations, in its
    order): u = (r·scale)/r − 1, and False where undistort's grid path would not
    serve (r_d not finite and > 0, scale < 0)."""
    rd = math.sqrt(r * r + 0.0)              # (undistort(r, 0): √(x² + y²))
    if not (rd > 0.0 and rd < np.inf):
        return 0.0, False
    c = int(rd * inv_cell)
    c = min(max(c, 0), first.size - 1)      # (np.take mode="clip")
    seg = first[c]
    if rd >= after[c]:
        seg += 1
    scale = beta[seg]
    scale /= rd
    scale += alpha[seg]
    if not scale >= 0.0:
        return 0.0, False
    return (r * scale) / r - 1.0, True


@_jit
def kink_combine(v, n, inv_cell, first_l, after_l, alpha_l, beta_l, first_r, after_r,
                 alpha_r, beta_r, out):
    """kinks.evaluate's last step, compiled: from kink_points' rows v (3n + 2, N) in
    kinks.evaluate's layout (n fields H, their A_left, A_right interleaved, the
    radii r1, r2 in mm) the fields H + (u_left·A_left + u_right·A_right) into out
    (n, N) at the points whose rows are all finite, u through the cameras' radial
    tables (_table_u); the other points are left as they are.  Returns False when
    a point is one that undistort's grid path would not take (the caller then
    does the whole batch in numpy, as that path decides per batch)."""
    nv, npts = v.shape
    for c in range(npts):
        fin = True
        for r in range(nv):
            if not np.isfinite(v[r, c]):
                fin = False
                break
        if not fin:
            continue
        u0, ok0 = _table_u(v[nv - 2, c], inv_cell[0], first_l, after_l, alpha_l, beta_l)
        u1, ok1 = _table_u(v[nv - 1, c], inv_cell[1], first_r, after_r, alpha_r, beta_r)
        if not (ok0 and ok1):
            return False
        for f in range(n):
            out[f, c] = v[f, c] + (u0 * v[n + 2 * f, c] + u1 * v[n + 2 * f + 1, c])
    return True


@_inline
def _put(out, f0, n, nf, t0, t1, t2, t3, t4, t5, t6, t7, t8, t9, t10, t11):
    """out[f0 + l, n] = t_l for the lanes l below nf (kink_points)."""
    out[f0, n] = t0
    for lane, t in ((1, t1), (2, t2), (3, t3), (4, t4), (5, t5), (6, t6), (7, t7), (8, t8),
                    (9, t9), (10, t10), (11, t11)):
        if f0 + lane < nf:
            out[f0 + lane, n] = t


# ---- resampling (resample.py) ------------------------------------------------

@_jit
def _rint(x):
    """Round half to even (np.rint)."""
    f = math.floor(x)
    d = x - f
    if d > 0.5 or (d == 0.5 and f % 2.0 != 0.0):
        f += 1.0
    return int(f)


@_jit
def _gradient(lo_ok, hi_ok, f_lo, f_n, f_hi):
    """The derivative along an axis at a cell from its valid neighbours (resample._taylor):
    central, one-sided, or 0."""
    if lo_ok and hi_ok:
        return 0.5 * (f_hi - f_lo)
    if hi_ok:
        return f_hi - f_n
    if lo_ok:
        return f_n - f_lo
    return 0.0


@_jit
def _taylor(fields, nfield, valid, pi, pj, out):
    """resample._taylor at one point: fields[:nfield] into out; returns ok."""
    rows, cols = valid.shape
    ni = _rint(pi)
    nj = _rint(pj)
    ok = ni >= 0 and ni < cols and nj >= 0 and nj < rows
    ni = min(max(ni, 0), cols - 1)
    nj = min(max(nj, 0), rows - 1)
    ok = ok and valid[nj, ni]
    oi = pi - ni
    oj = pj - nj
    lo_i, hi_i = ni - 1, ni + 1
    lo_j, hi_j = nj - 1, nj + 1
    vli = lo_i >= 0 and valid[nj, max(lo_i, 0)]
    vhi = hi_i < cols and valid[nj, min(hi_i, cols - 1)]
    vlj = lo_j >= 0 and valid[max(lo_j, 0), ni]
    vhj = hi_j < rows and valid[min(hi_j, rows - 1), ni]
    li, hi, lj, hj = max(lo_i, 0), min(hi_i, cols - 1), max(lo_j, 0), min(hi_j, rows - 1)
    for f in range(nfield):
        fn = fields[f, nj, ni]
        v = fn
        v += _gradient(vli, vhi, fields[f, nj, li], fn, fields[f, nj, hi]) * oi
        v += _gradient(vlj, vhj, fields[f, lj, ni], fn, fields[f, hj, ni]) * oj
        out[f] = v
    return ok


@_jit
def _sample(fields, first, nfield, valid, quad, pi, pj, nearest, out):
    """resample.sample at one point: fields[first:first + nfield] into out[:nfield];
    returns ok."""
    rows, cols = valid.shape
    if nearest:
        ni = _rint(pi)
        nj = _rint(pj)
        ok = ni >= 0 and ni < cols and nj >= 0 and nj < rows
        ni = min(max(ni, 0), cols - 1)
        nj = min(max(nj, 0), rows - 1)
        for f in range(nfield):
            out[f] = fields[first + f, nj, ni]
        return ok and valid[nj, ni]
    i0 = int(math.floor(pi))
    j0 = int(math.floor(pj))
    inside = i0 >= 0 and i0 < cols - 1 and j0 >= 0 and j0 < rows - 1
    i0c = min(max(i0, 0), max(cols - 2, 0))
    j0c = min(max(j0, 0), max(rows - 2, 0))
    if inside and quad[j0c, i0c]:
        fi = pi - i0c
        fj = pj - j0c
        for f in range(nfield):
            g = fields[first + f]
            f00, f01 = g[j0c, i0c], g[j0c, i0c + 1]
            f10, f11 = g[j0c + 1, i0c], g[j0c + 1, i0c + 1]
            top = f00 + (f01 - f00) * fi
            bot = f10 + (f11 - f10) * fi
            out[f] = top + (bot - top) * fj
        return True
    return _taylor(fields[first:], nfield, valid, pi, pj, out)


@_inline
def _corner(quad, cols, rows, pi, pj):
    """Flat index of the bilinear stencil's first corner of p, −1 when p has no full
    stencil (resample.sample: outside, or next to an invalid cell), and the
    corner's column and row (so that no caller divides the index, once per
    iteration)."""
    i0 = int(math.floor(pi))
    j0 = int(math.floor(pj))
    if i0 >= 0 and i0 < cols - 1 and j0 >= 0 and j0 < rows - 1 and quad[j0 * cols + i0]:
        return j0 * cols + i0, i0, j0
    return -1, i0, j0


@_jit
def resample_window(fields, valid, quad, wc0, wr0, nc, nr, nearest, tolerance, max_iter,
                    enu, radii, geoid_m, dsm, bands, de, dn, du, extent):
    """The output cells of a window (resample.inverse_map, resample.sample,
    blocks._enu_of_shift).  ``fields`` (nf, rows, cols): height, di, dj, dh, then
    the CORRECTIONS fields, on the ``valid`` (corrected) cells of the halo window;
    the output window is rows wr0 … wr0 + nr − 1, columns wc0 … wc0 + nc − 1;
    ``enu`` (4, 2, 2): the bilinear coefficients of the ENU metres per cell, ``radii``
    (2,) the mean radii (m) east and north.  Fills dsm (nr, nc) (NaN where not
    corrected), bands (nf − 4, nr, nc), de, dn, du (nr, nc) and extent (6,): the
    smallest and largest p (i, j) that converged, then the largest |du| and
    de² + dn² of the output cells (the block's statistics: numpy's hypot over the
    cells afterwards was 5 % of a block).  Returns (the largest number of
    iterations, cells without a resampled value)."""
    nf, rows, cols = fields.shape
    nb = nf - 4
    ff = fields.reshape(nf, rows * cols)
    qf = quad.reshape(rows * cols)
    vals = np.empty(max(nf, 2))
    d = np.empty(2)
    it_max = 1
    failed = 0
    inv_u = 1.0 / max(nc - 1, 1)
    inv_v = 1.0 / max(nr - 1, 1)
    extent[0] = np.inf
    extent[1] = np.inf
    extent[2] = -np.inf
    extent[3] = -np.inf
    extent[4] = 0.0
    extent[5] = 0.0
    erow = np.empty((4, nc))
    for oj in range(nr):
        # the ENU metres per cell along the row (each the per-cell formula of
        # blocks._enu_of_shift; a row at once, vectorized: ~5 % of the loop)
        v = oj * inv_v
        for oi in range(nc):
            u = oi * inv_u
            uv = u * v
            erow[0, oi] = enu[0, 0, 0] + enu[1, 0, 0] * u + enu[2, 0, 0] * v + enu[3, 0, 0] * uv
            erow[1, oi] = enu[0, 0, 1] + enu[1, 0, 1] * u + enu[2, 0, 1] * v + enu[3, 0, 1] * uv
            erow[2, oi] = enu[0, 1, 0] + enu[1, 1, 0] * u + enu[2, 1, 0] * v + enu[3, 1, 0] * uv
            erow[3, oi] = enu[0, 1, 1] + enu[1, 1, 1] * u + enu[2, 1, 1] * v + enu[3, 1, 1] * uv
        for oi in range(nc):
            qj = oj + wr0
            qi = oi + wc0
            if not valid[qj, qi]:
                continue
            # the fixed point p = q − dH(p), p₀ = q (a cell centre: dH exactly)
            pi = float(qi)
            pj = float(qj)
            ok = True
            it = 0
            d0 = ff[1, qj * cols + qi]
            d1 = ff[2, qj * cols + qi]
            good = True
            while True:
                it += 1
                ni = qi - d0
                nj = qj - d1
                step = max(abs(ni - pi), abs(nj - pj))
                if not good or not np.isfinite(step):
                    ok = False
                    break
                pi = ni
                pj = nj
                if step < tolerance:
                    break
                if it >= max_iter:
                    ok = False
                    break
                c, ci0, cj0 = _corner(qf, cols, rows, pi, pj)
                if c >= 0:
                    fi = pi - ci0
                    fj = pj - cj0
                    for f in range(2):
                        g = ff[1 + f]
                        top = g[c] + (g[c + 1] - g[c]) * fi
                        bot = g[c + cols] + (g[c + cols + 1] - g[c + cols]) * fi
                        d[f] = top + (bot - top) * fj
                    good = True
                else:
                    good = _taylor(fields[1:3], 2, valid, pi, pj, d)
                d0 = d[0]
                d1 = d[1]
            if it > it_max:
                it_max = it
            if ok:
                if pi < extent[0]:
                    extent[0] = pi
                if pj < extent[1]:
                    extent[1] = pj
                if pi > extent[2]:
                    extent[2] = pi
                if pj > extent[3]:
                    extent[3] = pj
                c, ci0, cj0 = (-1, 0, 0) if nearest else _corner(qf, cols, rows, pi, pj)
                if c >= 0:
                    fi = pi - ci0
                    fj = pj - cj0
                    for f in range(nf):
                        if f == 1 or f == 2:
                            continue
                        g = ff[f]
                        top = g[c] + (g[c + 1] - g[c]) * fi
                        bot = g[c + cols] + (g[c + cols + 1] - g[c + cols]) * fi
                        vals[f] = top + (bot - top) * fj
                    ok = True
                else:
                    ok = _sample(fields, 0, nf, valid, quad, pi, pj, nearest, vals)
                hp = vals[0]
                dhp = vals[3]
                ok = ok and np.isfinite(hp) and np.isfinite(dhp)
            if not ok:
                failed += 1
                continue
            dsm[oj, oi] = hp + dhp
            for f in range(nb):
                bands[f, oj, oi] = vals[4 + f]
            # ENU of the shift q − p and dh (blocks._enu_of_shift)
            e00 = erow[0, oi]
            e01 = erow[1, oi]
            e10 = erow[2, oi]
            e11 = erow[3, oi]
            di = qi - pi
            dj = qj - pj
            he = hp + geoid_m
            a = (e00 * di + e01 * dj) * (1.0 + he / radii[0])
            b = (e10 * di + e11 * dj) * (1.0 + he / radii[1])
            de[oj, oi] = a
            dn[oj, oi] = b
            up = dhp - 0.5 * (a * a / (radii[0] + he) + b * b / (radii[1] + he))
            du[oj, oi] = up
            extent[4] = max(extent[4], abs(up))
            extent[5] = max(extent[5], a * a + b * b)
    return it_max, failed


@_jit
def tile_reduce(data, has_nodata, nodata, tile, lo, hi):
    """heights._reduce in one pass: per tile of T × T cells of ``data`` (a window whose
    first cell is a tile corner; float32 or float64, taken as float64) the lowest
    and highest valid value into lo, hi (rows of tiles, columns of tiles; they must
    hold +inf and −inf; left so where a tile has no valid cell); valid: finite and,
    when ``has_nodata``, not ``nodata``.  Returns the count of valid cells."""
    rows, cols = data.shape
    n = 0
    for r in range(rows):
        tr = r // tile
        for c in range(cols):
            v = np.float64(data[r, c])
            if not np.isfinite(v) or (has_nodata and v == nodata):
                continue
            tc = c // tile
            if v < lo[tr, tc]:
                lo[tr, tc] = v
            if v > hi[tr, tc]:
                hi[tr, tc] = v
            n += 1
    return n


@_jit
def sum_squares(a):
    """Σ a² over the finite values of a (2D), compensated (Neumaier) and in one fixed
    order: the same whatever thread or alignment (math.fsum's role in the numpy
    code, to ~1 ulp of it)."""
    total = 0.0
    comp = 0.0
    rows, cols = a.shape
    for r in range(rows):
        for c in range(cols):
            v = a[r, c]
            if np.isfinite(v):
                x = v * v
                t = total + x
                if abs(total) >= abs(x):
                    comp += (total - t) + x
                else:
                    comp += (x - t) + total
                total = t
    return total + comp


@_jit
def _lagrange4(t, w):
    """Cubic Lagrange weights on nodes 0..3 at t into w (grid._lagrange4, same
    products in the same order)."""
    w[0] = -(t - 1) * (t - 2) * (t - 3) / 6
    w[1] = t * (t - 2) * (t - 3) / 2
    w[2] = -t * (t - 1) * (t - 3) / 2
    w[3] = t * (t - 1) * (t - 2) / 6


@_jit
def interp2(values, u0, du, v0, dv, nu, nv, u, v, out, ok):
    """grid._Interp2 at points (u, v) (N,): bicubic Lagrange of ``values`` (nf,
    nv·nu) on the regular nodes u0 + a·du, v0 + b·dv into out (nf, N); ok[n] False
    (out meaningless) outside the nodes."""
    nf = values.shape[0]
    wu = np.empty(4)
    wv = np.empty(4)
    row = np.empty(nf)
    for n in range(u.size):
        tu = (u[n] - u0) / du
        tv = (v[n] - v0) / dv
        inside = tu >= 0 and tu <= nu - 1 and tv >= 0 and tv <= nv - 1
        ok[n] = inside
        if not inside:
            tu = 0.0
            tv = 0.0
        a0 = min(max(int(math.floor(tu)) - 1, 0), nu - 4)
        b0 = min(max(int(math.floor(tv)) - 1, 0), nv - 4)
        _lagrange4(tu - a0, wu)
        _lagrange4(tv - b0, wv)
        base = b0 * nu + a0
        for f in range(nf):
            out[f, n] = 0.0
        for r in range(4):
            for f in range(nf):
                row[f] = 0.0
            for c in range(4):
                for f in range(nf):
                    row[f] += values[f, base + r * nu + c] * wu[c]
            for f in range(nf):
                out[f, n] += row[f] * wv[r]


@_jit
def box_ranges(v, k, b, a, orders, off_i, off_j, has_off, vmin, vmax):
    """Per box (k, b, a) (N,) the smallest and largest node value of ``v`` (nz, ny, nx)
    over the box's stencil (lattice._stencil_reduce with the box's offsets, centred
    along h) into vmin, vmax (N,); a NaN node gives −inf and +inf."""
    nz, ny, nx = v.shape
    mi, mj, mh = orders[0], orders[1], orders[2]
    ci, cj = (mi - 1) // 2, (mj - 1) // 2
    for n in range(k.size):
        oi = np.int64(off_i[k[n], b[n], a[n]]) if has_off else ci
        oj = np.int64(off_j[k[n], b[n], a[n]]) if has_off else cj
        a0 = _start(a[n], mi, nx, oi)
        b0 = _start(b[n], mj, ny, oj)
        k0 = _start(k[n], mh, nz, (mh - 1) // 2)
        lo = np.inf
        hi = -np.inf
        for q in range(mh):
            for r in range(mj):
                for c in range(mi):
                    x = v[k0 + q, b0 + r, a0 + c]
                    if np.isnan(x):
                        lo = -np.inf
                        hi = np.inf
                    else:
                        lo = min(lo, x)
                        hi = max(hi, x)
        vmin[n] = lo
        vmax[n] = hi

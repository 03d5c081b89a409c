"""The cells across the kinks of a radial distortion table: a lattice linearized in
the image displacement (method.md §3, §4, §9).

A radial table Δr(r) is piecewise linear, so the correction of a DSM cell has a kink
along the circle r = table radius in each photo, and the lattice's boxes that such
a circle crosses cannot be interpolated (lattice.py, 2.).  Corrected one by one,
those cells (~7 % of a large raster) cost as much as all the others.  This module
interpolates them through the structure of the correction instead:

- In back-projection mode the corrected point of a cell P is K(ξ): the intersection
  of the refracted rays through the undistorted image points ξ = x + δ(x), where
  x(P) is the straight back-projection of P (image mm, smooth in P) and δ(x) the
  removal of the lens distortion (the only part that is not smooth; a few µm).
  K is smooth (the corrector with image coordinates ξ and distortion off gives the
  same point to the last bit: tests/test_dsm_kinks.py).
- For a correction field F (cells.FIELDS) write F(P) = H(P) + J(P)·δ(x(P)), with
  J = ∂F/∂ξ (4 columns: x1, y1, x2, y2; central differences of K, step STEP_MM) and
  H = F − J·δ.  H and J are smooth to second order in δ: the kink of H is
  ~ ½ ∂²F/∂ξ² · δ · (change of dδ/dx), µm-sized.
- A radial table moves a point along its radius: δ_p = u_p(r_p)·(x_p − pp_p) in
  photo p, u = r_ideal/r − 1 at the distorted radius r.  So J·δ = u_1·A_1 + u_2·A_2
  with A_p = J_xp·(x_p − pp_x) + J_yp·(y_p − pp_y), smooth too.  At the nodes of the
  lattice's boxes a kink crosses (the nodes of their stencils) H, A_1, A_2 and the
  radii r_1, r_2 are computed once; a cell interpolates them with the lattice's own
  stencils and evaluates u exactly at its interpolated radii (they err by nm; u
  changes by ~1e-6 a mm).
- The bound is checked like the lattice's: every such box is checked at its centre
  and at CHECKS_PER_BOX − 1 random points against exact correction; a box whose
  check fails, whose stencil has a node not corrected, or whose image points are
  not proven inside both formats (lattice._inside_boxes' bound) stays exact.  The
  block runner's sample checks draw from these cells too (blocks.py).

Measured on the bench's Metric Camera pair (4000² cells, tools/bench_dsm.py):
211 k cells of the kinked boxes, largest difference from exact correction 7.7 µm
against 23 mm interpolating them plainly.
"""
import dataclasses

import numpy as np

from . import cells, kernels
from ..correction import correct
from ..geometry import geodesy

__all__ = ["KinkModel", "build", "evaluate", "CHECKS_PER_BOX", "STEP_MM"]

#: the step (mm in the image) of the central differences of K: truncation
#: ~K'''·h²/6 (~1e-5 m/mm), rounding ~(corrector's tolerance)/(2h); either times
#: δ (µm) is far below a µm
STEP_MM = 0.01
#: points checked against exact correction in each linearized box (its centre and
#: random points: the kink runs somewhere through the box)
CHECKS_PER_BOX = 8

_NF = len(cells.FIELDS)
#: the rows of KinkModel.values: H of cells.FIELDS, then A (field, photo), then the
#: radii r1, r2 (mm) of the straight back-projection from the principal points
N_ROWS = 3 * _NF + 2
RADIUS_ROWS = (3 * _NF, 3 * _NF + 1)


def a_row(field, photo):
    """The row of A_photo of ``field`` in KinkModel.values (photo 0 left, 1 right)."""
    return _NF + 2 * field + photo


@dataclasses.dataclass
class KinkModel:
    """The linearized lattice of the kinked boxes: ``values`` (M, N_ROWS) at M nodes
    of the lattice (node-major: a stencil's rows lie together), ``node_index``
    (nz·ny·nx, int64) the row of each node in ``values`` (−1: none), ``box`` (as
    Lattice.exact_box) the boxes interpolated through it."""
    values: np.ndarray
    node_index: np.ndarray
    box: np.ndarray
    _columns: dict = dataclasses.field(default_factory=dict, repr=False, compare=False)

    @property
    def n_boxes(self):
        return int(np.count_nonzero(self.box))

    def columns(self, rows):
        """The rows ``rows`` of ``values`` as kernels.kink_points takes them: (M,
        KINK_LANES·k) contiguous, zero-padded (made once per tuple of rows: the
        blocks all ask the same)."""
        key = tuple(int(r) for r in rows)
        got = self._columns.get(key)
        if got is None:
            lanes = kernels.KINK_LANES
            got = np.zeros((self.values.shape[0], -(-len(key) // lanes) * lanes))
            got[:, :len(key)] = self.values[:, list(key)]
            self._columns[key] = got
        return got


def has_kinks(spec):
    """True when a camera of the pair has a radial distortion table in use."""
    return bool(spec.distortion) and any(
        getattr(c.distortion, "table_radius_mm", None) is not None
        for c in (spec.camera_left, spec.camera_right))


def radial_factor(spec, radii):
    """u (2, N) of the photos at distorted radii (2, N) (mm): the removal of the
    distortion moves an image point by u·(x − principal point) (radial tables: §3),
    so that ξ − x = u·(x − pp)."""
    out = np.empty_like(radii)
    for p, cam in enumerate((spec.camera_left, spec.camera_right)):
        r = radii[p]
        ideal, _, _ = cam.distortion.undistort(r, np.zeros_like(r))
        with np.errstate(invalid="ignore", divide="ignore"):
            out[p] = ideal / r - 1.0
    return out


def _scale_grids(spec):
    """The two cameras' radial-table look-ups for kernels.kink_combine (the
    monotone tables' RadialTableDistortion.scale_grid: inv_cell (2,), then first,
    next, α, β of the left camera and of the right), or None when a camera has no
    such table (radial_factor in numpy then)."""
    grids = [getattr(c.distortion, "scale_grid", lambda: None)()
             for c in (spec.camera_left, spec.camera_right)]
    if any(g is None for g in grids):
        return None
    (il, *left), (ir, *right) = grids
    return (np.array([il, ir]), *left, *right)


def undistort(spec, image):
    """The undistorted image points ξ (4, N) (mm) of image points (4, N): x1, y1
    (left), x2, y2 (right), as the corrector removes the distortion (§3)."""
    out = np.empty_like(image)
    for p, cam in enumerate((spec.camera_left, spec.camera_right)):
        px, py = cam.principal_point_mm
        u, v, _ = cam.distortion.undistort(image[2 * p] - px, image[2 * p + 1] - py)
        out[2 * p] = u + px
        out[2 * p + 1] = v + py
    return out


def _image_mode(spec, grid, xi, ecef, lon, lat):
    """cells.FIELDS of the points corrected from the undistorted image points ξ
    (4, N) with the distortion off, relative to the uncorrected points ``ecef`` (N, 3)
    at (lon, lat) (deg): (7, N), NaN where rejected."""
    opt = dataclasses.replace(spec.options(), distortion=False)
    res = correct.correct_pair(spec.left, spec.right, spec.camera_left, spec.camera_right,
                               opt, image=tuple(xi))
    after = res["after"]
    with np.errstate(invalid="ignore"):                     # (NaN where rejected)
        ia, ja, ha = grid.from_ecef(after)
    i0, j0, h0 = grid.from_ecef(ecef)
    basis = geodesy.enu_basis(lon, lat)                     # (N, 3, 3): columns E, N, U
    d_enu = np.einsum("nij,ni->nj", basis, after - ecef)
    out = np.stack([ia - i0, ja - j0, ha - h0, d_enu[:, 0], d_enu[:, 1], d_enu[:, 2],
                    res["miss_after"]])
    out[:, ~res["ok"]] = np.nan
    return out


def _jacobian(spec, grid, xi, ecef, workers=1):
    """∂F/∂ξ (7, 4, N) by central differences of K at ξ (4, N) (STEP_MM); the eight
    corrections on ``workers`` threads."""
    lon, lat, _ = geodesy.ecef_to_geodetic(ecef)

    def side(ks):
        k, sign = divmod(ks, 2)
        moved = xi.copy()
        moved[k] += STEP_MM if sign == 0 else -STEP_MM
        return _image_mode(spec, grid, moved, ecef, lon, lat)

    if workers > 1:
        import concurrent.futures

        with concurrent.futures.ThreadPoolExecutor(max_workers=workers) as pool:
            sides = list(pool.map(side, range(8)))
    else:
        sides = [side(ks) for ks in range(8)]
    out = np.empty((_NF, 4, xi.shape[1]))
    for k in range(4):
        out[:, k] = (sides[2 * k] - sides[2 * k + 1]) * (0.5 / STEP_MM)
    return out


def _box_points(lat, boxes, rng):
    """Per box (flat indices into exact_box), its centre and CHECKS_PER_BOX − 1 random
    points in it: (i, j, h) arrays (boxes · CHECKS_PER_BOX,) and the box of each."""
    k, b, a = np.unravel_index(boxes, lat.exact_box.shape)
    n = CHECKS_PER_BOX
    t = rng.uniform(0.0, 1.0, (3, boxes.size, n))
    t[:, :, 0] = 0.5
    t = t.reshape(3, -1)
    kk, bb, aa = (np.repeat(x, n) for x in (k, b, a))
    ci = lat.i_nodes[aa] + t[0] * (lat.i_nodes[aa + 1] - lat.i_nodes[aa])
    cj = lat.j_nodes[bb] + t[1] * (lat.j_nodes[bb + 1] - lat.j_nodes[bb])
    cs = lat.h_nodes[kk] + t[2] * (lat.h_nodes[kk + 1] - lat.h_nodes[kk])
    ch = 2 * cs - lat.to_s(ci, cj, cs)                       # s -> h
    return ci, cj, ch, np.repeat(boxes, n)


def build(lat, spec, grid, accuracy_m, workers=1, seed=0):
    """The KinkModel of a lattice whose exact boxes are settled (build_lattice), or
    None (no radial table, no candidate box).  Candidates: the exact boxes where
    cells may land (``lat.occupied``; all when None).  Returns (model or None, exact
    corrections made, largest difference found in the boxes it linearizes)."""
    from . import lattice as lattice_mod

    if accuracy_m <= 0 or not has_kinks(spec):
        return None, 0, 0.0
    cand = lat.exact_box.copy()
    if lat.occupied is not None:
        cand &= lat.occupied
    if not np.any(cand):
        return None, 0, 0.0
    need = lattice_mod._stencil_nodes(lat, cand)
    sel = np.flatnonzero(need.reshape(-1))
    nz, ny, nx = need.shape
    flat = lat.values.reshape(lat.values.shape[0], -1)
    image = flat[_NF:_NF + 4, sel]
    fields = flat[:_NF, sel].copy()
    n_corr = 0
    # the nodes not corrected yet (back-projection mode) whose image points exist
    todo = np.flatnonzero(~np.all(np.isfinite(fields), axis=0)
                          & np.all(np.isfinite(image), axis=0))
    k, b, a = np.unravel_index(sel, (nz, ny, nx))
    ii, jj = lat.i_nodes[a], lat.j_nodes[b]
    hh = lat.h_nodes[k] - (lat.shift[b, a] if lat.shift is not None else 0.0)
    ecef = grid.to_ecef(ii, jj, hh)
    if todo.size:
        _, _, ex = cells.exact_corrections(spec, grid, ii[todo], jj[todo], hh[todo],
                                           ecef[todo], workers)
        fields[:, todo] = ex
        n_corr += todo.size
    values = np.full((N_ROWS, sel.size), np.nan)
    good = np.flatnonzero(np.all(np.isfinite(fields), axis=0)
                          & np.all(np.isfinite(image), axis=0))
    if good.size:
        img = image[:, good]
        xi = undistort(spec, img)
        jac = _jacobian(spec, grid, xi, ecef[good], workers)
        n_corr += 8 * good.size
        # miss_after is a distance, not smooth where it nears 0: interpolated plainly
        # (linearized it erred by 8.8 mm on the bench's cells of these boxes, plainly
        # 3.6 mm, with a 129² lattice; it is not among the checked fields, as in the
        # plain lattice)
        jac[cells.FIELDS.index("miss_after")] = 0.0
        # J·δ with δ = u·(x − pp) per photo: u_left·A_left + u_right·A_right,
        # A_p = J_xp·(x_p − pp_x) + J_yp·(y_p − pp_y)
        radii = np.empty((2, good.size))
        h = fields[:, good].copy()
        for p, cam in enumerate((spec.camera_left, spec.camera_right)):
            dx = img[2 * p] - cam.principal_point_mm[0]
            dy = img[2 * p + 1] - cam.principal_point_mm[1]
            radii[p] = np.hypot(dx, dy)
            values[np.array([a_row(f, p) for f in range(_NF)])[:, None], good[None]] = \
                jac[:, 2 * p] * dx + jac[:, 2 * p + 1] * dy
        u = radial_factor(spec, radii)
        for p in range(2):
            h -= u[p] * values[[a_row(f, p) for f in range(_NF)]][:, good]
        values[:_NF, good] = h
        values[RADIUS_ROWS[0]:, good] = radii
    node_index = np.full(nz * ny * nx, -1, np.int64)
    node_index[sel] = np.arange(sel.size)
    model = KinkModel(np.ascontiguousarray(values.T), node_index, cand.copy())
    # the boxes whose stencil nodes all have values and whose image points are
    # proven inside both formats
    boxes = np.flatnonzero(cand.reshape(-1))
    ok = np.ones(boxes.size, bool)
    node_ok = np.all(np.isfinite(values), axis=0)
    lam = lat.lebesgue()
    cams = (spec.camera_left, spec.camera_right)
    for off in lat.offsets() if lat.off is not None else [(None, None)]:
        k3 = np.unravel_index(boxes, cand.shape)
        mine = (np.ones(boxes.size, bool) if lat.off is None else
                (lat.off[0][k3] == off[0]) & (lat.off[1][k3] == off[1]))
        if not np.any(mine):
            continue
        idx = lattice_mod._stencil_index(lat, boxes[mine], off)       # (n, nodes)
        col = node_index[idx]
        sub = np.all(col >= 0, axis=1)
        sub[sub] = np.all(node_ok[col[sub]], axis=1)
        for f, (cam, axis) in enumerate(((cams[0], 0), (cams[0], 1), (cams[1], 0),
                                         (cams[1], 1))):
            v = image[f][np.where(col >= 0, col, 0)]
            sub &= lattice_mod.proven_inside(v.min(axis=1), v.max(axis=1), lam,
                                             0.5 * cam.format_mm[axis] - lattice_mod.EDGE_MM)
        ok[np.flatnonzero(mine)] = sub
    model.box.reshape(-1)[boxes[~ok]] = False
    boxes = boxes[ok]
    if not boxes.size:
        return None, n_corr, 0.0
    # the check: CHECKS_PER_BOX points per box against exact correction
    rng = np.random.default_rng(seed + 1)
    ci, cj, ch, owner = _box_points(lat, boxes, rng)
    good, _, ex = cells.exact_corrections(spec, grid, ci, cj, ch, workers=workers)
    n_corr += ci.size
    mine = evaluate(model, lat, spec, ci, cj, ch, range(_NF))
    diff = lattice_mod.difference_m(mine, ex, grid.metres_per_cell())
    fail = ~good | (diff > 0.5 * accuracy_m)
    bad_boxes = np.unique(owner[fail])
    model.box.reshape(-1)[bad_boxes] = False
    kept = diff[~np.isin(owner, bad_boxes)]
    if not np.any(model.box):
        return None, n_corr, 0.0
    return model, n_corr, float(kept.max()) if kept.size else 0.0


def _interpolate_numpy(model, lat, i, j, h, rows):
    """The rows ``rows`` of the model's values at points (i, j, h) (N,): the
    lattice's stencils and order of sums (Lattice.stencil_sums), through
    ``node_index``; NaN where the point's box is not a linearized one."""
    v = model.values[:, list(rows)].T
    missing = np.zeros(np.size(i), bool)

    def take(nodes):
        col = model.node_index[nodes]
        missing[col < 0] = True
        return v[:, np.where(col >= 0, col, 0)]

    out, box = lat.stencil_sums(i, j, h, take, v.shape[0])
    out[:, missing | ~model.box[box]] = np.nan
    return out


def evaluate(model, lat, spec, i, j, h, rows, arrays=None):
    """The corrections ``rows`` (indices of cells.FIELDS) (len(rows), N) of cells
    (i, j) at heights h (N,) by the linearized lattice: H + Σ_k J_k·δ_k at the cells'
    interpolated image points (module docstring); NaN where the cell's box is not
    a linearized one.  ``arrays``: kernels.lattice_arrays of ``lat`` when known."""
    rows = list(rows)
    i, j, h = (np.ascontiguousarray(np.ravel(x), float) for x in (i, j, h))
    want = rows + [a_row(f, p) for f in rows for p in (0, 1)] + list(RADIUS_ROWS)
    if kernels.enabled():
        a = kernels.lattice_arrays(lat) if arrays is None else arrays
        v = np.full((len(want), i.size), np.nan)
        kernels.kink_points(i, j, h, model.columns(want), len(want), model.node_index,
                            np.ascontiguousarray(model.box),
                            a["geo"], a["nint"], a["orders"], a["off_i"], a["off_j"],
                            a["has_off"], a["shift"], a["has_shift"], v)
    else:
        v = _interpolate_numpy(model, lat, i, j, h, want)
    n = len(rows)
    out = np.full((n, i.size), np.nan)
    tables = _scale_grids(spec) if kernels.enabled() else None
    if tables is not None and kernels.kink_combine(v, n, *tables, out):
        return out
    out[:] = np.nan
    fin = np.flatnonzero(np.all(np.isfinite(v), axis=0))
    if fin.size:
        u = radial_factor(spec, v[-2:, fin])
        vals = v[:n, fin]
        for f in range(n):
            vals[f] += u[0] * v[n + 2 * f, fin] + u[1] * v[n + 2 * f + 1, fin]
        out[:, fin] = vals
    return out

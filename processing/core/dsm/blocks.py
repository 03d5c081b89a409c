"""The block runner of the DSM correction: GDAL windows with a halo, computed
serially, in threads on this machine, or on the workers of a Dask cluster.

A block is a window of the raster (``BLOCK`` × ``BLOCK`` cells, aligned with the
output's tiles).  :func:`compute_block` reads the window and a halo of ``job.halo``
cells around it (the resampling looks that far: the largest horizontal shift plus
the interpolation stencil), corrects its valid cells seen by both photos (lattice,
linearized lattice across distortion kinks, or exact: cells.py, lattice.py,
kinks.py), resamples the corrected surface onto the window's cells (resample.py)
and returns the window's output with a sample of its interpolated cells; it
touches no shared state, so blocks run in any order, in any process, and give the
same numbers.  :func:`run_blocks` checks the samples against exact correction,
CHECK_BATCH blocks at a time in the calling thread, and computes a block whose
check fails again with every cell exact.  Memory is a few blocks, whatever the
raster's size (and the height pass's tiles, TileSeeds, up to SEED_MB).
"""
import concurrent.futures
import math
import os
import threading
import weakref
from collections import Counter, OrderedDict
from dataclasses import dataclass

import numpy as np

from . import cells, heights, kernels, kinks, resample
from .lattice import EDGE_MM, IMAGE_FIELDS, difference_m

__all__ = ["BLOCK", "Job", "windows", "compute_block", "run_blocks", "BlockTotals",
           "DaskUnavailable"]

BLOCK = 256
#: real cells checked against exact correction per block (lattice mode)
CHECK_CELLS = 16
#: ... and of its cells interpolated through the linearized lattice (kinks.py)
CHECK_KINK_CELLS = 8
#: the state of a cell interpolated through the linearized lattice (kinks.py), beside
#: kernels' INVALID / INTERPOLATED / EXACT / UNSEEN
LINEARIZED = 4
NOT_SEEN = cells.NOT_SEEN
NO_RESAMPLING = "resampling: no valid cell around the corrected position"
#: the rows of cells.FIELDS the output DSM needs (di, dj, dh)
DSM_ROWS = tuple(cells.FIELDS.index(f) for f in cells.DSM_FIELDS)
#: the rows of the CORRECTIONS bands (d_east, d_north, d_up, miss_after)
BAND_ROWS = tuple(cells.FIELDS.index(f) for f in cells.BAND_FIELDS)

_local = threading.local()


class DaskUnavailable(RuntimeError):
    """DASK_SCHEDULER was given but Dask's distributed client cannot be imported."""


@dataclass
class Job:
    """Everything a block needs (pickles: sent once to each worker)."""
    input_path: str
    band: int
    grid: object                 # grid.RasterGrid
    nodata: object               # the input's nodata value or None
    spec: object                 # cells.CorrectionSpec
    lattice: object              # lattice.Lattice; its exact boxes are corrected per cell
    resampling: str = "bilinear"
    halo: int = 3
    accuracy_m: float = 1e-4     # 0: every cell exact
    overview_step: int = 1       # the report's maps take every n-th cell
    run_id: str = ""             # tells the tile cache of one run from another's
    bands: bool = True           # the CORRECTIONS bands are written (miss_after needed)


def windows(width, height, block=BLOCK):
    """The blocks (col0, row0, ncols, nrows) of a raster, row by row."""
    return [(c, r, min(block, width - c), min(block, height - r))
            for r in range(0, height, block) for c in range(0, width, block)]


def _band(job):
    cache = getattr(_local, "datasets", None)
    if cache is None:
        cache = _local.datasets = {}
    key = (job.input_path, os.getpid())
    ds = cache.get(key)
    if ds is None:
        from osgeo import gdal

        ds = gdal.Open(job.input_path, gdal.GA_ReadOnly)
        if ds is None:
            raise RuntimeError(f"cannot open {job.input_path}")
        cache[key] = ds
    return ds.GetRasterBand(job.band)


#: decoded input tiles kept (MB, per process, shared by its threads): a block's
#: halo reaches into its 8 neighbours' tiles, which would otherwise be decoded again
#: for each neighbour (9 decodes a tile); a few rows of tiles suffice
TILE_CACHE_MB = 64
_tiles = OrderedDict()
_tiles_lock = threading.Lock()
_tiles_bytes = [0]


#: decoded tiles the height pass hands on (MB, per process): the blocks then take them
#: instead of decoding the input a second time (the first SEED_MB of the raster)
SEED_MB = 160
_seeds = {}
_seeds_bytes = [0]


class TileSeeds:
    """The height pass's windows (heights.summarize_band's ``on_window``) cut into the
    BLOCK-aligned tiles of a run, kept for :func:`_tile` until SEED_MB are held."""

    def __init__(self, input_path, band, run_id, width, height):
        self.key = (run_id, str(input_path), band, os.getpid())
        self.width, self.height = width, height

    def __call__(self, c0, r0, data):
        nr, nc = data.shape
        for tr in range(-(-r0 // BLOCK), (r0 + nr) // BLOCK + 1):
            y0, y1 = tr * BLOCK, min((tr + 1) * BLOCK, self.height)
            if y0 >= y1 or y1 > r0 + nr:
                continue
            for tc in range(-(-c0 // BLOCK), (c0 + nc) // BLOCK + 1):
                x0, x1 = tc * BLOCK, min((tc + 1) * BLOCK, self.width)
                if x0 >= x1 or x1 > c0 + nc:
                    continue
                tile = data[y0 - r0:y1 - r0, x0 - c0:x1 - c0].copy()
                with _tiles_lock:
                    if _seeds_bytes[0] + tile.nbytes > SEED_MB * 1e6:
                        return
                    _seeds[self.key + (tc, tr)] = tile
                    _seeds_bytes[0] += tile.nbytes


def _tile(job, tc, tr):
    """The input's cells of the BLOCK-aligned tile (tc, tr) (its dtype), cached."""
    key = (job.run_id, job.input_path, job.band, os.getpid(), tc, tr)
    with _tiles_lock:
        arr = _tiles.get(key)
        if arr is not None:
            _tiles.move_to_end(key)
            return arr
        arr = _seeds.pop(key, None)
        if arr is not None:                  # decoded by the height pass
            _seeds_bytes[0] -= arr.nbytes
            _remember(key, arr)
            return arr
    band = _band(job)
    c0, r0 = tc * BLOCK, tr * BLOCK
    nc = min(BLOCK, job.grid.width - c0)
    nr = min(BLOCK, job.grid.height - r0)
    arr = band.ReadAsArray(c0, r0, nc, nr)
    band.FlushCache()          # GDAL's block cache would keep the whole raster read
    if arr is None:
        raise RuntimeError(f"cannot read {job.input_path} window ({c0}, {r0}, {nc}, {nr})")
    with _tiles_lock:
        _remember(key, arr)
    return arr


def _remember(key, arr):
    """Keep a tile in the cache (the caller holds _tiles_lock)."""
    if key not in _tiles:
        _tiles[key] = arr
        _tiles_bytes[0] += arr.nbytes
    while _tiles_bytes[0] > TILE_CACHE_MB * 1e6 and len(_tiles) > 1:
        _, old = _tiles.popitem(last=False)
        _tiles_bytes[0] -= old.nbytes


def clear_tiles(run_id=None):
    """Forget the cached and seeded tiles of the run ``run_id`` (at its end; None:
    of every run)."""
    with _tiles_lock:
        for store, size in ((_tiles, _tiles_bytes), (_seeds, _seeds_bytes)):
            for key in [k for k in store if run_id is None or k[0] == run_id]:
                size[0] -= store.pop(key).nbytes


def read_window(job, c0, r0, nc, nr):
    """The heights (float64, NaN at nodata) of a window and its valid mask."""
    data = np.empty((nr, nc), np.float64)
    for tr in range(r0 // BLOCK, (r0 + nr - 1) // BLOCK + 1):
        for tc in range(c0 // BLOCK, (c0 + nc - 1) // BLOCK + 1):
            t = _tile(job, tc, tr)
            a0, b0 = tc * BLOCK, tr * BLOCK
            x0, x1 = max(c0, a0), min(c0 + nc, a0 + t.shape[1])
            y0, y1 = max(r0, b0), min(r0 + nr, b0 + t.shape[0])
            data[y0 - r0:y1 - r0, x0 - c0:x1 - c0] = t[y0 - b0:y1 - b0, x0 - a0:x1 - a0]
    valid = heights.valid_cells(data, job.nodata)
    data[~valid] = np.nan
    return data, valid




def _read_halo_window(job, window):
    """The block ``window`` widened by the job's halo within the raster, (col0, row0,
    col1, row1) (end exclusive), and its heights and valid mask (read_window)."""
    c0, r0, nc, nr = window
    h, grid = job.halo, job.grid
    ec0, er0 = max(0, c0 - h), max(0, r0 - h)
    ec1, er1 = min(grid.width, c0 + nc + h), min(grid.height, r0 + nr + h)
    return (ec0, er0, ec1, er1), *read_window(job, ec0, er0, ec1 - ec0, er1 - er0)


def _format_test(spec, img):
    """From interpolated image coordinates (4, N): +1 surely seen by both photos, −1
    surely not, 0 too close to a format edge to tell."""
    sure_in = np.ones(img.shape[1], bool)
    sure_out = np.zeros(img.shape[1], bool)
    for (x, y), cam in (((img[0], img[1]), spec.camera_left),
                        ((img[2], img[3]), spec.camera_right)):
        hw, hh = 0.5 * cam.format_mm[0], 0.5 * cam.format_mm[1]
        ax, ay = np.abs(x), np.abs(y)
        sure_in &= (ax <= hw - EDGE_MM) & (ay <= hh - EDGE_MM)
        sure_out |= (ax > hw + EDGE_MM) | (ay > hh + EDGE_MM)
    return np.where(sure_in, 1, np.where(sure_out, -1, 0))


def _correct_cells(job, gi, gj, h, rng, inner, exact_all=False):
    """Corrections (len(FIELDS), N) of valid cells; returns (values, ok, reasons,
    stats, check) with stats = (exact cells, interpolated cells, linearized cells
    (kinks.py)) and check the block's sample check (:func:`_check_of`; None: none).
    ``exact_all``: every cell exact (a block whose check failed).

    Lattice cells (in boxes that are not exact) are interpolated, image coordinates
    included, which tell whether both photos see the cell; the other cells, and
    those within EDGE_MM of a format edge, are transformed and corrected exactly."""
    n = gi.size
    nf = len(cells.FIELDS)
    values = np.full((nf, n), np.nan)
    reasons = Counter()
    if n == 0:
        return values, np.zeros(0, bool), reasons, (0, 0, 0), None
    lat = job.lattice
    unseen = np.zeros(n, bool)
    check = None
    interp = np.zeros(0, np.intp)
    use = np.zeros(n, bool)
    lattice_on = job.accuracy_m > 0 and not exact_all
    if lattice_on:
        c0, r0 = int(gi.min()), int(gj.min())
        plan = lat.window(c0, r0, int(gi.max()) - c0 + 1, int(gj.max()) - r0 + 1,
                          (gj - r0).astype(np.intp), (gi - c0).astype(np.intp), h)
        use = plan.usable
        interp = np.flatnonzero(use)
    # the output DSM needs di, dj, dh; the others serve the CORRECTIONS bands
    fill = list(range(nf)) if job.bands else list(DSM_ROWS)
    if interp.size:
        # the image coordinates only where a box is not surely inside both formats
        if lat.inside_box is not None:
            near = interp[~lat.inside_box[tuple(b[interp] for b in plan.box)]]
        else:
            near = interp
        if near.size:
            img = plan.interpolate(near, range(nf, nf + len(IMAGE_FIELDS)))
            test = _format_test(job.spec, img)
            unseen[near[test < 0]] = True
            use[near[test == 0]] = False
            use[near[test < 0]] = False
            interp = np.flatnonzero(use)
        values[np.ix_(fill, interp)] = plan.interpolate(interp, fill)
    lin = np.zeros(0, np.intp)
    if lattice_on and lat.kinks is not None:
        # the cells of the boxes a distortion kink crosses: the linearized lattice
        cand = np.flatnonzero(~use & ~unseen)
        if cand.size:
            kv = kinks.evaluate(lat.kinks, lat, job.spec, gi[cand], gj[cand], h[cand], fill)
            got = np.all(np.isfinite(kv), axis=0)
            lin = cand[got]
            values[np.ix_(fill, lin)] = kv[:, got]
            use[lin] = True
    if interp.size or lin.size:
        # the bound on real cells: a sample of the block's interpolated cells
        pick = _sample(rng, interp[inner[interp]], lin[inner[lin]])
        if pick.size:
            mine = np.full((nf, pick.size), np.nan)     # (miss_after is not compared)
            plain = ~np.isin(pick, lin)
            if np.any(plain):
                mine[:nf - 1, plain] = plan.interpolate(pick[plain], range(nf - 1))
            if not plain.all():
                p = pick[~plain]
                mine[:nf - 1, ~plain] = kinks.evaluate(lat.kinks, lat, job.spec, gi[p], gj[p],
                                                       h[p], range(nf - 1))
            check = _check_of(gi[pick], gj[pick], h[pick], mine)
    rest = np.flatnonzero(~use & ~unseen)
    ok = use.copy()
    n_exact = 0
    if rest.size:
        oke, why, ex = cells.exact_corrections(job.spec, job.grid, gi[rest], gj[rest],
                                               h[rest])
        values[:, rest] = ex
        ok[rest] = oke
        n_exact = int(np.count_nonzero(oke))
        for text in why[~oke & inner[rest]]:
            reasons[str(text).split(" (")[0]] += 1
    n_unseen = int(np.count_nonzero(unseen & inner))
    if n_unseen:
        reasons[NOT_SEEN.split(" (")[0]] += n_unseen
    return values, ok, reasons, (n_exact, int(interp.size), int(lin.size)), check


def _sample(rng, plain, linearized):
    """The cells a block checks: CHECK_CELLS of its interpolated cells ``plain`` and
    CHECK_KINK_CELLS of its linearized ones (kinks.py), drawn apart so that the few
    linearized cells are always among them."""
    picks = [np.zeros(0, np.intp)]
    for pool, n in ((plain, CHECK_CELLS), (linearized, CHECK_KINK_CELLS)):
        if pool.size:
            picks.append(rng.choice(pool, min(n, pool.size), replace=False))
    return np.concatenate(picks)


def _spread(v, good, sel):
    """``v`` (one value per ``good`` cell) at the cells ``sel`` (a subset of good)."""
    full = np.full(good.size, np.nan)
    full[good] = v
    return full[sel]


def _enu_coefficients(grid, window):
    """The bilinear coefficients (4, 2, 2) of the ENU metres per cell across a window
    (m0, m1 − m0, m2 − m0, m3 − m2 − m1 + m0 of the corners' RasterGrid.enu_per_cell)
    and the mean radii (m) east and north (see :func:`_enu_of_shift`)."""
    c0, r0, nc, nr = window
    ci = np.array([c0, c0 + nc - 1, c0, c0 + nc - 1], float)
    cj = np.array([r0, r0, r0 + nr - 1, r0 + nr - 1], float)
    m, (r_east, r_north) = grid.enu_per_cell(ci, cj)
    c = np.stack([m[0], m[1] - m[0], m[2] - m[0], m[3] - m[2] - m[1] + m[0]])
    return c, (float(r_east.mean()), float(r_north.mean()))


def _enu_of_shift(grid, window, gi, gj, h, di, dj, dh):
    """d_east, d_north, d_up (m, ENU at the uncorrected point) of corrections given as
    the shift (di, dj) (cells) and dh (m) at cells (gi, gj) of ``window`` at raster
    heights h: the grid's ENU metres per cell (RasterGrid.enu_per_cell) at the
    window's corners, bilinear across it (the meridian convergence and the scale
    factor change by ~1e-6 over a block), scaled to the cell's height; d_up = dh
    less the drop of the ellipsoid under the horizontal shift, |d|²/2R (µm)."""
    c0, r0, nc, nr = window
    c, (re_, rn_) = _enu_coefficients(grid, window)
    u = (gi - c0) * (1.0 / max(nc - 1, 1))
    v = (gj - r0) * (1.0 / max(nr - 1, 1))
    uv = u * v
    he = h + grid.geoid_undulation_m

    def entry(a, b):
        return c[0][a, b] + c[1][a, b] * u + c[2][a, b] * v + c[3][a, b] * uv

    de = (entry(0, 0) * di + entry(0, 1) * dj) * (1.0 + he / re_)
    dn = (entry(1, 0) * di + entry(1, 1) * dj) * (1.0 + he / rn_)
    du = dh - 0.5 * (de * de / (re_ + he) + dn * dn / (rn_ + he))
    return de, dn, du


def _check_of(gi, gj, h, mine):
    """A block's sample check, for :class:`_Checks`: cells (gi, gj) (global) at
    heights h and their values (len(FIELDS), N) as the block has them."""
    return {"i": np.asarray(gi, float), "j": np.asarray(gj, float),
            "h": np.asarray(h, float), "mine": mine}


def compute_block(job, window, index=0, exact_all=False):
    """Correct one block (module docstring).  Returns a dict: ``window``, ``index``,
    ``dsm`` (nrows, ncols) float64 (NaN: nodata or rejected), ``bands`` (4, nrows,
    ncols) float32 (d_east, d_north, d_up, miss_after at the output cells; None
    unless ``job.bands``), counts
    ``valid``, ``nodata``, ``rejected``, ``reasons`` (Counter of the rejected
    cells), ``exact`` and ``interpolated`` (cells corrected each way), ``check`` (the
    sample of interpolated cells to check against exact correction, :class:`_Checks`
    does it; None: none) and ``checked_m`` (0 until checked), sums for the statistics
    and ``overview`` (every overview_step-th cell: global row, col, d_east, d_north,
    d_up).  ``exact_all``: every cell corrected exactly (a block whose check failed)."""
    if kernels.enabled():
        return _compute_block_compiled(job, window, index, exact_all)
    c0, r0, nc, nr = window
    grid = job.grid
    h = job.halo
    (ec0, er0, ec1, er1), data, valid = _read_halo_window(job, window)
    jj, ii = np.nonzero(valid)
    inner = (ii >= c0 - ec0) & (ii < c0 - ec0 + nc) & (jj >= r0 - er0) & (jj < r0 - er0 + nr)
    rng = np.random.default_rng(index)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        values, ok, reasons, (n_exact, n_interp, n_lin), check = _correct_cells(
            job, (ii + ec0).astype(float), (jj + er0).astype(float), data[jj, ii], rng, inner,
            exact_all)
        shape = data.shape
        corrected = np.zeros(shape, bool)
        corrected[jj[ok], ii[ok]] = True
        # the window's planes: the height, di, dj, dh, and the bands' rows when written
        rows = list(DSM_ROWS) + (list(BAND_ROWS) if job.bands else [])
        fields = np.full((1 + len(rows),) + shape, np.nan)
        fields[0] = np.where(corrected, data, np.nan)
        flat_ok = (jj * shape[1] + ii)[ok]
        fields[1:].reshape(len(rows), -1)[:, flat_ok] = values[np.ix_(rows, np.flatnonzero(ok))]
        # output cells: the window's cells that were corrected
        win = corrected[r0 - er0:r0 - er0 + nr, c0 - ec0:c0 - ec0 + nc]
        oj, oi = np.nonzero(win)
        qi = (oi + (c0 - ec0)).astype(float)
        qj = (oj + (r0 - er0)).astype(float)
        quad = resample.quads(corrected)
        pi, pj, okm, iterations = resample.inverse_map(fields[1:3], corrected, qi, qj, quad,
                                                       at_cells=True)
        # the stencils must stay inside the window wherever it is not the raster's edge
        if np.any(okm) and (pi[okm].min() < 1.0 and ec0 > 0 or pj[okm].min() < 1.0 and er0 > 0
                            or pi[okm].max() > shape[1] - 2.0 and ec1 < grid.width
                            or pj[okm].max() > shape[0] - 2.0 and er1 < grid.height):
            raise RuntimeError(f"block {window}: the horizontal correction exceeds the halo "
                               f"of {h} cells")
        # the height and dh at the uncorrected positions p (and the bands' fields)
        vals, oks = resample.sample(fields[[0, 3] + list(range(4, fields.shape[0]))],
                                    corrected, pi, pj, job.resampling, quad)
        good = okm & oks & np.all(np.isfinite(vals[:2]), axis=0)
        # the correction at p in ENU (m) for the statistics and the report's maps,
        # from the fixed point's shift q − p and dh (so the same with or without bands)
        de, dn, du = _enu_of_shift(grid, window, oi[good] + c0, oj[good] + r0,
                                   vals[0, good], (qi - pi)[good], (qj - pj)[good],
                                   vals[1, good])
    if not good.all():
        reasons[NO_RESAMPLING] += int(np.count_nonzero(~good))
    dsm = np.full((nr, nc), np.nan)
    out_flat = (oj * nc + oi)[good]
    dsm.reshape(-1)[out_flat] = vals[0, good] + vals[1, good]
    bands = None
    if job.bands:                                   # d_east, d_north, d_up, miss_after
        bands = np.full((4, nr, nc), np.nan, dtype=np.float32)
        bands.reshape(4, -1)[:, out_flat] = vals[2:6, good]
    n_valid = int(np.count_nonzero(valid[r0 - er0:r0 - er0 + nr, c0 - ec0:c0 - ec0 + nc]))
    horiz = np.sqrt(de * de + dn * dn)
    step = job.overview_step
    og, gr, gc = good, oj + r0, oi + c0
    sel = og & (gr % step == 0) & (gc % step == 0)
    return {
        "window": window, "index": index, "dsm": dsm, "bands": bands,
        "valid": n_valid, "nodata": nr * nc - n_valid,
        "corrected": int(np.count_nonzero(good)),
        "rejected": n_valid - int(np.count_nonzero(good)), "reasons": reasons,
        "exact": n_exact, "interpolated": n_interp + n_lin, "linearized": n_lin,
        "check": check, "checked_m": 0.0, "iterations": int(iterations),
        # fsum: exactly rounded, so the same whatever numpy's SIMD path (alignment)
        "sum_d_up2": math.fsum((du * du).tolist()),
        "max_d_up": float(np.abs(du).max()) if du.size else 0.0,
        "max_d_h": float(horiz.max()) if horiz.size else 0.0,
        "overview": np.stack([gr[sel], gc[sel]] + [_spread(v, good, sel) for v in (de, dn, du)]),
    }


_KERNEL_ARGS = weakref.WeakKeyDictionary()
_KERNEL_LOCK = threading.Lock()


def _kernel_lattice(job):
    """kernels.lattice_arrays of the job's lattice and the half formats (mm) of its
    cameras (made once per process and lattice)."""
    lat = job.lattice
    with _KERNEL_LOCK:
        args = _KERNEL_ARGS.get(lat)
        if args is None:
            args = kernels.lattice_arrays(lat)
            cams = (job.spec.camera_left, job.spec.camera_right)
            args["half_mm"] = np.array([0.5 * c.format_mm[a] for c in cams for a in (0, 1)],
                                       float)
            _KERNEL_ARGS[lat] = args
    return args


def _compute_block_compiled(job, window, index, exact_all=False):
    """:func:`compute_block` through the compiled loops (kernels.py): the same steps on
    dense planes of the halo window instead of lists of cells."""
    c0, r0, nc, nr = window
    grid = job.grid
    h = job.halo
    (ec0, er0, ec1, er1), data, valid = _read_halo_window(job, window)
    shape = data.shape
    wc0, wr0 = c0 - ec0, r0 - er0
    inner = np.zeros(shape, bool)
    inner[wr0:wr0 + nr, wc0:wc0 + nc] = True
    nf = len(cells.FIELDS)
    rows = list(DSM_ROWS) + (list(BAND_ROWS) if job.bands else [])
    planes = np.full((1 + len(rows),) + shape, np.nan)
    state = np.where(valid, kernels.EXACT, kernels.INVALID).astype(np.int8)
    flat_state = state.reshape(-1)
    flat_h = data.reshape(-1)
    reasons = Counter()
    pick = np.zeros(0, np.intp)
    check = None
    if job.accuracy_m > 0 and not exact_all:
        a = _kernel_lattice(job)
        kernels.lattice_window(
            data, ec0, er0, a["values"], np.array(rows, np.int64),
            np.arange(nf, nf + len(IMAGE_FIELDS), dtype=np.int64), a["geo"], a["lows"],
            a["highs"], a["nint"], a["orders"], a["exact_box"], a["inside_box"],
            a["has_inside"], a["off_i"], a["off_j"], a["has_off"], a["shift"],
            a["has_shift"], a["half_mm"], EDGE_MM, planes[1:], state)
        if job.lattice.kinks is not None:
            # the cells of the boxes a distortion kink crosses: the linearized lattice
            cand = np.flatnonzero(flat_state == kernels.EXACT)
            if cand.size:
                rj, ri = np.divmod(cand, shape[1])
                kv = kinks.evaluate(job.lattice.kinks, job.lattice, job.spec, ri + float(ec0),
                                    rj + float(er0), flat_h[cand], rows, a)
                got = np.all(np.isfinite(kv), axis=0)
                planes[1:].reshape(len(rows), -1)[:, cand[got]] = kv[:, got]
                flat_state[cand[got]] = LINEARIZED
        # the bound on real cells: a sample of the block's interpolated cells
        pools = [np.flatnonzero((state == s) & inner).astype(np.intp)
                 for s in (kernels.INTERPOLATED, LINEARIZED)]
        if pools[0].size or pools[1].size:
            pick = _sample(np.random.default_rng(index), *pools)

    def exact(sel):
        rj, ri = np.divmod(sel, shape[1])
        return cells.exact_corrections(job.spec, grid, ri + float(ec0), rj + float(er0),
                                       flat_h[sel])

    rest = np.flatnonzero(flat_state == kernels.EXACT)
    oke, why, ex = exact(rest)
    if pick.size:
        pj, pi = np.divmod(pick, shape[1])
        mine = np.full((nf, pick.size), np.nan)         # (miss_after is not compared)
        plain = flat_state[pick] == kernels.INTERPOLATED
        if np.any(plain):
            mine[:nf - 1, plain] = kernels.interpolate(
                job.lattice, pi[plain] + float(ec0), pj[plain] + float(er0),
                flat_h[pick[plain]], range(nf - 1), _kernel_lattice(job), lattice_order=False)
        if not plain.all():
            mine[:nf - 1, ~plain] = kinks.evaluate(
                job.lattice.kinks, job.lattice, job.spec, pi[~plain] + float(ec0),
                pj[~plain] + float(er0), flat_h[pick[~plain]], range(nf - 1),
                _kernel_lattice(job))
        check = _check_of(pi + float(ec0), pj + float(er0), flat_h[pick], mine)
    n_lin = int(np.count_nonzero(flat_state == LINEARIZED))
    n_interp = int(np.count_nonzero(flat_state == kernels.INTERPOLATED)) + n_lin
    n_unseen = int(np.count_nonzero((state == kernels.UNSEEN) & inner))
    if n_unseen:
        reasons[NOT_SEEN.split(" (")[0]] += n_unseen
    corrected = (state == kernels.INTERPOLATED) | (state == LINEARIZED)
    n_exact = int(np.count_nonzero(oke))
    if rest.size:
        planes[1:].reshape(len(rows), -1)[:, rest] = ex[rows]
        corrected.reshape(-1)[rest] = oke
        for text in why[~oke & inner.reshape(-1)[rest]]:
            reasons[str(text).split(" (")[0]] += 1
    planes[0] = np.where(corrected, data, np.nan)
    enu, radii = _enu_coefficients(grid, window)
    dsm = np.full((nr, nc), np.nan)
    nb = len(rows) - 3
    bands = np.full((nb, nr, nc), np.nan)
    de, dn, du = (np.full((nr, nc), np.nan) for _ in range(3))
    extent = np.empty(6)
    iterations, failed = kernels.resample_window(
        planes, corrected, resample.quads(corrected), wc0, wr0, nc, nr,
        job.resampling == "nearest", resample.TOLERANCE_CELLS, resample.MAX_ITERATIONS,
        enu, np.array(radii), grid.geoid_undulation_m, dsm, bands, de, dn, du, extent)
    # the stencils must stay inside the window wherever it is not the raster's edge
    if (extent[0] < 1.0 and ec0 > 0 or extent[1] < 1.0 and er0 > 0
            or extent[2] > shape[1] - 2.0 and ec1 < grid.width
            or extent[3] > shape[0] - 2.0 and er1 < grid.height):
        raise RuntimeError(f"block {window}: the horizontal correction exceeds the halo "
                           f"of {h} cells")
    if failed:
        reasons[NO_RESAMPLING] += int(failed)
    good = np.isfinite(dsm)
    n_good = int(np.count_nonzero(good))
    n_valid = int(np.count_nonzero(valid[wr0:wr0 + nr, wc0:wc0 + nc]))
    step = job.overview_step
    orow = np.flatnonzero((np.arange(nr) + r0) % step == 0)
    ocol = np.flatnonzero((np.arange(nc) + c0) % step == 0)
    sub = good[np.ix_(orow, ocol)]
    sr, sc = np.nonzero(sub)
    gr, gc = orow[sr], ocol[sc]
    return {
        "window": window, "index": index, "dsm": dsm,
        "bands": bands.astype(np.float32) if job.bands else None,
        "valid": n_valid, "nodata": nr * nc - n_valid, "corrected": n_good,
        "rejected": n_valid - n_good, "reasons": reasons,
        "exact": n_exact, "interpolated": n_interp, "linearized": n_lin,
        "check": check, "checked_m": 0.0, "iterations": int(iterations),
        "sum_d_up2": float(kernels.sum_squares(du)),
        "max_d_up": float(extent[4]),
        "max_d_h": math.sqrt(extent[5]),       # (sqrt is monotone: the largest norm)
        "overview": np.stack([(gr + r0).astype(float), (gc + c0).astype(float),
                              de[gr, gc], dn[gr, gc], du[gr, gc]]),
    }


class BlockTotals:
    """Results of the blocks combined in block order (so the sums do not depend on
    the order in which the blocks finished)."""

    def __init__(self):
        self.parts = {}

    def add(self, result):
        keep = {k: v for k, v in result.items() if k not in ("dsm", "bands")}
        self.parts[result["index"]] = keep

    def summary(self):
        parts = [self.parts[k] for k in sorted(self.parts)]
        total = {k: sum(p[k] for p in parts) for k in
                 ("valid", "nodata", "corrected", "rejected", "exact", "interpolated",
                  "linearized")}
        reasons = Counter()
        for p in parts:
            reasons.update(p["reasons"])
        sum2 = math.fsum(p["sum_d_up2"] for p in parts)
        n = total["corrected"]
        total.update(
            reasons=reasons,
            rms_d_up=float(np.sqrt(sum2 / n)) if n else float("nan"),
            max_d_up=max((p["max_d_up"] for p in parts), default=0.0),
            max_d_h=max((p["max_d_h"] for p in parts), default=0.0),
            checked_m=max((p["checked_m"] for p in parts), default=0.0),
            iterations=max((p["iterations"] for p in parts), default=0),
            overview=np.concatenate([p["overview"] for p in parts], axis=1)
            if parts else np.zeros((5, 0)))
        return total


def local_workers():
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
               else (os.cpu_count() or 1))


#: blocks computed ahead of the caller's on_result, besides two per worker: the
#: writer (run.py) compresses FLUSH_BLOCKS = 16 tiles at a time, and with only two
#: per worker in flight the workers stood idle meanwhile (0.6–1 s of the bench's
#: 8 s); each is a result of ≤ 1.5 MB
AHEAD_BLOCKS = 24
#: blocks whose sample checks go to the corrector in one call (a call costs 1–4 ms
#: whatever its size: one per block was ~1 s of the bench's 256 blocks)
CHECK_BATCH = 16


class _Checks:
    """The blocks' sample checks (compute_block's ``check``), CHECK_BATCH blocks at a
    time, in the calling thread, before their results go on to ``on_result``: a
    block whose check fails (a difference over the accuracy, or a checked cell the
    corrector rejects) is computed again with every cell exact; the others get
    ``checked_m``, their largest difference."""

    def __init__(self, job, on_result):
        self.job, self.on_result, self.held = job, on_result, []

    def __call__(self, res):
        if res.get("check") is None:
            self.on_result(res)
            return
        self.held.append(res)
        if len(self.held) >= CHECK_BATCH:
            self.flush()

    def flush(self):
        held, self.held = self.held, []
        if not held:
            return
        checks = [r["check"] for r in held]
        ok, _, ex = cells.exact_corrections(
            self.job.spec, self.job.grid, *(np.concatenate([c[k] for c in checks])
                                            for k in ("i", "j", "h")))
        diff = difference_m(np.concatenate([c["mine"] for c in checks], axis=1), ex,
                            self.job.grid.metres_per_cell())
        start = 0
        for res, c in zip(held, checks):
            part = slice(start, start + c["i"].size)
            start = part.stop
            okc, d = ok[part], diff[part]
            checked = float(d[okc].max()) if np.any(okc) else 0.0
            if checked > self.job.accuracy_m or not okc.all():
                res = compute_block(self.job, res["window"], res["index"], exact_all=True)
            else:
                res["checked_m"] = checked
            res["check"] = None
            self.on_result(res)


def run_blocks(job, blocks, on_result, mode="threads", workers=None, scheduler=None,
               cancelled=lambda: False):
    """Compute ``blocks`` (windows) and hand each result, checked (:class:`_Checks`),
    to ``on_result`` (in the calling thread, in completion order).  ``mode``:
    ``serial``, ``threads`` (this machine's cores, ``workers`` threads) or ``dask``
    (the workers of the Dask distributed scheduler at ``scheduler``, e.g.
    ``tcp://host:8786``, or a distributed.Client).  At most a few blocks per worker
    are in flight, so memory does not grow with the raster.  Returns False when
    ``cancelled()`` stopped it."""
    checks = _Checks(job, on_result)
    if not _run_blocks(job, blocks, checks, mode, workers, scheduler, cancelled):
        return False
    checks.flush()
    return True


def _run_blocks(job, blocks, on_result, mode, workers, scheduler, cancelled):
    if mode == "serial":
        for k, w in enumerate(blocks):
            if cancelled():
                return False
            on_result(compute_block(job, w, k))
        return True
    if mode == "threads":
        n = workers or local_workers()
        with concurrent.futures.ThreadPoolExecutor(max_workers=n,
                                                   initializer=_yield_to_writer) as pool:
            return _pump(lambda k, w: pool.submit(compute_block, job, w, k), blocks,
                         on_result, 2 * n + AHEAD_BLOCKS, cancelled,
                         lambda fs: concurrent.futures.wait(
                             fs, return_when=concurrent.futures.FIRST_COMPLETED)[0])
    if mode == "processes":
        import multiprocessing

        n = workers or local_workers()
        ctx = multiprocessing.get_context("fork")
        with concurrent.futures.ProcessPoolExecutor(max_workers=n, mp_context=ctx,
                                                    initializer=_set_job,
                                                    initargs=(job,)) as pool:
            return _pump(lambda k, w: pool.submit(_compute_with_job, w, k), blocks,
                         on_result, 2 * n + AHEAD_BLOCKS, cancelled,
                         lambda fs: concurrent.futures.wait(
                             fs, return_when=concurrent.futures.FIRST_COMPLETED)[0])
    if mode == "dask":
        return _run_dask(job, blocks, on_result, scheduler, cancelled)
    raise ValueError(f"unknown mode {mode!r} (serial, threads, dask)")


#: how much nicer (Linux thread niceness) the block threads are than the caller's
#: thread, which writes and compresses the output
NICER = 5


def _yield_to_writer():
    """Make the calling block thread NICER than the writer (Linux: niceness is per
    thread; elsewhere nothing): the writer compresses the output, the longest
    chain of the run, while the threads are sure to find work in _pump's queue."""
    try:
        tid = threading.get_native_id()
        os.setpriority(os.PRIO_PROCESS, tid, os.getpriority(os.PRIO_PROCESS, tid) + NICER)
    except (AttributeError, OSError):
        pass


_process_job = []


def _set_job(job):
    _process_job[:] = [job]


def _compute_with_job(window, index):
    return compute_block(_process_job[0], window, index)


def _pump(submit, blocks, on_result, depth, cancelled, wait):
    pending = set()
    todo = list(enumerate(blocks))[::-1]
    try:
        while todo or pending:
            while todo and len(pending) < depth:
                k, w = todo.pop()
                pending.add(submit(k, w))
            done = wait(pending)
            for f in done:
                pending.discard(f)
                on_result(f.result())
            if cancelled():
                return False
        return True
    finally:
        for f in pending:
            f.cancel()


def _run_dask(job, blocks, on_result, scheduler, cancelled):
    try:
        from distributed import Client, wait
    except ImportError:
        raise DaskUnavailable(
            "DASK_SCHEDULER needs Dask's distributed scheduler client: install "
            "python3-distributed (Debian/Ubuntu: apt install python3-dask "
            "python3-distributed; elsewhere pip install 'dask[distributed]')") from None
    own = not hasattr(scheduler, "submit")
    client = Client(scheduler, timeout=30) if own else scheduler
    try:
        n = max(1, sum(client.nthreads().values()))
        job_future = client.scatter(job, broadcast=True)
        return _pump(lambda k, w: client.submit(compute_block, job_future, w, k, pure=False),
                     blocks, on_result, 2 * n, cancelled,
                     lambda fs: wait(fs, return_when="FIRST_COMPLETED").done)
    finally:
        if own:
            client.close()

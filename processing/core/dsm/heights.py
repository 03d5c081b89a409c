"""The height summary of a DSM raster: per tile of T × T cells, the lowest and the
highest valid height (m, the raster's own values), from one pass over the band.

The lattice (lattice.py, method.md §9) needs only the boxes where the raster has
cells: a box column of ~30 × 30 cells spans a few of the lattice's height intervals,
not the raster's whole range.  :func:`summarize_band` reads the band once by GDAL
windows aligned with its blocks (memory: one window, whatever the raster's size)
and gives the raster's height range and this summary; the lattice asks it for the
range of each of its box columns (:meth:`HeightSummary.column_ranges`).

A cell is valid as in the block runner (blocks.read_window): finite and not the
band's nodata value.  No qgis.
"""
import math
import threading

import numpy as np

from . import kernels

__all__ = ["HeightSummary", "summarize_array", "summarize_band", "tile_size", "valid_cells",
           "MAX_TILES"]

#: the summary has at most about this many tiles (8 bytes × 2 each)
MAX_TILES = 1_000_000
#: the smallest tile side (cells)
MIN_TILE = 16
#: cells read per window (about; float64: 8 bytes each)
WINDOW_CELLS = 1_000_000


def tile_size(width, height, max_tiles=MAX_TILES):
    """The tile side T (cells): the smallest power of 2, at least MIN_TILE, for which
    the raster has at most ``max_tiles`` tiles (a power of 2 divides the usual
    GDAL block sizes, so the reading windows stay aligned with both)."""
    t = MIN_TILE
    while math.ceil(width / t) * math.ceil(height / t) > max_tiles:
        t *= 2
    return t


class HeightSummary:
    """``tile`` (T, cells); ``tile_min``, ``tile_max`` (rows of tiles, columns of
    tiles), float64 m, NaN where the tile has no valid cell; tile (r, c) holds the
    cells of rows r·T … r·T + T − 1 and columns c·T … c·T + T − 1 of a raster of
    ``width`` × ``height`` cells; ``h_min``, ``h_max``: the raster's range (NaN:
    no valid cell) and ``n_valid`` its valid cells."""

    def __init__(self, tile, width, height, tile_min, tile_max, n_valid):
        self.tile, self.width, self.height = int(tile), int(width), int(height)
        self.tile_min, self.tile_max = tile_min, tile_max
        self.n_valid = int(n_valid)
        has = np.isfinite(tile_min)
        self.h_min = float(tile_min[has].min()) if np.any(has) else float("nan")
        self.h_max = float(tile_max[has].max()) if np.any(has) else float("nan")

    def column_ranges(self, col_lo, col_hi, row_lo, row_hi):
        """For the columns of boxes ``col_lo[a] … col_hi[a]`` (cell columns) by
        ``row_lo[b] … row_hi[b]`` (cell rows), inclusive, the lowest and highest
        height of the tiles that overlap them: two arrays (len(row_lo),
        len(col_lo)), +inf / −inf where no such tile holds a valid cell."""
        t = self.tile
        ny, nx = self.tile_min.shape
        lo = np.where(np.isfinite(self.tile_min), self.tile_min, np.inf)
        hi = np.where(np.isfinite(self.tile_max), self.tile_max, -np.inf)

        def spans(a, b, n):
            a, b = np.asarray(a, float), np.asarray(b, float)
            first = np.floor(np.minimum(a, b) / t).astype(np.intp)
            last = np.floor(np.maximum(a, b) / t).astype(np.intp)
            return np.clip(first, 0, n - 1), np.clip(last, 0, n - 1)

        c0, c1 = spans(col_lo, col_hi, nx)
        r0, r1 = spans(row_lo, row_hi, ny)
        # separable: over the tile columns of each box column, then over the rows
        lo_c = np.stack([lo[:, a:b + 1].min(axis=1) for a, b in zip(c0, c1)], axis=1)
        hi_c = np.stack([hi[:, a:b + 1].max(axis=1) for a, b in zip(c0, c1)], axis=1)
        lo_b = np.stack([lo_c[a:b + 1].min(axis=0) for a, b in zip(r0, r1)])
        hi_b = np.stack([hi_c[a:b + 1].max(axis=0) for a, b in zip(r0, r1)])
        return lo_b, hi_b


def valid_cells(data, nodata):
    """The valid cells of ``data`` (heights, m): finite and not the band's ``nodata``
    value (None: none).  The one definition, for this summary and the block runner
    (blocks.read_window)."""
    valid = np.isfinite(data)
    if nodata is not None and not np.isnan(nodata):
        valid &= data != nodata
    return valid


def _reduce(data, nodata, tile):
    """Per tile of a window whose first cell is a tile corner: (min, max, valid
    count); min/max NaN where the tile has no valid cell (kernels.tile_reduce when
    compiled and the data are floating point: one pass instead of six, 0.2 s of
    the bench's 16 M cells)."""
    data = np.asarray(data)
    if kernels.enabled() and data.dtype in (np.float32, np.float64) and data.ndim == 2:
        nr, nc = data.shape
        lo = np.full((-(-nr // tile), -(-nc // tile)), np.inf)
        hi = np.full(lo.shape, -np.inf)
        has = nodata is not None and not np.isnan(nodata)
        n = kernels.tile_reduce(data, has, float(nodata) if has else 0.0, int(tile), lo, hi)
        empty = ~np.isfinite(lo)
        lo[empty] = np.nan
        hi[empty] = np.nan
        return lo, hi, int(n)
    data = np.asarray(data, np.float64)
    valid = valid_cells(data, nodata)
    nr, nc = data.shape
    tr, tc = -(-nr // tile), -(-nc // tile)
    out = []
    for fill in (np.inf, -np.inf):
        v = np.where(valid, data, fill)
        if (tr * tile, tc * tile) != (nr, nc):          # a window on the raster's edge
            full = np.full((tr * tile, tc * tile), fill)
            full[:nr, :nc] = v
            v = full
        v = v.reshape(tr, tile, tc, tile)
        out.append(v.min(axis=(1, 3)) if fill > 0 else v.max(axis=(1, 3)))
    lo, hi = out
    empty = ~np.isfinite(lo)
    lo[empty] = np.nan
    hi[empty] = np.nan
    return lo, hi, int(np.count_nonzero(valid))


def summarize_array(data, nodata=None, tile=None):
    """The summary of a 2D array of heights (rows, columns) (tests, small rasters)."""
    h, w = np.shape(data)
    tile = tile_size(w, h) if tile is None else int(tile)
    lo, hi, n = _reduce(data, nodata, tile)
    return HeightSummary(tile, w, h, lo, hi, n)


def _window_side(block, tile, full, target):
    """A window side: a multiple of the tile and of the GDAL block side, about
    ``target`` cells (the whole side when a block spans it; a multiple of the tile
    only when both would make it much longer: GDAL's block cache then serves the
    blocks two windows share)."""
    if block >= full:
        return full
    m = tile * block // math.gcd(tile, block)
    if m > 2 * target:
        m = tile
    return m * max(1, target // m)


def summarize_band(band, nodata=None, tile=None, cancelled=None, on_window=None,
                   second_band=None):
    """One pass over a GDAL band (windows aligned with its blocks and the tiles):
    the :class:`HeightSummary` of its valid cells (``nodata``: the band's nodata
    value or None).  ``cancelled()``: optional, checked between windows (returns
    None when it says so).  ``on_window(col0, row0, data)``: optional, given each
    window read (blocks.TileSeeds keeps them for the blocks; it may be called from
    two threads).  ``second_band()``: optional, another handle on the same band
    (its own dataset: GDAL's are not shared by threads) or None (then one reader),
    for a second thread that reads every other window meanwhile (decoding
    releases the GIL: the bench's pass took 1.1 s on one reader, most of it
    decoding); GDAL's messages in that thread are quiet, its errors raised here."""
    w, h = band.XSize, band.YSize
    tile = tile_size(w, h) if tile is None else int(tile)
    bx, by = band.GetBlockSize()
    bx, by = max(1, bx or 1), max(1, by or 1)
    ww = _window_side(bx, tile, w, 2048)
    wh = _window_side(by, tile, h, max(tile, WINDOW_CELLS // max(ww, 1)))
    ty, tx = -(-h // tile), -(-w // tile)
    lo = np.full((ty, tx), np.nan)
    hi = np.full((ty, tx), np.nan)
    wins = [(c0, r0, min(ww, w - c0), min(wh, h - r0))
            for r0 in range(0, h, wh) for c0 in range(0, w, ww)]
    stop = []                       # a reader's exception, or False when cancelled

    def read(b, part):
        n = 0
        for c0, r0, nc, nr in part:
            if stop or cancelled is not None and cancelled():
                stop.append(False)
                return n
            data = b.ReadAsArray(c0, r0, nc, nr)
            if data is None:
                raise RuntimeError(f"cannot read the window ({c0}, {r0}, {nc}, {nr})")
            if on_window is not None:
                on_window(c0, r0, data)
            a, bb, k = _reduce(data, nodata, tile)
            # windows start at tile corners (their sides are multiples of T)
            lo[r0 // tile:r0 // tile + a.shape[0], c0 // tile:c0 // tile + a.shape[1]] = a
            hi[r0 // tile:r0 // tile + a.shape[0], c0 // tile:c0 // tile + a.shape[1]] = bb
            n += k
        b.FlushCache()            # the pass must not leave the raster in GDAL's cache
        return n

    b2 = second_band() if second_band is not None and len(wins) > 1 else None
    if b2 is None:
        n = read(band, wins)
    else:
        counts = [0]

        def helper():
            from osgeo import gdal

            gdal.PushErrorHandler("CPLQuietErrorHandler")     # (per thread)
            try:
                counts[0] = read(b2, wins[1::2])
            except BaseException as exc:        # noqa: BLE001 (raised in the caller)
                stop.append(exc)
            finally:
                gdal.PopErrorHandler()

        t = threading.Thread(target=helper, daemon=True)
        t.start()
        try:
            n = read(band, wins[0::2])
        except BaseException:
            stop.append(False)
            raise
        finally:
            t.join()
        for exc in stop:
            if isinstance(exc, BaseException):
                raise exc
        n += counts[0]
    if stop:
        return None
    return HeightSummary(tile, w, h, lo, hi, n)

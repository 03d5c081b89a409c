"""Correct a DSM raster file (method.md §9): the whole job on GDAL files, no qgis.

:func:`correct_dsm` opens the input, builds the checked lattice (lattice.py) over
its extent and height range, creates the outputs (GeoTIFF, tiled and compressed,
with the input's grid, CRS and nodata), runs the blocks (blocks.py) and writes
them as they come.  A cancelled or failed run deletes the outputs it began.
"""
import math
import os
import threading
import uuid

import numpy as np

from . import blocks, cells, heights, kernels, kinks
from .grid import RasterGrid
from .lattice import CELLS_PER_NODE, build_lattice

__all__ = ["correct_dsm", "write_raster", "CREATION_OPTIONS", "DsmError", "Cancelled"]

#: GeoTIFF creation options of the outputs (tools/bench_dsm.py gives gdal_translate
#: the same)
CREATION_OPTIONS = ("TILED=YES", "BLOCKXSIZE=256", "BLOCKYSIZE=256", "COMPRESS=DEFLATE",
                    "PREDICTOR=3", "BIGTIFF=IF_SAFER")
#: the outputs are flushed every this many blocks (GDAL caches written tiles up to
#: its cache size, 5 % of the RAM by default)
FLUSH_BLOCKS = 16
#: the report's maps have at most this many cells per side
OVERVIEW_SIDE = 400


class DsmError(ValueError):
    """Bad input (the message names the parameter or file)."""


class Cancelled(RuntimeError):
    """The run was cancelled; its outputs were deleted."""


def _open(path, band):
    from osgeo import gdal

    gdal.PushErrorHandler("CPLQuietErrorHandler")
    try:
        ds = gdal.Open(str(path), gdal.GA_ReadOnly)
    except RuntimeError:
        ds = None
    finally:
        gdal.PopErrorHandler()
    name = os.path.basename(str(path))
    if ds is None:
        raise DsmError(f"INPUT: cannot open {name} as a raster")
    if not 1 <= band <= ds.RasterCount:
        raise DsmError(f"BAND: {name} has no band {band} (it has {ds.RasterCount})")
    gt = ds.GetGeoTransform(can_return_null=True)
    if gt is None:
        raise DsmError(f"INPUT: {name} has no geotransform (not georeferenced)")
    if not ds.GetProjection():
        raise DsmError(f"INPUT: {name} has no CRS; set one before correcting")
    return ds


def _create(path, ds, dtype, nbands, nodata, names=None):
    from osgeo import gdal

    drv = gdal.GetDriverByName("GTiff")
    out = drv.Create(str(path), ds.RasterXSize, ds.RasterYSize, nbands, dtype,
                     list(CREATION_OPTIONS))
    if out is None:
        raise DsmError(f"cannot create {path}: {gdal.GetLastErrorMsg()}")
    out.SetGeoTransform(ds.GetGeoTransform())
    out.SetProjection(ds.GetProjection())
    for b in range(nbands):
        band = out.GetRasterBand(b + 1)
        band.SetNoDataValue(nodata)
        if names:
            band.SetDescription(names[b])
    return out


def write_raster(path, array, geotransform, crs, nodata=-9999.0):
    """Write a 2D array (NaN: nodata) as a float32 GeoTIFF with CREATION_OPTIONS."""
    from osgeo import gdal, osr

    rows, cols = array.shape
    out = gdal.GetDriverByName("GTiff").Create(str(path), cols, rows, 1, gdal.GDT_Float32,
                                               list(CREATION_OPTIONS))
    if out is None:
        raise DsmError(f"cannot create {path}: {gdal.GetLastErrorMsg()}")
    out.SetGeoTransform(tuple(geotransform))
    srs = osr.SpatialReference()
    srs.SetFromUserInput(str(crs))
    out.SetProjection(srs.ExportToWkt())
    band = out.GetRasterBand(1)
    band.SetNoDataValue(nodata)
    band.WriteArray(np.where(np.isfinite(array), array, nodata).astype(np.float32))
    out.FlushCache()
    out = None


def _delete(paths):
    from osgeo import gdal

    for p in paths:
        if p and os.path.exists(p):
            gdal.PushErrorHandler("CPLQuietErrorHandler")
            try:
                gdal.GetDriverByName("GTiff").Delete(p)
            except RuntimeError:
                pass
            finally:
                gdal.PopErrorHandler()
            if os.path.exists(p):
                os.remove(p)


def _prepare(spec, grid):
    """Build, while the height pass reads the input, what the lattice will need and
    does not depend on the heights: the refraction model's tables at the cameras'
    heights (the ray trace, cached by the model: ~0.6 s) and the grid's fast maps
    (RasterGrid.prepare: ~0.35 s, most of it numba loading its cached loops).  A
    failure is left for the corrector to report."""
    try:
        model = spec.options().model
        for photo in (spec.left, spec.right):
            model.evaluator(float(photo.h_m) - spec.geoid_undulation_m)
    except Exception:       # noqa: BLE001 (reported where the corrector meets it)
        pass
    try:
        grid.prepare()
    except Exception:       # noqa: BLE001 (the same, where the grid is first used)
        pass


def correct_dsm(input_path, output_path, spec, band=1, accuracy_m=1e-4,
                resampling="bilinear", corrections_path=None, mode="threads", workers=None,
                scheduler=None, progress=None, cancelled=None, log=None,
                cells_per_node=None):
    """Correct the DSM ``input_path`` (band ``band``, heights in m) for the pair
    ``spec`` (cells.CorrectionSpec; its geoid undulation makes the heights
    ellipsoidal) and write ``output_path`` (and the float32 bands d_east, d_north,
    d_up, miss_after to ``corrections_path`` when given).

    ``accuracy_m``: the bound of the lattice (0: every cell exact); ``resampling``:
    bilinear or nearest; ``mode``/``workers``/``scheduler``: see blocks.run_blocks;
    ``progress(fraction)``, ``cancelled()`` and ``log(text)`` are optional callbacks;
    ``cells_per_node`` overrides lattice.CELLS_PER_NODE (how much sparser than the
    raster the lattice must be to be used).
    Returns a dict of the results (interface.md names) and what the report shows.
    Raises DsmError on bad input and Cancelled when cancelled (outputs deleted)."""
    run_id = uuid.uuid4().hex        # (tells this run's cached tiles from another's)
    try:
        return _correct_dsm(input_path, output_path, spec, band, accuracy_m, resampling,
                            corrections_path, mode, workers, scheduler, progress,
                            cancelled, log, cells_per_node, run_id)
    finally:
        blocks.clear_tiles(run_id)    # (the height pass's tiles too, whatever happened)


def _correct_dsm(input_path, output_path, spec, band, accuracy_m, resampling,
                 corrections_path, mode, workers, scheduler, progress, cancelled, log,
                 cells_per_node, run_id):
    from osgeo import gdal

    from .resample import RESAMPLINGS

    if resampling not in RESAMPLINGS:
        raise DsmError(f"RESAMPLING: {resampling!r} is not one of {', '.join(RESAMPLINGS)}")
    if not accuracy_m >= 0:
        raise DsmError(f"ACCURACY (m) must not be negative, got {accuracy_m:g}")
    say = log or (lambda text: None)
    cancelled = cancelled or (lambda: False)
    ds = _open(input_path, band)
    rb = ds.GetRasterBand(band)
    nodata = rb.GetNoDataValue()
    try:
        grid = RasterGrid(ds.GetGeoTransform(), ds.RasterXSize, ds.RasterYSize,
                          ds.GetProjection(), spec.geoid_undulation_m)
    except ValueError as exc:
        raise DsmError(f"INPUT: {exc}") from None
    # one pass over the input: the height range and where the heights are (the
    # lattice is built only where the raster has cells)
    # the refraction model's tables and the grid's fast maps are built meanwhile, in
    # a thread (the pass is GDAL decoding, which releases the GIL)
    prepare = None if mode == "serial" else threading.Thread(
        target=_prepare, args=(spec, grid), daemon=True)
    if prepare is not None:
        prepare.start()
    # the windows the pass decodes serve the blocks too, when they run in this process
    seeds = (blocks.TileSeeds(input_path, band, run_id, grid.width, grid.height)
             if mode in ("serial", "threads") and not scheduler else None)
    held = []                          # (the pass's second reader's dataset)

    def second_band():
        try:
            held.append(gdal.Open(str(input_path), gdal.GA_ReadOnly))
        except RuntimeError:
            return None
        return held[-1].GetRasterBand(band) if held[-1] is not None else None

    gdal.PushErrorHandler("CPLQuietErrorHandler")
    try:
        summary = heights.summarize_band(rb, nodata, cancelled=cancelled, on_window=seeds,
                                         second_band=None if mode == "serial" else second_band)
    except RuntimeError as exc:
        raise DsmError(f"INPUT: cannot read band {band} of "
                       f"{os.path.basename(str(input_path))}: {exc}") from None
    finally:
        gdal.PopErrorHandler()
        held.clear()
        if prepare is not None:
            prepare.join()
    if summary is None:
        raise Cancelled("cancelled: no output was written")
    if not summary.n_valid:
        raise DsmError(f"INPUT: band {band} of {os.path.basename(str(input_path))} has "
                       "no valid height (every cell is nodata)")
    h_min, h_max = summary.h_min, summary.h_max
    say(f"Grid {grid.width} × {grid.height} cells, heights {h_min:.1f} … {h_max:.1f} m; "
        f"per-cell loops: {kernels.describe()}.")
    per_node = CELLS_PER_NODE if cells_per_node is None else cells_per_node
    lat = build_lattice(spec, grid, h_min, h_max, accuracy_m,
                        n_cells=grid.width * grid.height / per_node * CELLS_PER_NODE,
                        workers=1 if mode == "serial" else (workers or blocks.local_workers()),
                        heights=summary)
    n_boxes = lat.exact_box.size
    occupied = lat.occupied if lat.occupied is not None else np.ones(lat.exact_box.shape, bool)
    n_occupied = int(np.count_nonzero(occupied))
    # the boxes corrected cell by cell among those where cells may land
    # (the boxes a distortion kink crosses are exact ones interpolated through the
    # linearized lattice: kinks.py)
    kinked = lat.kinks.box if lat.kinks is not None else np.zeros(lat.exact_box.shape, bool)
    n_kink_boxes = int(np.count_nonzero(kinked & occupied))
    n_exact_boxes = int(np.count_nonzero(lat.exact_box & occupied & ~kinked))
    if accuracy_m > 0:
        say(f"Lattice {lat.i_nodes.size} × {lat.j_nodes.size} × {lat.h_nodes.size} nodes "
            f"({n_boxes} boxes); {n_occupied - n_exact_boxes} of {n_occupied} occupied "
            f"boxes interpolated, {n_kink_boxes} of them, which a kink of a distortion "
            f"table crosses, through the lattice linearized in the image displacement "
            f"(checked against exact correction at every box's centre and at "
            f"{kinks.CHECKS_PER_BOX} points of each kinked one: largest difference "
            f"{lat.checked_m * 1000:.4f} mm); the others corrected cell by cell; "
            f"{lat.n_corrections} exact corrections for the lattice.")
    else:
        say("ACCURACY = 0: every cell is corrected exactly.")
    shift = lat.max_shift_cells()
    halo = int(math.ceil(1.5 * shift)) + 3
    dtype = gdal.GDT_Float64 if rb.DataType == gdal.GDT_Float64 else gdal.GDT_Float32
    out_nodata = float(nodata) if nodata is not None else float("nan")
    step = max(1, int(math.ceil(max(grid.width, grid.height) / OVERVIEW_SIDE)))
    job = blocks.Job(str(input_path), band, grid, nodata, spec, lat, resampling, halo,
                     float(accuracy_m), step, run_id, bool(corrections_path))
    outputs = [output_path, corrections_path]
    out = corr = None
    totals = blocks.BlockTotals()
    wins = blocks.windows(grid.width, grid.height)
    done = [0]
    finished = False
    try:
        out = _create(output_path, ds, dtype, 1, out_nodata)
        if corrections_path:
            corr = _create(corrections_path, ds, gdal.GDT_Float32, 4, float("nan"),
                           cells.BAND_FIELDS)
        np_type = np.float64 if dtype == gdal.GDT_Float64 else np.float32

        def write(res):
            c0, r0, _, _ = res["window"]
            dsm = res["dsm"]
            if nodata is not None and not np.isnan(nodata):
                dsm = np.where(np.isnan(dsm), nodata, dsm)
            out.GetRasterBand(1).WriteArray(dsm.astype(np_type), c0, r0)
            if corr is not None:
                for b in range(4):
                    corr.GetRasterBand(b + 1).WriteArray(res["bands"][b], c0, r0)
            totals.add(res)
            done[0] += 1
            if done[0] % FLUSH_BLOCKS == 0:       # bound GDAL's cache of written tiles
                out.FlushCache()
                if corr is not None:
                    corr.FlushCache()
            if progress:
                progress(done[0] / len(wins))

        complete = blocks.run_blocks(job, wins, write, mode=mode, workers=workers,
                                     scheduler=scheduler, cancelled=cancelled)
        if not complete:
            raise Cancelled("cancelled: the outputs were deleted")
        for d in (out, corr):
            if d is not None:
                d.FlushCache()
        finished = True
    finally:
        out = corr = None
        if not finished:
            _delete(outputs)
    t = totals.summary()
    checked = 0.0 if accuracy_m <= 0 else max(lat.checked_m, t["checked_m"])
    return {
        "CELLS_IN": t["valid"], "CELLS_CORRECTED": t["corrected"],
        "CELLS_NODATA": t["nodata"], "CELLS_REJECTED": t["rejected"],
        "RMS_D_UP": t["rms_d_up"], "MAX_D_UP": t["max_d_up"],
        "MAX_D_HORIZONTAL": t["max_d_h"], "ACCURACY_CHECKED": checked,
        "reasons": t["reasons"], "overview": t["overview"], "overview_step": step,
        "cells_exact": t["exact"], "cells_interpolated": t["interpolated"],
        "cells_linearized": t["linearized"], "lattice_kink_boxes": n_kink_boxes,
        "lattice_nodes": (lat.i_nodes.size, lat.j_nodes.size, lat.h_nodes.size),
        "lattice_boxes": n_boxes, "lattice_exact_boxes": n_exact_boxes,
        "lattice_occupied_boxes": n_occupied, "lattice_corrections": lat.n_corrections,
        "lattice_checks": lat.n_checks, "halo": halo, "max_shift_cells": shift,
        "resampling_iterations": t["iterations"], "grid": grid,
        "height_range_m": (h_min, h_max), "blocks": len(wins), "accuracy_m": float(accuracy_m),
        "kernels": kernels.describe(),
    }

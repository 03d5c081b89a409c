"""make bench, DSM part: correctdsm against gdal_translate (a benchmark, not a test).

A DSM of BENCH_DSM_SIDE × BENCH_DSM_SIDE cells (default 4000: 16 M cells, 25 m,
float64 so that the 0.1 mm comparison is not float32 rounding, UTM 33N) of
synthetic terrain (300 … 2500 m) under a simulated Spacelab
Metric Camera pair.  Each run is a child process whose wall time and peak RSS
(os.wait4) are measured:

- ``gdal_translate`` writing the same raster with the creation options of the
  corrected output (core/dsm/run.CREATION_OPTIONS);
- a warm-up correction of a 512 × 512 corner (it compiles the numba loops when their
  cache is cold: reported as ``warm_up_512_s``, not part of the comparison);
- the correction core (core/dsm/run.correct_dsm, lattice at ACCURACY 0.1 mm, this
  machine's cores: threads, or processes with BENCH_DSM_MODE=processes) — what
  stereorefraction:correctdsm runs after reading its parameters;
- the same with ACCURACY = 0 (every cell exact), and the largest difference of the
  two corrected rasters.
Writes build/bench/dsm.json and prints it.  Run with /usr/bin/python3.
"""
import json
import os
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OUT = os.path.join(ROOT, "build", "bench")
SIDE = int(os.environ.get("BENCH_DSM_SIDE", "4000"))
CELL_M = 100000.0 / SIDE
#: how the blocks run: threads (what stereorefraction:correctdsm uses) or processes
MODE = os.environ.get("BENCH_DSM_MODE", "threads")


sys.path.insert(0, os.path.join(ROOT, "tools"))
from bench import run_measured as measured  # noqa: E402  (wall time and peak RSS)
from bench import write_summary  # noqa: E402


def _register():
    import register

    register.register_package()


def make_input(folder):
    """The pair's camera file and the DSM (written by blocks of rows)."""
    import numpy as np
    from osgeo import gdal, osr

    from stereo_refraction.processing.core.dsm.run import CREATION_OPTIONS
    from stereo_refraction.processing.core.geometry import geodesy
    from stereo_refraction.processing.core.simulation import simulate

    sim = simulate.simulate_pair("metric_camera", grid=3, center_lon=13.4, center_lat=52.5,
                                 tilt_deg=0.5)
    cams = os.path.join(folder, "cameras.json")
    simulate.write_cameras(sim, cams)
    x0, y0, _ = geodesy.CrsTransform("EPSG:32633").from_geodetic(13.4, 52.5, 0.0)
    half = 0.5 * SIDE * CELL_M
    gt = (float(x0) - half, CELL_M, 0.0, float(y0) + half, 0.0, -CELL_M)
    path = os.path.join(folder, "dsm.tif")
    ds = gdal.GetDriverByName("GTiff").Create(path, SIDE, SIDE, 1, gdal.GDT_Float64,
                                              list(CREATION_OPTIONS))
    ds.SetGeoTransform(gt)
    srs = osr.SpatialReference()
    srs.ImportFromEPSG(32633)
    ds.SetProjection(srs.ExportToWkt())
    band = ds.GetRasterBand(1)
    band.SetNoDataValue(-9999.0)
    x = np.arange(SIDE) * CELL_M
    for r0 in range(0, SIDE, 256):
        y = np.arange(r0, min(SIDE, r0 + 256))[:, None] * CELL_M
        h = (1200.0 + 600.0 * np.sin(x / 7000.0) * np.cos(y / 9000.0)
             + 300.0 * np.sin((x + 2 * y) / 2300.0) + 0.004 * x)
        band.WriteArray(h, 0, r0)
    ds = None
    return path, cams


def child(src, cams, out, accuracy):
    """The correction in this (child) process; prints its results as JSON."""
    from stereo_refraction.processing.core.dsm import cells, run
    from stereo_refraction.processing.core.formats import cameras

    cs = cameras.load_cameras(cams)
    left, right = cs.pairs[0]
    pl, pr = cs.photos[left], cs.photos[right]
    spec = cells.CorrectionSpec(pl, pr, cs.camera_of(pl), cs.camera_of(pr))
    t = time.perf_counter()
    res = run.correct_dsm(src, out, spec, accuracy_m=float(accuracy), mode=MODE)
    res = {k: v for k, v in res.items()
           if k.isupper() or k.startswith(("cells_", "lattice")) or k == "kernels"}
    res["seconds_in_core"] = time.perf_counter() - t
    print(json.dumps(res))


def max_difference(a_path, b_path):
    import numpy as np
    from osgeo import gdal

    a, b = gdal.Open(a_path), gdal.Open(b_path)
    worst = 0.0
    for r0 in range(0, SIDE, 512):
        n = min(512, SIDE - r0)
        x = a.GetRasterBand(1).ReadAsArray(0, r0, SIDE, n).astype(float)
        y = b.GetRasterBand(1).ReadAsArray(0, r0, SIDE, n).astype(float)
        if not np.array_equal(x == -9999.0, y == -9999.0):
            return float("inf")
        d = np.abs(x - y)[x != -9999.0]
        if d.size:
            worst = max(worst, float(d.max()))
    return worst


def main():
    _register()
    from stereo_refraction.processing.core.dsm.run import CREATION_OPTIONS

    os.makedirs(OUT, exist_ok=True)
    work = tempfile.mkdtemp(prefix="stereo_bench_dsm_")
    print(f"bench_dsm: writing a {SIDE}x{SIDE} DSM ({CELL_M:g} m cells) ...", flush=True)
    src, cams = make_input(work)
    co = sum((["-co", c] for c in CREATION_OPTIONS), [])
    gt_s, gt_rss, _ = measured(["gdal_translate", "-q", *co, src,
                                os.path.join(work, "copy.tif")])
    print(f"bench_dsm: gdal_translate {gt_s:.1f} s, {gt_rss:.0f} MB", flush=True)
    # a small run first, untimed as a figure: it compiles the per-cell loops when
    # numba's cache is cold (after a fresh clone or an edit of core/dsm/kernels.py),
    # which the timed runs would otherwise pay once
    small = os.path.join(work, "small.tif")
    subprocess.run(["gdal_translate", "-q", "-srcwin", "0", "0", "512", "512", src, small],
                   check=True)
    warm_s, _, _ = measured([sys.executable, __file__, "--child", small, cams,
                             os.path.join(work, "small_out.tif"), "1e-4"])
    print(f"bench_dsm: warm-up on 512x512 (compiles the loops if not cached): {warm_s:.1f} s",
          flush=True)
    runs = {}
    for name, acc in (("lattice", 1e-4), ("exact", 0.0)):
        out = os.path.join(work, f"{name}.tif")
        s, rss, text = measured([sys.executable, __file__, "--child", src, cams, out,
                                 str(acc)])
        runs[name] = (s, rss, json.loads(text.strip().splitlines()[-1]), out)
        print(f"bench_dsm: correctdsm ACCURACY={acc:g}: {s:.1f} s, {rss:.0f} MB", flush=True)
    diff = max_difference(runs["lattice"][3], runs["exact"][3])
    cells = SIDE * SIDE
    lat_s, lat_rss, lat_res, _ = runs["lattice"]
    ex_s, ex_rss, ex_res, _ = runs["exact"]
    summary = {
        "cells": cells, "cell_m": CELL_M, "gdal_translate_s": gt_s,
        "gdal_translate_peak_rss_mb": gt_rss,
        "correctdsm_s": lat_s, "correctdsm_cells_per_s": cells / lat_s,
        "ratio_vs_gdal_translate": lat_s / gt_s, "correctdsm_peak_rss_mb": lat_rss,
        "memory_over_gdal_translate_mb": lat_rss - gt_rss,
        "exact_s": ex_s, "exact_cells_per_s": cells / ex_s, "exact_peak_rss_mb": ex_rss,
        "lattice_vs_exact_max_m": diff, "lattice": lat_res, "exact": ex_res,
        "warm_up_512_s": warm_s, "kernels": lat_res.get("kernels"),
        "mode": MODE, "creation_options": list(CREATION_OPTIONS), "date": time.strftime("%Y-%m-%d"),
    }
    write_summary(summary, OUT, "dsm.json", "bench_dsm", work)


if __name__ == "__main__":
    if len(sys.argv) == 6 and sys.argv[1] == "--child":
        _register()
        child(*sys.argv[2:])
    else:
        main()

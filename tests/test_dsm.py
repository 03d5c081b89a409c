"""Correcting a DSM raster (processing/core/dsm, method.md §9), against independent truth.

The truth: the uncorrected DSM over a known sloped surface is built by the oracle
of processing/core/simulation/dsm.py (the simulator's forward model traces the true
point into both photos with refraction and distortion, the measured rays are
intersected straight, the true point is moved until that intersection lands on the
cell centre; no correction code is involved).  Correcting it must give back the
surface at every cell centre to the millimetre, on sloped terrain, next to nodata
holes and at the raster's edges, on projected and geographic grids, from float32
and float64 rasters.

float32 tolerance: a float32 height near h has a spacing (ulp) of 2^(e−23) with
e = floor(log2 h): 2.4e-4 m for 2048 ≤ h < 4096 m.  The input is rounded once when
it is stored and the output once more; both roundings reach the result about 1:1
(bilinear weights sum to 1), so float32 cases get 1 mm + 1 ulp of the highest
height.
"""
import os

import dsm_testing
import numpy as np
import pytest
from osgeo import gdal, osr

from stereo_refraction.processing.core.dsm import blocks, lattice, run
from stereo_refraction.processing.core.dsm.grid import RasterGrid
from stereo_refraction.processing.core.geometry import geodesy
from stereo_refraction.processing.core.physics import refraction
from stereo_refraction.processing.core.simulation import dsm as sim_dsm

NODATA, LON0, LAT0 = dsm_testing.NODATA, dsm_testing.LON0, dsm_testing.LAT0


@pytest.fixture(scope="module")
def pair():
    return dsm_testing.metric_pair()


_spec = dsm_testing.spec_of


# grids: (name, crs, cell size in CRS units, offset of the patch from the model centre
# in m (east, north), size); the surface slopes 0.3 east and 0.15 north, gently curved
GRIDS = {
    "utm": ("EPSG:32633", 100.0, (-40000.0, 30000.0), (60, 50)),
    "geographic": ("EPSG:4326", 0.0012, (45000.0, -35000.0), (48, 40)),
}


def _grid(name):
    crs, cell, (de, dn), (w, h) = GRIDS[name]
    tr = geodesy.CrsTransform(crs)
    lon, lat, _ = geodesy.ecef_to_geodetic(
        geodesy.enu_to_ecef(np.array([[de, dn, 0.0]]), LON0, LAT0, 0.0))
    x0, y0, _ = tr.from_geodetic(lon, lat, 0.0)
    gt = (float(x0[0]), cell, 0.0, float(y0[0]), 0.0, -cell)
    return crs, gt, w, h


def _surface(crs, gt):
    """A sloped, gently curved surface in metres of ground distance."""
    scale = 111320.0 if crs == "EPSG:4326" else 1.0
    sx = scale * np.cos(np.radians(LAT0)) if crs == "EPSG:4326" else 1.0

    def surface(x, y):
        e = (np.asarray(x) - gt[0]) * sx
        n = (np.asarray(y) - gt[3]) * scale
        return 800.0 + 0.3 * e + 0.15 * n + e * e / 2e5
    return surface


@pytest.fixture(scope="module")
def oracle(pair):
    """The uncorrected DSM and the truth on each grid (computed once)."""
    left, right, cam = pair
    model = refraction.get_model("raytrace")
    out = {}
    for name in GRIDS:
        crs, gt, w, h = _grid(name)
        o = sim_dsm.straight_dsm(left, right, cam, cam, gt, w, h, crs, _surface(crs, gt),
                                 model)
        assert o["seen"].all()
        out[name] = (crs, gt, o)
    return out


def _holes(a):
    """Nodata holes: a block inside, a single cell, the corner, part of an edge row."""
    a = a.copy()
    a[10:14, 20:25] = np.nan
    a[30, 7] = np.nan
    a[0, 0] = np.nan
    a[-1, 5:9] = np.nan
    return a


_write = dsm_testing.write_tif


def _read(path, band=1):
    ds = gdal.Open(str(path))
    b = ds.GetRasterBand(band)
    a = b.ReadAsArray().astype(float)
    nd = b.GetNoDataValue()
    if nd is not None and not np.isnan(nd):
        a[a == nd] = np.nan
    return a


def _ulp32(h):
    return float(np.spacing(np.float32(h)))


CASES = [
    # grid, storage type, resampling, accuracy
    ("utm", gdal.GDT_Float64, 1e-4),
    ("utm", gdal.GDT_Float32, 1e-4),
    ("utm", gdal.GDT_Float64, 0.0),
    ("geographic", gdal.GDT_Float64, 1e-4),
    ("geographic", gdal.GDT_Float32, 0.0),
]


@pytest.mark.parametrize("name,dtype,accuracy", CASES)
def test_corrected_dsm_recovers_the_surface(tmp_path, pair, oracle, name, dtype, accuracy):
    crs, gt, o = oracle[name]
    dsm = _holes(o["dsm"])
    src = _write(tmp_path / "in.tif", dsm, gt, crs, dtype)
    out = tmp_path / "out.tif"
    # (cells_per_node: use the lattice even on this small raster, to test it)
    res = run.correct_dsm(src, out, _spec(pair), accuracy_m=accuracy, mode="serial",
                          cells_per_node=0.05)
    got = _read(out)
    holes = np.isnan(dsm)
    # nodata stays nodata, every other cell is corrected (edges included)
    assert np.array_equal(np.isnan(got), holes)
    assert res["CELLS_NODATA"] == holes.sum()
    assert res["CELLS_IN"] == res["CELLS_CORRECTED"] == (~holes).sum()
    assert res["CELLS_REJECTED"] == 0
    tol = 1e-3 + (_ulp32(np.nanmax(dsm)) if dtype == gdal.GDT_Float32 else 0.0)
    err = np.abs(got - o["truth"])[~holes]
    assert err.max() < tol, f"max error {err.max() * 1000:.3f} mm"
    # the correction is metres: the test means something
    assert np.nanmax(np.abs(dsm - o["truth"])) > 3.0
    # the cells next to the holes and on the edges, where the stencil is one-sided
    ring = np.zeros_like(holes)
    ring[[0, -1], :] = ring[:, [0, -1]] = True
    for dj in (-1, 0, 1):
        for di in (-1, 0, 1):
            ring |= np.roll(np.roll(holes, dj, 0), di, 1)
    ring &= ~holes
    assert ring.sum() > 100
    assert np.abs(got - o["truth"])[ring].max() < tol
    assert res["ACCURACY_CHECKED"] <= accuracy
    if accuracy > 0:
        assert res["cells_interpolated"] > 0 and res["ACCURACY_CHECKED"] > 0
    else:
        assert res["cells_interpolated"] == 0 and res["ACCURACY_CHECKED"] == 0


def test_without_the_resampling_the_slope_shows(tmp_path, pair, oracle):
    """Correcting in place (nearest: the shift is a fraction of a cell, so every cell
    keeps its own value) leaves the error ∇h · dH: the slope times the horizontal
    shift (the surface's gradient is known here: 0.3 + e/1e5 east, 0.15 north)."""
    crs, gt, o = oracle["utm"]
    src = _write(tmp_path / "in.tif", o["dsm"], gt, crs)
    run.correct_dsm(src, tmp_path / "near.tif", _spec(pair), resampling="nearest",
                    corrections_path=tmp_path / "c.tif", mode="serial")
    err = _read(tmp_path / "near.tif") - o["truth"]
    e = (np.arange(o["dsm"].shape[1]) + 0.5) * gt[1]
    slope_dot_shift = ((0.3 + e / 1e5)[None, :] * _read(tmp_path / "c.tif", 1)
                       + 0.15 * _read(tmp_path / "c.tif", 2))
    assert np.abs(err).max() > 0.04                     # 40x the resampled error bound
    # (to 10 %: the bands are ENU, the grid is UTM, 1.3° of meridian convergence here)
    assert np.allclose(err, slope_dot_shift, rtol=0.1, atol=5e-3)


def test_statistics_in_enu_agree_with_the_bands(tmp_path, pair):
    """The statistics and the report's maps take d_east, d_north, d_up from the
    resampled shift (di, dj) and dh through the grid's ENU metres per cell
    (blocks._enu_of_shift); the CORRECTIONS bands interpolate the corrector's own ENU
    values: they agree to the lattice's bound, in UTM (1.3° of meridian convergence)
    and in a geographic grid."""
    for crs_name in ("utm", "geographic"):
        src, _ = _synthetic(tmp_path, pair, w=120, h=90, cell=1000.0,
                            name=f"s_{crs_name}.tif", geographic=crs_name == "geographic")
        corr = tmp_path / f"c_{crs_name}.tif"
        res = run.correct_dsm(src, tmp_path / f"o_{crs_name}.tif", _spec(pair),
                              corrections_path=corr, mode="serial")
        gr, gc = res["overview"][0].astype(int), res["overview"][1].astype(int)
        assert gr.size > 1000
        for band, row in ((1, 2), (2, 3), (3, 4)):
            ref = _read(corr, band)[gr, gc]
            assert np.nanmax(np.abs(res["overview"][row] - ref)) < 1e-4
        d_up = _read(corr, 3)
        assert res["RMS_D_UP"] == pytest.approx(np.sqrt(np.nanmean(d_up ** 2)), abs=1e-5)
        horizontal = np.hypot(_read(corr, 1), _read(corr, 2))
        assert res["MAX_D_HORIZONTAL"] == pytest.approx(np.nanmax(horizontal), abs=1e-4)


def _synthetic(tmp_path, pair, w=160, h=120, cell=1000.0, name="wide.tif", dtype=gdal.GDT_Float32,
               nodata=NODATA, geographic=False):
    """A DSM (any surface will do: no truth needed) over the whole stereo model and
    beyond it, in UTM (``geographic``: in EPSG:4326, cells of about ``cell`` m)."""
    jj, ii = np.mgrid[0:h, 0:w]
    a = 1200.0 + 800.0 * np.sin(ii / 17.0) * np.cos(jj / 23.0) + 3.0 * ii
    a[50:55, 60:70] = np.nan
    crs = "EPSG:4326" if geographic else "EPSG:32633"
    return dsm_testing.write_dsm(tmp_path / name, a, crs, cell, nodata=nodata, dtype=dtype), a


def test_lattice_agrees_with_exact_correction_everywhere(tmp_path, pair):
    """The bound holds at every cell, over the whole model (all kinks of the radial
    table cross it), and ACCURACY_CHECKED reports what was found."""
    src, a = _synthetic(tmp_path, pair)
    exact = run.correct_dsm(src, tmp_path / "exact.tif", _spec(pair), accuracy_m=0.0,
                            corrections_path=tmp_path / "ce.tif", mode="serial")
    fast = run.correct_dsm(src, tmp_path / "fast.tif", _spec(pair), accuracy_m=1e-4,
                           corrections_path=tmp_path / "cf.tif", mode="serial",
                           cells_per_node=0.2)
    e, f = _read(tmp_path / "exact.tif"), _read(tmp_path / "fast.tif")
    assert np.array_equal(np.isnan(e), np.isnan(f))
    assert np.nanmax(np.abs(e - f)) <= 1e-4 + _ulp32(np.nanmax(a))
    for b in (1, 2, 3):                       # d_east, d_north, d_up
        assert np.nanmax(np.abs(_read(tmp_path / "ce.tif", b) - _read(tmp_path / "cf.tif", b))) \
            <= 1e-4 + 1e-6
    assert 0 < fast["ACCURACY_CHECKED"] <= 1e-4
    assert fast["cells_interpolated"] > 3000 and fast["cells_exact"] > 0
    assert fast["lattice_exact_boxes"] > 0     # kinks and the edge of the coverage
    # the raster reaches beyond the photos: those cells are rejected and nodata
    for res, out in ((exact, e), (fast, f)):
        assert res["CELLS_REJECTED"] > 1000
        assert res["CELLS_IN"] == res["CELLS_CORRECTED"] + res["CELLS_REJECTED"]
        assert res["CELLS_IN"] + res["CELLS_NODATA"] == a.size
        assert np.isnan(out).sum() == res["CELLS_NODATA"] + res["CELLS_REJECTED"]
        assert sum(res["reasons"].values()) == res["CELLS_REJECTED"]
        assert blocks.NOT_SEEN.split(" (")[0] in res["reasons"]


def test_rejected_cells_are_those_outside_a_photo(tmp_path, pair):
    """Independently: project each cell centre into both photos and test the format."""
    left, right, cam = pair
    src, a = _synthetic(tmp_path, pair, w=80, h=60, cell=2500.0)
    res = run.correct_dsm(src, tmp_path / "out.tif", _spec(pair), mode="serial")
    got = _read(tmp_path / "out.tif")
    ds = gdal.Open(src)
    gt = ds.GetGeoTransform()
    jj, ii = np.mgrid[0:a.shape[0], 0:a.shape[1]]
    x = gt[0] + (ii + 0.5) * gt[1]
    y = gt[3] + (jj + 0.5) * gt[5]
    tr = geodesy.CrsTransform("EPSG:32633")
    lon, lat, hh = tr.to_geodetic(x, y, np.nan_to_num(a.astype(np.float32)))
    p = geodesy.geodetic_to_ecef(lon.ravel(), lat.ravel(), hh.ravel())
    seen = np.ones(p.shape[0], bool)
    for ph in (left, right):
        rel = (p - ph.position_ecef) @ ph.r_image_to_ecef
        xi = -cam.focal_length_mm * rel[:, 0] / rel[:, 2]
        yi = -cam.focal_length_mm * rel[:, 1] / rel[:, 2]
        seen &= (rel[:, 2] < 0) & (np.abs(xi) <= 115.0) & (np.abs(yi) <= 115.0)
    seen = seen.reshape(a.shape) & np.isfinite(a)
    assert res["CELLS_REJECTED"] == np.count_nonzero(np.isfinite(a) & ~seen) > 100
    assert np.array_equal(np.isfinite(got), seen)


def test_output_format(tmp_path, pair):
    for dtype, expect in ((gdal.GDT_Float32, gdal.GDT_Float32),
                          (gdal.GDT_Float64, gdal.GDT_Float64),
                          (gdal.GDT_Int16, gdal.GDT_Float32)):
        src, _ = _synthetic(tmp_path, pair, w=40, h=30, cell=500.0, name=f"in{dtype}.tif",
                            dtype=dtype)
        out = tmp_path / f"out{dtype}.tif"
        run.correct_dsm(src, out, _spec(pair), corrections_path=tmp_path / f"c{dtype}.tif",
                        mode="serial")
        i, o = gdal.Open(src), gdal.Open(str(out))
        assert o.GetRasterBand(1).DataType == expect
        assert o.GetGeoTransform() == i.GetGeoTransform()
        assert o.RasterXSize == i.RasterXSize and o.RasterYSize == i.RasterYSize
        assert osr.SpatialReference(o.GetProjection()).IsSame(
            osr.SpatialReference(i.GetProjection()))
        assert o.GetRasterBand(1).GetNoDataValue() == NODATA
        meta = o.GetMetadata("IMAGE_STRUCTURE")
        assert meta.get("COMPRESSION") == "DEFLATE"
        assert o.GetRasterBand(1).GetBlockSize() == [256, 256]
        c = gdal.Open(str(tmp_path / f"c{dtype}.tif"))
        assert c.RasterCount == 4
        assert [c.GetRasterBand(b + 1).GetDescription() for b in range(4)] == [
            "d_east", "d_north", "d_up", "miss_after"]
        assert c.GetRasterBand(1).DataType == gdal.GDT_Float32


def test_input_without_nodata_gets_nan_for_rejected_cells(tmp_path, pair):
    src, a = _synthetic(tmp_path, pair, w=60, h=40, cell=2500.0, nodata=None)
    res = run.correct_dsm(src, tmp_path / "out.tif", _spec(pair), mode="serial")
    ds = gdal.Open(str(tmp_path / "out.tif"))
    o = ds.GetRasterBand(1)
    assert np.isnan(o.GetNoDataValue())
    assert np.isnan(o.ReadAsArray()).sum() == res["CELLS_REJECTED"] + res["CELLS_NODATA"] > 0


def test_threads_and_processes_give_the_serial_result(tmp_path, pair):
    src, _ = _synthetic(tmp_path, pair, w=600, h=300, cell=250.0)
    outs = {}
    for mode, workers in (("serial", None), ("threads", 2), ("threads", 3),
                          ("processes", 2)):
        path = tmp_path / f"{mode}{workers}.tif"
        res = run.correct_dsm(src, path, _spec(pair), mode=mode, workers=workers,
                              corrections_path=tmp_path / f"c{mode}{workers}.tif")
        outs[(mode, workers)] = (_read(path), _read(tmp_path / f"c{mode}{workers}.tif", 3),
                                 {k: v for k, v in res.items() if k.isupper()})
    assert res["blocks"] > 2
    base = outs[("serial", None)]
    for key, value in outs.items():
        assert np.array_equal(value[0], base[0], equal_nan=True), key
        assert np.array_equal(value[1], base[1], equal_nan=True), key
        # counts exactly; float statistics to 1e-9 m: numpy's SIMD kernels round the
        # last bit by memory alignment, which differs between runs (seen: RMS_D_UP
        # ...279 against ...278; np.sin/np.arctan2 in geodesy.ecef_to_geodetic gave
        # two runs' identical inputs latitudes an ulp apart, MAX_D_HORIZONTAL
        # 1.1264592740146 against ...0970 m)
        assert value[2].keys() == base[2].keys(), key
        for name, v in value[2].items():
            if isinstance(v, float):
                assert v == pytest.approx(base[2][name], rel=1e-12, abs=1e-9), (key, name)
            else:
                assert v == base[2][name], (key, name)


def test_cancel_and_failure_delete_the_outputs(tmp_path, pair, monkeypatch):
    src, _ = _synthetic(tmp_path, pair, w=600, h=300, cell=250.0)
    out, corr = tmp_path / "out.tif", tmp_path / "corr.tif"
    calls = []

    def cancelled():
        calls.append(1)
        return len(calls) > 1

    with pytest.raises(run.Cancelled):
        run.correct_dsm(src, out, _spec(pair), corrections_path=corr, mode="serial",
                        cancelled=cancelled)
    assert not out.exists() and not corr.exists()
    real = blocks.compute_block

    def broken(job, window, index=0):
        if index == 2:
            raise RuntimeError("disk full")
        return real(job, window, index)

    monkeypatch.setattr(blocks, "compute_block", broken)
    with pytest.raises(RuntimeError, match="disk full"):
        run.correct_dsm(src, out, _spec(pair), corrections_path=corr, mode="threads")
    assert not out.exists() and not corr.exists()


@pytest.mark.parametrize("kwargs,message", [
    (dict(accuracy_m=-1.0), "ACCURACY"),
    (dict(resampling="cubic"), "RESAMPLING"),
    (dict(band=2), "BAND"),
])
def test_bad_parameters_are_named(tmp_path, pair, kwargs, message):
    src, _ = _synthetic(tmp_path, pair, w=20, h=20)
    with pytest.raises(run.DsmError, match=message):
        run.correct_dsm(src, tmp_path / "o.tif", _spec(pair), **kwargs)
    assert not os.path.exists(tmp_path / "o.tif")


def test_all_nodata_is_an_error(tmp_path, pair):
    crs, gt = "EPSG:32633", (400000.0, 100.0, 0.0, 5800000.0, 0.0, -100.0)
    src = _write(tmp_path / "empty.tif", np.full((10, 10), np.nan), gt, crs)
    with pytest.raises(run.DsmError, match="no valid height"):
        run.correct_dsm(src, tmp_path / "o.tif", _spec(pair))


def test_grid_cell_centres_follow_gdal(tmp_path):
    """Cell (i, j)'s centre by GDAL's own ApplyGeoTransform at (i + ½, j + ½)."""
    gt = (300000.0, 30.0, 2.0, 5800000.0, 1.5, -30.0)
    g = RasterGrid(gt, 100, 80, "EPSG:32633")
    for i, j in ((0, 0), (10, 3), (99, 79)):
        x, y = gdal.ApplyGeoTransform(gt, i + 0.5, j + 0.5)
        gx, gy = g.xy(i, j)
        assert abs(gx - x) < 1e-6 and abs(gy - y) < 1e-6
        bi, bj = g.ij(x, y)
        assert abs(bi - i) < 1e-9 and abs(bj - j) < 1e-9


@pytest.mark.parametrize("crs, gt, fast", [
    ("EPSG:32633", (350000.0, 25.0, 0.0, 5820000.0, 0.0, -25.0), True),
    ("EPSG:32633", (300000.0, 30.0, 2.0, 5800000.0, 1.5, -30.0), True),   # rotated
    ("EPSG:4326", (13.0, 0.0003, 0.0, 52.8, 0.0, -0.0002), True),
    ("EPSG:3857", (1400000.0, 40.0, 0.0, 6900000.0, 0.0, -40.0), True),
    # a 3D CRS whose heights PROJ changes (ellipsoidal -> EGM96 would need a grid;
    # a geocentric CRS certainly changes them): the fast path must stay off
    ("EPSG:4978", (3800000.0, 25.0, 0.0, 900000.0, 0.0, -25.0), False),
])
def test_grid_fast_path_agrees_with_proj(crs, gt, fast):
    """The interpolated cell <-> lon/lat maps (grid.py fast path) against PROJ
    through geodesy.CrsTransform point by point: 1e-6 m in ECEF, 1e-9 cells back."""
    w, h = 3000, 2000
    g = RasterGrid(gt, w, h, crs)
    rng = np.random.default_rng(3)
    i = rng.uniform(-1.5, w + 0.5, 20000)
    j = rng.uniform(-1.5, h + 0.5, 20000)
    z = rng.uniform(-100.0, 4000.0, 20000)
    tr = geodesy.CrsTransform(crs)
    x, y = g.xy(i, j)
    lon, lat, h3 = tr.to_geodetic(x, y, z)
    want = geodesy.geodetic_to_ecef(lon, lat, h3)
    got = g.to_ecef(i, j, z)
    assert bool(g._fast) is fast
    assert np.nanmax(np.abs(got - want)) < 1e-6
    moved = want + rng.normal(0.0, 5.0, want.shape)        # corrected points nearby
    lon, lat, hh = geodesy.ecef_to_geodetic(moved)
    x, y, zz = tr.from_geodetic(lon, lat, hh)
    wi, wj = g.ij(x, y)
    gi, gj, gz = g.from_ecef(moved)
    assert np.nanmax(np.abs(gi - wi)) < 1e-9 and np.nanmax(np.abs(gj - wj)) < 1e-9
    assert np.nanmax(np.abs(gz - zz)) < 1e-6


def test_lagrange_weights_reproduce_cubics():
    t = np.linspace(-0.5, 3.5, 9)
    w = lattice._lagrange(t, 4)
    nodes = np.arange(4.0)
    for poly in (lambda x: 1 + 0 * x, lambda x: x, lambda x: x ** 3 - 2 * x):
        assert np.allclose((w * poly(nodes)[:, None]).sum(axis=0), poly(t), atol=1e-12)


# ------------------------------------------------------------------ Dask
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_dask_cluster_gives_the_local_raster(tmp_path, pair, monkeypatch):
    """A distributed.LocalCluster of two worker processes computes the blocks; the
    workers import the plugin as the package ``stereo_refraction`` from a folder on
    their PYTHONPATH holding a link to this checkout (as the README tells cluster
    users) and read the input at the same path.  Same raster as the local run, bit
    for bit.  (Dask is a test dependency, Makefile APT_PACKAGES: missing, this fails.)"""
    from distributed import Client, LocalCluster

    from stereo_refraction.processing.core.dsm import run

    link_dir = tmp_path / "pkg"
    link_dir.mkdir()
    (link_dir / "stereo_refraction").symlink_to(ROOT)
    monkeypatch.setenv("PYTHONPATH", str(link_dir))
    # (multiprocessing's spawn hands the parent's sys.path to the workers, over
    # PYTHONPATH; a dask-worker started by hand reads PYTHONPATH)
    monkeypatch.syspath_prepend(str(link_dir))
    src, _ = _synthetic(tmp_path, pair, w=600, h=300, cell=250.0)
    local = tmp_path / "local.tif"
    run.correct_dsm(src, local, _spec(pair), mode="threads",
                    corrections_path=tmp_path / "lc.tif")
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        assert len(client.nthreads()) == 2
        remote = tmp_path / "dask.tif"
        res = run.correct_dsm(src, remote, _spec(pair), mode="dask",
                              scheduler=cluster.scheduler_address,
                              corrections_path=tmp_path / "dc.tif")
        # the blocks really ran in the workers' processes
        pids = set(client.run(os.getpid).values())
    assert os.getpid() not in pids and len(pids) == 2
    assert res["blocks"] > 2
    for a, b in (("local.tif", "dask.tif"), ("lc.tif", "dc.tif")):
        x = gdal.Open(str(tmp_path / a)).ReadAsArray()
        y = gdal.Open(str(tmp_path / b)).ReadAsArray()
        assert np.array_equal(x, y, equal_nan=True)


def test_without_dask_the_option_says_what_to_install(tmp_path, pair, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "distributed", None)     # import fails
    src, _ = _synthetic(tmp_path, pair, w=40, h=30, cell=2000.0)
    with pytest.raises(blocks.DaskUnavailable, match="python3-distributed"):
        run.correct_dsm(src, tmp_path / "o.tif", _spec(pair), mode="dask",
                        scheduler="tcp://127.0.0.1:8786")
    assert not (tmp_path / "o.tif").exists()

"""The compiled loops of the DSM correction (core/dsm/kernels.py) against the numpy
code they replace (lattice.Window / Lattice.interpolate, resample.inverse_map and
sample, blocks._enu_of_shift), which stays the reference and runs without numba.

The numpy code is itself checked against independent truth (tests/test_dsm.py);
here the two paths must give the same rasters and results: to 1e-9 m (they keep the
same order of operations, and agree to the last bit on these cases so far), the
same counts, on cells next to nodata (the Taylor fallback), outside the photos,
at the raster's edges, with either resampling, with and without the CORRECTIONS
bands, on projected and geographic grids.
"""
import types

import dsm_testing
import numpy as np
import pytest
from osgeo import gdal

from stereo_refraction.processing.core.dsm import blocks, cells, kernels, lattice, resample, run
from stereo_refraction.processing.core.dsm.grid import RasterGrid
from stereo_refraction.processing.core.geometry import geodesy

LON0, LAT0, NODATA = dsm_testing.LON0, dsm_testing.LAT0, dsm_testing.NODATA


@pytest.fixture(scope="module")
def spec():
    return dsm_testing.spec_of(dsm_testing.metric_pair())


def test_numba_is_there():
    """make setup installs numba (python3-numba): without it correctdsm runs the numpy
    code, several times slower, and this suite would not test the compiled loops."""
    assert kernels.numba is not None, "numba is missing: run make setup (python3-numba)"
    assert kernels.enabled()


def _dsm(path, w, h, cell_m, geographic, dtype, nodata, holes=True):
    """A DSM over the stereo model and beyond it (cells outside the photos), sloped
    and curved, with nodata holes inside and on the edges."""
    jj, ii = np.mgrid[0:h, 0:w]
    a = 1200.0 + 800.0 * np.sin(ii / 17.0) * np.cos(jj / 23.0) + 3.0 * ii
    if holes:
        a[50:55, 60:70] = np.nan
        a[20, 30] = np.nan
        a[0, :9] = np.nan
        a[:, -1] = np.nan
    crs = "EPSG:4326" if geographic else "EPSG:32633"
    return dsm_testing.write_dsm(path, a, crs, cell_m, nodata=nodata, dtype=dtype)


def _read(path):
    ds = gdal.Open(str(path))
    out = []
    for b in range(ds.RasterCount):
        band = ds.GetRasterBand(b + 1)
        a = band.ReadAsArray().astype(float)
        nd = band.GetNoDataValue()
        if nd is not None and not np.isnan(nd):
            a[a == nd] = np.nan
        out.append(a)
    return np.stack(out)


# name: (width, height, cell m, geographic, dtype, nodata, accuracy m, resampling, bands)
CASES = {
    "utm float32 lattice": (330, 270, 350.0, False, gdal.GDT_Float32, NODATA, 1e-4, "bilinear", False),
    "utm float64 bands": (300, 280, 400.0, False, gdal.GDT_Float64, NODATA, 1e-4, "bilinear", True),
    "geographic lattice": (300, 260, 400.0, True, gdal.GDT_Float32, NODATA, 1e-4, "bilinear", True),
    "nearest": (330, 270, 350.0, False, gdal.GDT_Float32, NODATA, 1e-4, "nearest", True),
    "every cell exact": (300, 140, 800.0, False, gdal.GDT_Float64, NODATA, 0.0, "bilinear", True),
    "no nodata value": (330, 270, 350.0, False, gdal.GDT_Float32, None, 1e-4, "bilinear", False),
    # a closed-form model: cubic along the height, no table levels, no vertical shift
    "saastamoinen": (330, 270, 350.0, False, gdal.GDT_Float64, NODATA, 1e-4, "bilinear", True),
}


def _run(tmp_path, spec, src, tag, acc, resampling, bands):
    out = tmp_path / f"out{tag}.tif"
    corr = tmp_path / f"corr{tag}.tif" if bands else None
    res = run.correct_dsm(src, out, spec, accuracy_m=acc, resampling=resampling,
                          corrections_path=corr, mode="serial",
                          cells_per_node=0.2)     # the lattice, on this small raster
    return _read(out), _read(corr) if bands else None, res


@pytest.mark.parametrize("name", list(CASES))
def test_compiled_and_numpy_paths_agree(tmp_path, spec, monkeypatch, name):
    """The blocks computed both ways from the same lattice agree to 1e-9 m; the
    whole run without numba (whose lattice checks round differently, so a box at the
    threshold may go the other way) agrees within the accuracy and the rounding of
    the output."""
    w, h, cell, geo, dtype, nodata, acc, resampling, bands = CASES[name]
    if name == "saastamoinen":
        spec = cells.CorrectionSpec(spec.left, spec.right, spec.camera_left,
                                    spec.camera_right, model_name="saastamoinen")
    src = _dsm(tmp_path / "in.tif", w, h, cell, geo, dtype, nodata)
    a, ab, ra = _run(tmp_path, spec, src, "c", acc, resampling, bands)
    # the lattice built compiled, the blocks by the numpy code
    monkeypatch.setenv("STEREO_REFRACTION_NUMBA", "0")
    monkeypatch.setattr(lattice, "kernels", types.SimpleNamespace(
        **{**{name: getattr(kernels, name) for name in kernels.__all__},
           "enabled": lambda: True}))
    assert not kernels.enabled()
    b, bb, rb = _run(tmp_path, spec, src, "n", acc, resampling, bands)
    monkeypatch.undo()
    monkeypatch.setenv("STEREO_REFRACTION_NUMBA", "0")
    c, _, rc = _run(tmp_path, spec, src, "p", acc, resampling, False)
    assert ra["blocks"] > 1                       # block edges and halos are crossed
    assert ra["CELLS_REJECTED"] > 0 and ra["CELLS_NODATA"] > 0
    if acc > 0:
        assert ra["cells_interpolated"] > 0 and ra["cells_exact"] > 0
        # cells across the distortion table's kinks, linearized (kinks.py)
        assert ra["cells_linearized"] > 0
    if name == "saastamoinen":                   # the case is what it claims to be
        assert ra["lattice_nodes"][2] < 10
    assert np.array_equal(np.isnan(a), np.isnan(b))
    assert np.nanmax(np.abs(a - b)) <= 1e-9
    if bands:
        assert np.array_equal(np.isnan(ab), np.isnan(bb))
        assert np.nanmax(np.abs(ab - bb)) <= 1e-6          # float32 bands
    for key in ("CELLS_IN", "CELLS_CORRECTED", "CELLS_NODATA", "CELLS_REJECTED",
                "cells_exact", "cells_interpolated", "cells_linearized", "reasons",
                "resampling_iterations"):
        assert ra[key] == rb[key], key
    for key in ("RMS_D_UP", "MAX_D_UP", "MAX_D_HORIZONTAL", "ACCURACY_CHECKED"):
        assert ra[key] == pytest.approx(rb[key], rel=1e-9, abs=1e-12), key
    assert ra["overview"].shape == rb["overview"].shape
    assert np.allclose(ra["overview"], rb["overview"], rtol=0, atol=1e-9)
    # without numba at all
    ulp = np.spacing(np.float32(np.nanmax(np.abs(a)))) if dtype == gdal.GDT_Float32 else 0.0
    assert np.array_equal(np.isnan(a), np.isnan(c))
    assert np.nanmax(np.abs(a - c)) <= 2 * max(acc, 1e-9) + ulp
    assert ra["CELLS_CORRECTED"] == rc["CELLS_CORRECTED"]


def _fields(rng, rows, cols, nb):
    """Smooth fields (height, di, dj, dh, nb more) on a window with invalid cells."""
    jj, ii = np.mgrid[0:rows, 0:cols].astype(float)
    f = [1000.0 + 30.0 * np.sin(ii / 5.0) + 2.0 * jj,
         0.3 * np.sin(jj / 7.0) + 0.01 * ii, -0.2 * np.cos(ii / 6.0), 5.0 + 0.01 * ii * jj]
    f += [rng.normal(size=(rows, cols)) for _ in range(nb)]
    valid = rng.random((rows, cols)) > 0.08
    valid[:, 0] = False
    fields = np.stack(f)
    fields[:, ~valid] = np.nan
    return fields, valid


@pytest.mark.parametrize("nearest", [False, True])
def test_resample_window_is_resample_py(nearest):
    """The kernel's output cells against resample.inverse_map + sample +
    blocks._enu_of_shift, on a window with scattered invalid cells (the Taylor
    fallback) and output cells at its edges."""
    rng = np.random.default_rng(5)
    rows, cols, nb = 40, 50, 4
    fields, valid = _fields(rng, rows, cols, nb)
    wc0, wr0, nc, nr = 0, 3, 47, 36                      # touches three window edges
    quad = resample.quads(valid)
    enu = rng.normal(size=(4, 2, 2)) * np.array([1.0, 1e-3, 1e-3, 1e-6])[:, None, None]
    radii = np.array([6.39e6, 6.37e6])
    dsm = np.full((nr, nc), np.nan)
    bands = np.full((nb, nr, nc), np.nan)
    de, dn, du = (np.full((nr, nc), np.nan) for _ in range(3))
    extent = np.empty(6)
    its, failed = kernels.resample_window(fields, valid, quad, wc0, wr0, nc, nr, nearest,
                                          resample.TOLERANCE_CELLS, resample.MAX_ITERATIONS,
                                          enu, radii, 12.0, dsm, bands, de, dn, du, extent)
    # the numpy reference
    win = valid[wr0:wr0 + nr, wc0:wc0 + nc]
    oj, oi = np.nonzero(win)
    qi, qj = (oi + wc0).astype(float), (oj + wr0).astype(float)
    pi, pj, okm, it = resample.inverse_map(fields[1:3], valid, qi, qj, quad, at_cells=True)
    vals, oks = resample.sample(fields[[0, 3] + list(range(4, 4 + nb))], valid, pi, pj,
                                "nearest" if nearest else "bilinear", quad)
    good = okm & oks & np.all(np.isfinite(vals[:2]), axis=0)
    assert 0 < np.count_nonzero(~good) < good.size      # some fail, most do not
    ref = np.full((nr, nc), np.nan)
    ref[oj[good], oi[good]] = vals[0, good] + vals[1, good]
    assert np.array_equal(np.isnan(dsm), np.isnan(ref))
    assert np.nanmax(np.abs(dsm - ref)) <= 1e-12
    assert failed == np.count_nonzero(~good)
    assert its == it
    for b in range(nb):
        r = np.full((nr, nc), np.nan)
        r[oj[good], oi[good]] = vals[2 + b, good]
        assert np.allclose(bands[b], r, rtol=0, atol=1e-12, equal_nan=True)
    # the ENU of the shift, written out independently of blocks._enu_of_shift
    u, v = oi[good] / (nc - 1), oj[good] / (nr - 1)
    m = (enu[0][None] + enu[1][None] * u[:, None, None] + enu[2][None] * v[:, None, None]
         + enu[3][None] * (u * v)[:, None, None])
    d = np.stack([(qi - pi)[good], (qj - pj)[good]], axis=1)
    he = vals[0, good] + 12.0
    e = np.einsum("nij,nj->ni", m, d) * (1.0 + he[:, None] / radii[None])
    up = vals[1, good] - 0.5 * (e[:, 0] ** 2 / (radii[0] + he) + e[:, 1] ** 2 / (radii[1] + he))
    assert np.allclose(de[oj[good], oi[good]], e[:, 0], rtol=1e-12, atol=1e-15)
    assert np.allclose(dn[oj[good], oi[good]], e[:, 1], rtol=1e-12, atol=1e-15)
    assert np.allclose(du[oj[good], oi[good]], up, rtol=1e-12, atol=1e-15)
    assert extent[0] == pytest.approx(pi[okm].min()) and extent[3] == pytest.approx(pj[okm].max())
    # the block's statistics: the largest |d_up| and horizontal correction
    assert extent[4] == pytest.approx(np.abs(up).max(), rel=1e-12)
    assert np.sqrt(extent[5]) == pytest.approx(np.hypot(e[:, 0], e[:, 1]).max(), rel=1e-12)


def _lattice(tmp_path, spec, w, h, cell_m, cells_factor):
    """The lattice built over a hole-free w × h DSM (heights 300 … 3000 m), with room
    for cells_factor × its cells in nodes."""
    ds = gdal.Open(_dsm(tmp_path / "in.tif", w, h, cell_m, False, gdal.GDT_Float64, NODATA,
                        holes=False))
    grid = RasterGrid(ds.GetGeoTransform(), ds.RasterXSize, ds.RasterYSize,
                      ds.GetProjection())
    return lattice.build_lattice(spec, grid, 300.0, 3000.0, 1e-4, n_cells=w * h * cells_factor)


def test_lattice_points_is_lattice_interpolate(tmp_path, spec, monkeypatch):
    """kernels.interpolate against Lattice.interpolate's numpy code at random points
    of a built lattice (with its per-box stencil offsets and the ray-trace table's
    vertical shift)."""
    lat = _lattice(tmp_path, spec, 200, 160, 600.0, 50)
    assert lat.off is not None and lat.shift is not None
    rng = np.random.default_rng(2)
    n = 3000
    gi, gj = rng.uniform(0, 199, n), rng.uniform(0, 159, n)
    h = rng.uniform(400.0, 2900.0, n)
    fields = list(range(len(cells.FIELDS) + len(lattice.IMAGE_FIELDS)))
    got = kernels.interpolate(lat, gi, gj, h, fields)
    monkeypatch.setenv("STEREO_REFRACTION_NUMBA", "0")
    ref = lat.interpolate(gi, gj, h, fields)
    monkeypatch.setenv("STEREO_REFRACTION_NUMBA", "1")
    fin = np.isfinite(ref)
    assert fin.mean() > 0.5
    assert np.array_equal(got, ref, equal_nan=True)          # the same sums, bit for bit
    # on node planes (where the lattice's own checks lie) too: once an ulp apart in s,
    # a point went to the box below, whose stencil crossed a kink (10 mm off)
    k = rng.integers(0, lat.h_nodes.size - 1, n)
    on_i = lat.i_nodes[rng.integers(1, lat.i_nodes.size - 1, n)]
    on_j = lat.j_nodes[rng.integers(1, lat.j_nodes.size - 1, n)]
    s_nodes = lat.h_nodes[k]
    hh = 2 * s_nodes - lat.to_s(on_i, on_j, s_nodes)             # s -> h, as _axis_error
    got = kernels.interpolate(lat, on_i, on_j, hh, fields)
    monkeypatch.setenv("STEREO_REFRACTION_NUMBA", "0")
    ref = lat.interpolate(on_i, on_j, hh, fields)
    assert np.array_equal(got, ref, equal_nan=True)


def test_sum_squares_is_fsum():
    """kernels.sum_squares against math.fsum (exactly rounded) over the finite values,
    on values of mixed sizes where a naive sum loses digits."""
    import math

    rng = np.random.default_rng(3)
    a = rng.normal(size=(300, 200)) * 10.0 ** rng.integers(-8, 4, size=(300, 200))
    a[rng.random(a.shape) < 0.1] = np.nan
    ref = math.fsum((a[np.isfinite(a)] ** 2).tolist())
    assert kernels.sum_squares(a) == pytest.approx(ref, rel=1e-15)
    assert kernels.sum_squares(np.full((3, 4), np.nan)) == 0.0


def test_a_block_failing_its_check_is_corrected_exactly(tmp_path, spec, monkeypatch):
    """When a block's sample of interpolated cells disagrees with exact correction
    (forced here: every check 'differs' by 1 m) the whole block is corrected cell by
    cell, in both paths: the raster is then the ACCURACY=0 one, and no cell counts
    as interpolated."""
    src = _dsm(tmp_path / "in.tif", 330, 270, 350.0, False, gdal.GDT_Float64, NODATA)
    ref, _, rref = _run(tmp_path, spec, src, "x", 0.0, "bilinear", False)
    monkeypatch.setattr(blocks, "difference_m", lambda a, b, mpc: np.ones(a.shape[1]))
    for flag in ("1", "0"):
        monkeypatch.setenv("STEREO_REFRACTION_NUMBA", flag)
        got, _, res = _run(tmp_path, spec, src, flag, 1e-4, "bilinear", False)
        assert res["cells_interpolated"] == 0, flag
        assert res["cells_exact"] == rref["cells_exact"], flag
        assert res["CELLS_REJECTED"] == rref["CELLS_REJECTED"], flag
        assert np.array_equal(np.isnan(got), np.isnan(ref)), flag
        assert np.nanmax(np.abs(got - ref)) <= 1e-9, flag


def test_grid_fast_maps_compiled_are_the_numpy_ones(monkeypatch):
    """grid._Interp2 (the fast cell index ↔ lon/lat maps) compiled against its numpy
    code, bit for bit, inside and outside its nodes."""
    x0, y0, _ = geodesy.CrsTransform("EPSG:32633").from_geodetic(LON0, LAT0, 0.0)
    grid = RasterGrid((float(x0), 30.0, 0.0, float(y0), 0.0, -30.0), 900, 700, "EPSG:32633")
    fwd, inv = grid._fast_maps()
    rng = np.random.default_rng(4)
    i, j = rng.uniform(-5, 905, 5000), rng.uniform(-5, 705, 5000)
    (lon, lat), ok = fwd(i, j)
    (ii, jj), ok2 = inv(lon, lat)
    monkeypatch.setenv("STEREO_REFRACTION_NUMBA", "0")
    (lon_n, lat_n), ok_n = fwd(i, j)
    (ii_n, jj_n), ok2_n = inv(lon, lat)
    assert 0 < np.count_nonzero(~ok) < ok.size
    assert np.array_equal(ok, ok_n) and np.array_equal(ok2, ok2_n)
    for a, b, m in ((lon, lon_n, ok), (lat, lat_n, ok), (ii, ii_n, ok2), (jj, jj_n, ok2)):
        assert np.array_equal(a[m], b[m])


def test_inside_boxes_compiled_are_the_numpy_ones(tmp_path, spec, monkeypatch):
    """lattice._inside_boxes (the boxes whose image points are proven inside both
    formats) compiled, over the interpolated boxes only, against its numpy stencil
    reductions: the same answer wherever cells are interpolated, and both kinds of
    answer occur (the raster reaches beyond the photos)."""
    lat = _lattice(tmp_path, spec, 330, 270, 350.0, 5)
    got = lattice._inside_boxes(lat, spec)
    monkeypatch.setenv("STEREO_REFRACTION_NUMBA", "0")
    ref = lattice._inside_boxes(lat, spec)
    used = ~lat.exact_box
    assert np.array_equal(got[used], ref[used])
    assert 0 < np.count_nonzero(got[used]) < np.count_nonzero(used)
    assert not got[lat.exact_box].any()

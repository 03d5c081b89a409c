"""The linearized lattice across the kinks of a radial distortion table
(core/dsm/kinks.py) against exact correction, which is computed by the corrector in
back-projection mode, independently of the linearization (cells.exact_corrections).

The cases: the identity the method rests on (image mode without distortion gives
back-projection mode's point), the cells of the kinked boxes of a real lattice
(where plain interpolation errs by millimetres), the compiled and numpy
evaluations bit for bit, a wrong Jacobian caught by the checks, whole runs against
ACCURACY = 0, and a pair without a table (no model).
"""
import dataclasses
import types

import dsm_testing
import numpy as np
import pytest
from osgeo import gdal

from stereo_refraction.processing.core.correction import correct
from stereo_refraction.processing.core.dsm import blocks, cells, kernels, kinks, lattice, run
from stereo_refraction.processing.core.dsm.grid import RasterGrid
from stereo_refraction.processing.core.formats import cameras

NODATA = dsm_testing.NODATA


@pytest.fixture(scope="module")
def spec():
    return dsm_testing.spec_of(dsm_testing.metric_pair())


def _terrain(w, h):
    jj, ii = np.mgrid[0:h, 0:w].astype(float)
    return 1300.0 + 700.0 * np.sin(ii / 19.0) * np.cos(jj / 27.0) + 2.0 * ii + 1.5 * jj


@pytest.fixture(scope="module")
def built(tmp_path_factory, spec):
    """A lattice over a 260 × 220 DSM of 400 m cells (most of the model) with room for
    a fine lattice, and the raster's heights."""
    a = _terrain(260, 220)
    path = dsm_testing.write_dsm(tmp_path_factory.mktemp("k") / "t.tif", a, "EPSG:32633",
                                 400.0)
    ds = gdal.Open(path)
    grid = RasterGrid(ds.GetGeoTransform(), ds.RasterXSize, ds.RasterYSize,
                      ds.GetProjection())
    from stereo_refraction.processing.core.dsm import heights

    summary = heights.summarize_band(ds.GetRasterBand(1), NODATA)
    lat = lattice.build_lattice(spec, grid, summary.h_min, summary.h_max, 1e-4,
                                n_cells=a.size * 20, heights=summary)
    return lat, grid, a, path


def _cells_in_kink_boxes(lat, a):
    """The raster cells (i, j, h) whose box the model linearizes."""
    jj, ii = np.mgrid[0:a.shape[0], 0:a.shape[1]]
    i, j, h = ii.ravel().astype(float), jj.ravel().astype(float), a.ravel()
    s = lat.to_s(i, j, h)
    k = lat._locate(s, lat.h_nodes)[0]
    b = lat._locate(j, lat.j_nodes)[0]
    c = lat._locate(i, lat.i_nodes)[0]
    sel = lat.kinks.box[k, b, c]
    return i[sel], j[sel], h[sel]


def _error_m(values, exact, grid):
    """Largest difference (m) over di, dj (times the cell size) and dh per point."""
    d = np.abs(values[:3] - exact[:3])
    mpc = grid.metres_per_cell()
    d[0] *= mpc[0]
    d[1] *= mpc[1]
    return d.max(axis=0)


def test_image_mode_without_distortion_is_back_projection(spec, built):
    """K(ξ): the corrector given the undistorted image points of a cell's straight
    back-projection, with the distortion off, gives the point back-projection mode
    gives (distortion on), to the last bit: what the linearization rests on."""
    _, grid, _, _ = built
    rng = np.random.default_rng(1)
    n = 3000
    i, j = rng.uniform(0, 259, n), rng.uniform(0, 219, n)
    h = rng.uniform(300.0, 2800.0, n)
    ecef = grid.to_ecef(i, j, h)
    back = correct.correct_pair(spec.left, spec.right, spec.camera_left, spec.camera_right,
                                spec.options(), points_ecef=ecef)
    (x1, y1), (x2, y2) = cells.image_points(spec, ecef)
    xi = kinks.undistort(spec, np.stack([x1, y1, x2, y2]))
    assert 1e-4 < np.abs(xi - np.stack([x1, y1, x2, y2])).max() < 1e-2   # µm: a real δ
    img = correct.correct_pair(spec.left, spec.right, spec.camera_left, spec.camera_right,
                               dataclasses.replace(spec.options(), distortion=False),
                               image=tuple(xi))
    ok = back["ok"]
    assert ok.mean() > 0.9
    assert np.array_equal(img["ok"], ok)
    assert np.array_equal(img["after"][ok], back["after"][ok])


def test_kinked_cells_against_exact_correction(spec, built):
    """Every cell of the linearized boxes, against exact correction: within 0.05 mm
    (half the accuracy, what the checks demand); plain interpolation of the same
    cells errs by millimetres (the kink is there)."""
    lat, grid, a, _ = built
    assert lat.kinks is not None and lat.kinks.n_boxes > 20
    i, j, h = _cells_in_kink_boxes(lat, a)
    assert i.size > 1000
    got = kinks.evaluate(lat.kinks, lat, spec, i, j, h, range(len(cells.FIELDS)))
    ok, _, ex = cells.exact_corrections(spec, grid, i, j, h)
    assert ok.all() and np.all(np.isfinite(got))
    err = _error_m(got, ex, grid)
    assert err.max() <= 5e-5
    # the ENU fields too (d_east, d_north, d_up)
    assert np.abs(got[3:6] - ex[3:6]).max() <= 5e-5
    # (where the lattice corrected the stencil's nodes: some only serve these boxes)
    plain = _error_m(lat.interpolate(i, j, h, range(3)), ex, grid)
    assert np.isfinite(plain).sum() > 100
    assert np.nanmax(plain) > 1e-3
    # the rows asked for do not change a row's value
    three = kinks.evaluate(lat.kinks, lat, spec, i, j, h, range(3))
    assert np.array_equal(three, got[:3])


def test_compiled_and_numpy_evaluations_agree(spec, built, monkeypatch):
    """kernels.kink_points against kinks._interpolate_numpy, bit for bit, in and out
    of the linearized boxes (NaN out of them), on the cells and at random points."""
    lat, _, a, _ = built
    i, j, h = _cells_in_kink_boxes(lat, a)
    rng = np.random.default_rng(4)
    n = 4000
    i = np.concatenate([i[:4000], rng.uniform(0, 259, n)])
    j = np.concatenate([j[:4000], rng.uniform(0, 219, n)])
    h = np.concatenate([h[:4000], rng.uniform(300.0, 2800.0, n)])
    rows = list(range(kinks.N_ROWS))
    ref = kinks._interpolate_numpy(lat.kinks, lat, i, j, h, rows)
    got = np.full((len(rows), i.size), np.nan)
    arr = kernels.lattice_arrays(lat)
    kernels.kink_points(i, j, h, lat.kinks.columns(rows), len(rows), lat.kinks.node_index,
                        lat.kinks.box, arr["geo"], arr["nint"],
                        arr["orders"], arr["off_i"], arr["off_j"], arr["has_off"],
                        arr["shift"], arr["has_shift"], got)
    assert np.isfinite(ref[0]).sum() > 4000 and np.isnan(ref[0]).sum() > 1000
    assert np.array_equal(got, ref, equal_nan=True)
    with_numba = kinks.evaluate(lat.kinks, lat, spec, i, j, h, range(3))
    monkeypatch.setenv("STEREO_REFRACTION_NUMBA", "0")
    assert np.array_equal(kinks.evaluate(lat.kinks, lat, spec, i, j, h, range(3)),
                          with_numba, equal_nan=True)


def test_compiled_combination_is_radial_factor(spec):
    """kernels.kink_combine against kinks.radial_factor and the numpy sum, bit for
    bit, on radii across the whole table (its nodes included) and rows with a NaN;
    a radius of 0 (where undistort leaves its grid look-up) makes it decline."""
    tables = kinks._scale_grids(spec)
    assert tables is not None                     # the Metric Camera's radial tables
    rng = np.random.default_rng(7)
    n, m = 3, 5000
    r_max = spec.camera_left.distortion.max_radius_mm
    radii = rng.uniform(0.0, 1.1 * r_max, (2, m))
    nodes = spec.camera_left.distortion.table_radius_mm
    nodes = nodes[nodes > 0]
    radii[0, :nodes.size] = nodes                 # exactly on the table's kinks
    v = np.vstack([rng.normal(size=(3 * n, m)), radii])
    v[1, 17] = np.nan
    out = np.full((n, m), np.nan)
    assert kernels.kink_combine(v, n, *tables, out)
    u = kinks.radial_factor(spec, v[-2:])
    ref = v[:n] + (u[0] * v[n:3 * n:2] + u[1] * v[n + 1:3 * n:2])
    ref[:, 17] = np.nan
    assert np.array_equal(out, ref, equal_nan=True)
    v[-1, 3] = 0.0
    assert not kernels.kink_combine(v, n, *tables, np.full((n, m), np.nan))


def test_a_wrong_jacobian_is_caught_by_the_checks(spec, built, monkeypatch):
    """With the central differences' step 1000× too large (J wrong by ~K‴·h²) most
    boxes fail their checks and stay exact; with it 10⁴× too large, all do.  (The
    checks are samples: a box whose error peaks between them passed once, with
    0.15 mm at a cell against 0.05 mm at its checks.  With the right step the
    cells of these boxes err by µm: test_kinked_cells_against_exact_correction.)"""
    lat, grid, _, _ = built
    good_boxes = lat.kinks.n_boxes
    monkeypatch.setattr(kinks, "STEP_MM", 10.0)
    model, _, checked = kinks.build(lat, spec, grid, 1e-4)
    assert model is None or model.n_boxes < 0.5 * good_boxes
    assert checked <= 5e-5
    monkeypatch.setattr(kinks, "STEP_MM", 100.0)
    assert kinks.build(lat, spec, grid, 1e-4)[0] is None


def test_linearized_run_against_every_cell_exact(tmp_path, spec, built):
    """The whole run: the raster with the linearized boxes against ACCURACY = 0 (every
    cell exact) within the accuracy; its cells counted; ACCURACY_CHECKED covers them."""
    _, _, _, path = built
    a = run.correct_dsm(path, tmp_path / "lin.tif", spec, accuracy_m=1e-4, mode="serial",
                        cells_per_node=0.05)
    b = run.correct_dsm(path, tmp_path / "ex.tif", spec, accuracy_m=0.0, mode="serial")
    assert a["cells_linearized"] > 1000 and a["lattice_kink_boxes"] > 0
    assert b["cells_linearized"] == 0
    assert a["cells_exact"] < a["cells_linearized"]
    x = gdal.Open(str(tmp_path / "lin.tif")).ReadAsArray()
    y = gdal.Open(str(tmp_path / "ex.tif")).ReadAsArray()
    assert np.array_equal(x == NODATA, y == NODATA)
    assert np.abs(x - y)[x != NODATA].max() <= 1e-4
    assert 0 < a["ACCURACY_CHECKED"] <= 1e-4


def test_a_block_check_failing_on_linearized_cells(tmp_path, spec, built, monkeypatch):
    """The block runner's sample checks draw from the linearized cells too: a
    linearized value off by 1 m (forced) fails its block's check, and the block is
    corrected exactly, so the raster stays within the accuracy of ACCURACY = 0."""
    _, _, _, path = built
    real = kinks.evaluate

    def off(*args, **kw):
        out = real(*args, **kw)
        return out + 1.0 / 400.0            # a quarter of a cell: 1 m
    # the block runner's evaluation only (the lattice's own checks keep the real one)
    monkeypatch.setattr(blocks, "kinks", types.SimpleNamespace(evaluate=off))
    a = run.correct_dsm(path, tmp_path / "bad.tif", spec, accuracy_m=1e-4, mode="serial",
                        cells_per_node=0.05)
    monkeypatch.undo()
    run.correct_dsm(path, tmp_path / "ex.tif", spec, accuracy_m=0.0, mode="serial")
    assert a["lattice_kink_boxes"] > 0 and a["cells_linearized"] == 0
    assert a["ACCURACY_CHECKED"] <= 1e-4
    x = gdal.Open(str(tmp_path / "bad.tif")).ReadAsArray()
    y = gdal.Open(str(tmp_path / "ex.tif")).ReadAsArray()
    assert np.abs(x - y)[x != NODATA].max() <= 1e-4


def test_no_table_no_model(tmp_path, built):
    """A pair whose cameras have no radial table (Brown: smooth) gets no model, nor
    does a run with the distortion off."""
    lat, grid, _, _ = built
    left, right, cam = dsm_testing.metric_pair()
    brown = cameras.Camera.create("brown", cam.focal_length_mm, cam.format_mm,
                                  cam.principal_point_mm,
                                  {"model": "brown", "k1": 1e-9, "k2": 0.0, "k3": 0.0,
                                   "p1": 0.0, "p2": 0.0})
    assert kinks.build(lat, cells.CorrectionSpec(left, right, brown, brown), grid,
                       1e-4)[0] is None
    assert kinks.build(lat, cells.CorrectionSpec(left, right, cam, cam, distortion=False),
                       grid, 1e-4)[0] is None

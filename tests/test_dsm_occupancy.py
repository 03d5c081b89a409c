"""The lattice only where the raster has cells (processing/core/dsm/heights.py and
lattice.build_lattice(heights=...), method.md §9).

The height summary is checked against brute force numpy; the lattice built from
it must give the very raster the full lattice gives (the same nodes where cells
land, the same checks there), both within ACCURACY of exact correction, for fewer
exact corrections; and a summary that lies (claims lower heights than the raster
has) must cost time, never accuracy: a cell landing in a box taken for empty is
corrected exactly.
"""
import dsm_testing
import numpy as np
import pytest
from osgeo import gdal

from stereo_refraction.processing.core.dsm import (blocks, cells, heights, kernels, kinks,
                                                  lattice, run)
from stereo_refraction.processing.core.dsm.grid import RasterGrid

NODATA = dsm_testing.NODATA


@pytest.fixture(scope="module")
def pair():
    return dsm_testing.metric_pair()


_spec = dsm_testing.spec_of


def _terrain(w, h):
    """Sloped terrain with relief (300 … 2100 m: a box column holds a few of the
    lattice's 100 m levels), nodata holes (NaN) and single nodata cells."""
    jj, ii = np.mgrid[0:h, 0:w].astype(float)
    a = (1200.0 + 700.0 * np.sin(ii / 13.0) * np.cos(jj / 19.0) + 4.0 * ii - 2.5 * jj
         + 150.0 * np.sin((ii + 2 * jj) / 5.0))
    a[20:31, 40:57] = np.nan
    a[5, 7] = np.nan
    a[h - 1, :9] = np.nan
    a[:, w - 1][::3] = np.nan
    return a


_write = dsm_testing.write_dsm


def _read(path):
    ds = gdal.Open(str(path))
    b = ds.GetRasterBand(1)
    a = b.ReadAsArray().astype(float)
    nd = b.GetNoDataValue()
    if nd is not None and not np.isnan(nd):
        a[a == nd] = np.nan
    return a


def _brute(a, valid, t):
    """Per tile of t × t cells, min and max of the valid cells, one tile at a time."""
    ty, tx = -(-a.shape[0] // t), -(-a.shape[1] // t)
    lo, hi = np.full((ty, tx), np.nan), np.full((ty, tx), np.nan)
    for r in range(ty):
        for c in range(tx):
            v = a[r * t:(r + 1) * t, c * t:(c + 1) * t][valid[r * t:(r + 1) * t,
                                                              c * t:(c + 1) * t]]
            if v.size:
                lo[r, c], hi[r, c] = v.min(), v.max()
    return lo, hi


# layouts of the input (GDAL blocks), tile sides, the window budget (cells: small
# ones make many windows), nodata value
SUMMARY_CASES = [
    ((), 16, heights.WINDOW_CELLS, NODATA),                         # strips of rows
    (("TILED=YES", "BLOCKXSIZE=32", "BLOCKYSIZE=32"), 16, 3000, NODATA),
    (("TILED=YES", "BLOCKXSIZE=16", "BLOCKYSIZE=16"), 32, 2000, NODATA),
    ((), 16, 700, None),                                            # NaN only
    (("TILED=YES", "BLOCKXSIZE=48", "BLOCKYSIZE=16"), 16, 5000, 0.0),
    (("TILED=YES", "BLOCKXSIZE=80", "BLOCKYSIZE=112"), 32, 1500, NODATA),  # lcm ≫ window
]


@pytest.mark.parametrize("compiled", [True, False], ids=["numba", "numpy"])
@pytest.mark.parametrize("dtype", [gdal.GDT_Float64, gdal.GDT_Float32], ids=["f64", "f32"])
@pytest.mark.parametrize("options,tile,window,nodata", SUMMARY_CASES)
def test_summary_against_brute_force(tmp_path, monkeypatch, options, tile, window, nodata,
                                     dtype, compiled):
    """summarize_band against per-tile brute force, through kernels.tile_reduce and
    through the numpy code (heights._reduce), on float64 and float32 bands."""
    assert kernels.enabled(), "numba is part of make setup: the compiled path must run"
    if not compiled:
        monkeypatch.setenv("STEREO_REFRACTION_NUMBA", "0")
    a = _terrain(203, 150)
    # the nodata value stored as a height, and an all-invalid tile
    nd = NODATA if nodata is None else nodata
    a[60:64, 100:120] = nd
    a[96:128, 0:32] = np.nan
    path = _write(tmp_path / "h.tif", a, "EPSG:32633", 100.0, options, nodata=nodata,
                  dtype=dtype)
    monkeypatch.setattr(heights, "WINDOW_CELLS", window)
    ds = gdal.Open(path)              # (kept: a band outlives no dataset)
    band = ds.GetRasterBand(1)
    got = heights.summarize_band(band, band.GetNoDataValue(), tile=tile)
    raw = band.ReadAsArray().astype(float)
    valid = np.isfinite(raw) & ((raw != nodata) if nodata is not None else True)
    lo, hi = _brute(raw, valid, tile)
    assert got.tile == tile and got.tile_min.shape == lo.shape
    assert np.array_equal(got.tile_min, lo, equal_nan=True)
    assert np.array_equal(got.tile_max, hi, equal_nan=True)
    assert np.isnan(got.tile_min[96 // tile, 0])         # an all-invalid tile
    assert got.n_valid == valid.sum()
    assert (got.h_min, got.h_max) == (raw[valid].min(), raw[valid].max())
    # the cells holding the nodata value: invalid, unless the band has none
    assert valid[60:64, 100:120].all() == (nodata is None)
    assert (got.h_min == NODATA) == (nodata is None)
    assert np.isnan(got.tile_min).sum() < got.tile_min.size
    # the array form agrees
    arr = heights.summarize_array(raw, nodata, tile)
    assert np.array_equal(arr.tile_min, lo, equal_nan=True)
    assert np.array_equal(arr.tile_max, hi, equal_nan=True)


def test_summary_with_a_second_reader(tmp_path, monkeypatch):
    """Two reader threads (second_band) give the one reader's summary and hand on
    every window once; without a second handle one reader does it all; a read
    failing in the second thread, or a cancel, is not a summary."""
    a = _terrain(203, 150)
    a[96:128, 0:32] = np.nan
    path = _write(tmp_path / "h.tif", a, "EPSG:32633", 100.0,
                  ("TILED=YES", "BLOCKXSIZE=32", "BLOCKYSIZE=32"))
    monkeypatch.setattr(heights, "WINDOW_CELLS", 3000)       # many windows
    ds = gdal.Open(path)
    band = ds.GetRasterBand(1)
    one = heights.summarize_band(band, NODATA, tile=16)
    held = []

    def second():
        held.append(gdal.Open(path))
        return held[-1].GetRasterBand(1)

    for other in (second, lambda: None):
        seen = []
        two = heights.summarize_band(band, NODATA, tile=16, second_band=other,
                                     on_window=lambda c0, r0, d: seen.append((c0, r0, d.shape)))
        assert np.array_equal(two.tile_min, one.tile_min, equal_nan=True)
        assert np.array_equal(two.tile_max, one.tile_max, equal_nan=True)
        assert two.n_valid == one.n_valid == np.isfinite(a).sum()
        assert len(seen) == len(set(seen)) > 4
        assert sum(r * c for _, _, (r, c) in seen) == a.size     # every cell once

    class Failing:
        def ReadAsArray(self, *args):
            raise RuntimeError("a broken second reader")

        def FlushCache(self):
            pass

    with pytest.raises(RuntimeError, match="broken second reader"):
        heights.summarize_band(band, NODATA, tile=16, second_band=Failing)
    calls = []
    assert heights.summarize_band(band, NODATA, tile=16, second_band=second,
                                  cancelled=lambda: calls.append(1) or len(calls) > 3) is None


def test_column_ranges_against_brute_force():
    a = _terrain(203, 150)
    s = heights.summarize_array(a, None, 16)
    rng = np.random.default_rng(3)
    c_lo = np.sort(rng.integers(-3, 200, 12))
    c_hi = c_lo + rng.integers(0, 40, 12)
    r_lo = np.sort(rng.integers(-3, 140, 9))
    r_hi = r_lo + rng.integers(0, 30, 9)
    lo, hi = s.column_ranges(c_lo, c_hi, r_lo, r_hi)
    for b in range(r_lo.size):
        for k in range(c_lo.size):
            # the tiles overlapping the cells, in cells
            rows = slice(max(r_lo[b], 0) // 16 * 16, (min(r_hi[b], 149) // 16 + 1) * 16)
            cols = slice(max(c_lo[k], 0) // 16 * 16, (min(c_hi[k], 202) // 16 + 1) * 16)
            v = a[rows, cols]
            v = v[np.isfinite(v)]
            assert lo[b, k] == (v.min() if v.size else np.inf)
            assert hi[b, k] == (v.max() if v.size else -np.inf)


@pytest.mark.parametrize("w,h,expected", [(100, 100, 16), (4000, 4000, 16),
                                          (16000, 16000, 16), (16001, 16000, 32),
                                          (200000, 100000, 256)])
def test_tile_size_keeps_the_summary_small(w, h, expected):
    t = heights.tile_size(w, h)
    assert t == expected
    assert -(-w // t) * -(-h // t) <= heights.MAX_TILES
    assert t == 16 or -(-w // (t // 2)) * -(-h // (t // 2)) > heights.MAX_TILES


def _lattices(pair, path):
    """(spec, grid, summary) of a raster file, as run.correct_dsm makes them."""
    ds = gdal.Open(path)
    band = ds.GetRasterBand(1)
    grid = RasterGrid(ds.GetGeoTransform(), ds.RasterXSize, ds.RasterYSize,
                      ds.GetProjection(), 0.0)
    return _spec(pair), grid, heights.summarize_band(band, band.GetNoDataValue())


@pytest.mark.parametrize("tile", [16, 1])
def test_every_cell_lands_in_an_occupied_box(tmp_path, pair, tile):
    """The occupancy is conservative: locate every valid cell in the lattice as the
    block runner does (Lattice.window) and find its box occupied.  (Tiles of one
    cell: the columns' ranges are the cells' own, so the shift s − h (−10 … 0.4 m
    here) must be accounted for: a plateau a little above a level of s whose
    cells lie below it in s.)"""
    a = _terrain(160, 120)
    path = _write(tmp_path / "t.tif", a, "EPSG:32633", 1000.0)
    spec, grid, summary = _lattices(pair, path)
    first = lattice.build_lattice(spec, grid, summary.h_min, summary.h_max, 1e-4,
                                  n_cells=a.size / 0.05, heights=summary)
    assert first.shift is not None                   # the ray-traced levels: s = h + shift
    shift = float(first.to_s(np.array([40.0]), np.array([80.0]), np.zeros(1))[0])
    assert shift < -2.0
    level = first.h_nodes[np.searchsorted(first.h_nodes, 1200.0)]
    a[60:100, 20:60] = level - 0.5 * shift           # h above the level, s below it
    summary = heights.summarize_array(a, None, tile)
    lat = lattice.build_lattice(spec, grid, summary.h_min, summary.h_max, 1e-4,
                                n_cells=a.size / 0.05, heights=summary)
    assert np.array_equal(lat.h_nodes, first.h_nodes)
    occ = lat.occupied
    assert 0 < occ.sum() < (0.5 if tile > 1 else 0.3) * occ.size
    jj, ii = np.nonzero(np.isfinite(a))
    plan = lat.window(0, 0, a.shape[1], a.shape[0], jj, ii, a[jj, ii])
    inside = (plan.s >= lat.h_nodes[0]) & (plan.s <= lat.h_nodes[-1])
    assert inside.all()
    assert occ[plan.box].all()
    # and not much more: most occupied boxes hold a cell
    held = np.zeros_like(occ)
    held[plan.box] = True
    assert held.sum() > 0.3 * occ.sum()
    # the unoccupied boxes are exact; only the occupied ones were checked
    assert lat.exact_box[~occ].all()
    assert np.count_nonzero(occ & ~lat.exact_box) <= lat.n_checks <= np.count_nonzero(occ)


def test_stencil_nodes_against_brute_force(tmp_path, pair):
    """_stencil_nodes (the nodes the boxes' stencils read) by enumerating each box's
    stencil with Lattice.stencil_start and its offsets."""
    a = _terrain(160, 120)
    path = _write(tmp_path / "t.tif", a, "EPSG:32633", 1000.0)
    spec, grid, summary = _lattices(pair, path)
    lat = lattice.build_lattice(spec, grid, summary.h_min, summary.h_max, 1e-4,
                                n_cells=a.size / 0.05, heights=summary)
    assert lat.off is not None and len(np.unique(lat.off[0])) > 1   # offsets in use
    rng = np.random.default_rng(1)
    boxes = rng.random(lat.exact_box.shape) < 0.002
    got = lattice._stencil_nodes(lat, boxes)
    want = np.zeros(got.shape, bool)
    oi, oj, oh = lat.orders
    nz, ny, nx = got.shape
    for k, b, c in zip(*np.nonzero(boxes)):
        k0 = lat.stencil_start(k, oh, nz)
        b0 = lat.stencil_start(b, oj, ny, lat.off[1][k, b, c])
        c0 = lat.stencil_start(c, oi, nx, lat.off[0][k, b, c])
        want[k0:k0 + oh, b0:b0 + oj, c0:c0 + oi] = True
    assert want.sum() > 100
    assert np.array_equal(got, want)


def _three_runs(tmp_path, pair, monkeypatch, src, cells_per_node, **spec):
    """correct_dsm of ``src`` with the occupancy lattice, the full lattice (no
    height summary) and ACCURACY = 0: their results and rasters."""
    kw = dict(mode="serial", cells_per_node=cells_per_node)
    occ = run.correct_dsm(src, tmp_path / "occ.tif", _spec(pair, **spec), **kw)
    exact = run.correct_dsm(src, tmp_path / "exact.tif", _spec(pair, **spec),
                            accuracy_m=0.0, mode="serial")

    def full_lattice(*args, **kw):
        kw["heights"] = None
        return lattice.build_lattice(*args, **kw)

    with monkeypatch.context() as m:
        m.setattr(run, "build_lattice", full_lattice)
        full = run.correct_dsm(src, tmp_path / "full.tif", _spec(pair, **spec), **kw)
    rasters = [_read(tmp_path / n) for n in ("occ.tif", "full.tif", "exact.tif")]
    return occ, full, exact, rasters


@pytest.mark.parametrize("crs,cell_m", [("EPSG:32633", 1000.0), ("EPSG:4326", 1000.0)])
def test_occupancy_gives_the_full_lattice_raster(tmp_path, pair, monkeypatch, crs, cell_m):
    """The same raster as the full lattice's, to 1e-9 m, when both lattices have the
    same nodes: the node budget (cells_per_node) stops both at 65 × 49 × 24 nodes
    (without it the full lattice refines further for the sake of boxes no cell
    lands in: the next test)."""
    a = _terrain(160, 120)
    src = _write(tmp_path / "in.tif", a, crs, cell_m)
    occ, full, _, (o, f, e) = _three_runs(tmp_path, pair, monkeypatch, src, 0.13)
    assert np.array_equal(np.isnan(o), np.isnan(f)) and np.array_equal(np.isnan(o),
                                                                       np.isnan(e))
    assert np.isnan(o).sum() == np.isnan(a).sum() + occ["CELLS_REJECTED"]
    assert occ["lattice_nodes"] == full["lattice_nodes"] == (65, 49, 24)
    assert np.nanmax(np.abs(o - f)) <= 1e-9
    assert np.nanmax(np.abs(o - e)) <= 1e-4
    assert np.nanmax(np.abs(f - e)) <= 1e-4
    # the lattice did the work, on a part of its boxes, for fewer exact corrections
    assert occ["cells_interpolated"] > 0.6 * occ["CELLS_CORRECTED"]
    assert occ["cells_interpolated"] == full["cells_interpolated"]
    assert occ["CELLS_REJECTED"] > 3000                 # beyond the photos' coverage
    assert occ["lattice_occupied_boxes"] < 0.5 * occ["lattice_boxes"]
    assert full["lattice_occupied_boxes"] == full["lattice_boxes"]
    assert occ["lattice_checks"] < 0.5 * full["lattice_checks"]
    assert occ["lattice_corrections"] < 0.6 * full["lattice_corrections"]
    assert 0 < occ["ACCURACY_CHECKED"] <= 1e-4


def test_closed_form_model_without_table_levels(tmp_path, pair, monkeypatch):
    """A closed-form refraction model: no ray-trace table, so s = h and the lattice's
    levels span the raster's range, cubic along h."""
    a = _terrain(160, 120)
    src = _write(tmp_path / "in.tif", a, "EPSG:32633", 1000.0)
    occ, full, _, (o, f, e) = _three_runs(tmp_path, pair, monkeypatch, src, 0.13,
                                          model_name="saastamoinen")
    assert occ["lattice_nodes"] == full["lattice_nodes"]
    assert occ["lattice_nodes"][2] < 10                 # levels of ~450 m, not 100 m
    assert np.nanmax(np.abs(o - f)) <= 1e-9
    assert np.nanmax(np.abs(o - e)) <= 1e-4
    assert occ["cells_interpolated"] > 0.6 * occ["CELLS_CORRECTED"]
    assert occ["lattice_occupied_boxes"] < 0.8 * occ["lattice_boxes"]
    assert occ["lattice_corrections"] < 0.8 * full["lattice_corrections"]


def test_refinement_decides_on_occupied_boxes(tmp_path, pair, monkeypatch):
    """With a budget for more nodes, the full lattice refines at least as far as the
    occupancy lattice, which decides on the boxes cells land in only (on Debian 12
    the full one refines across once more: an axis check in a box no cell lands in
    errs by mm; on Debian 13's PROJ and numpy that check stays just below the
    threshold).  Both rasters stay within ACCURACY of exact correction."""
    a = _terrain(160, 120)
    src = _write(tmp_path / "in.tif", a, "EPSG:32633", 500.0)
    occ, full, _, (o, f, e) = _three_runs(tmp_path, pair, monkeypatch, src, 0.05)
    assert occ["lattice_nodes"][0] >= 65                   # it did refine (from 9)
    assert all(a <= b for a, b in zip(occ["lattice_nodes"], full["lattice_nodes"]))
    assert np.nanmax(np.abs(o - e)) <= 1e-4 and np.nanmax(np.abs(f - e)) <= 1e-4
    assert occ["cells_interpolated"] > 0.8 * occ["CELLS_CORRECTED"]
    assert occ["lattice_corrections"] < 0.6 * full["lattice_corrections"]


def test_exact_node_corrections_drop(tmp_path, pair, monkeypatch):
    """Count the points build_lattice hands to exact correction (nodes and checks):
    fewer with the summary, and Lattice.n_corrections says how many."""
    a = _terrain(160, 120)
    path = _write(tmp_path / "t.tif", a, "EPSG:32633", 1000.0)
    spec, grid, summary = _lattices(pair, path)
    counts = []
    real = cells.exact_corrections

    def counting(spec, grid, i, *args, **kw):
        counts[-1] += np.size(i)
        return real(spec, grid, i, *args, **kw)

    real_image = kinks._image_mode

    def counting_image(spec, grid, xi, *args):
        # the linearized lattice's corrections from image points (kinks.py)
        counts[-1] += xi.shape[1]
        return real_image(spec, grid, xi, *args)

    monkeypatch.setattr(lattice.cells, "exact_corrections", counting)
    monkeypatch.setattr(kinks, "_image_mode", counting_image)
    lats = []
    for summ in (None, summary):
        counts.append(0)
        lats.append(lattice.build_lattice(spec, grid, summary.h_min, summary.h_max, 1e-4,
                                          n_cells=a.size / 0.05, heights=summ))
    full, occ = lats
    assert [full.n_corrections, occ.n_corrections] == counts
    assert counts[1] < 0.6 * counts[0]
    assert full.i_nodes.size == occ.i_nodes.size and full.h_nodes.size == occ.h_nodes.size
    # the nodes left out are those of no occupied box's stencil: NaN there only
    nf = len(cells.FIELDS)
    corrected = np.all(np.isfinite(occ.values[:nf]), axis=0)
    need = lattice._stencil_nodes(occ, occ.occupied & ~occ.exact_box)
    assert corrected[need].all()
    assert corrected.sum() < 0.6 * np.isfinite(full.values[0]).sum()
    # where both corrected a node, the same values (to the rounding of the
    # corrector's chunks: 2e-12 cells seen); image coordinates at every node any
    # stencil of an occupied box may use, and only there
    both = corrected & np.all(np.isfinite(full.values[:nf]), axis=0)
    assert np.abs(occ.values[:, both] - full.values[:, both]).max() < 1e-10
    reach = lattice._reach(occ, occ.occupied)
    assert 0.2 * reach.size < reach.sum() < 0.8 * reach.size
    assert np.array_equal(occ.values[nf:, reach], full.values[nf:, reach], equal_nan=True)
    assert np.isnan(occ.values[nf:, ~reach]).all()
    # the occupied boxes are as the full lattice has them (exact or not, stencils;
    # some off centre: next to a kink)
    o = occ.occupied
    assert np.count_nonzero(o & ~occ.exact_box & ((occ.off[0] != 1) | (occ.off[1] != 1))) > 50
    assert np.array_equal(occ.exact_box[o], full.exact_box[o])
    assert np.array_equal(occ.off[0][o & ~occ.exact_box], full.off[0][o & ~occ.exact_box])
    assert np.array_equal(occ.off[1][o & ~occ.exact_box], full.off[1][o & ~occ.exact_box])
    assert np.array_equal(occ.inside_box[o & ~occ.exact_box],
                          full.inside_box[o & ~occ.exact_box])
    assert occ.inside_box[o & ~occ.exact_box].mean() > 0.3


def test_a_cell_in_an_unoccupied_box_is_corrected_exactly(tmp_path, pair, monkeypatch):
    """A summary that claims the raster's highest half lower than it is: the boxes
    those cells land in are taken for empty, exact, their nodes not corrected; the
    run is as right as with the true summary, only with more exact cells."""
    a = _terrain(160, 120)
    src = _write(tmp_path / "in.tif", a, "EPSG:32633", 1000.0)
    kw = dict(mode="serial", cells_per_node=0.05)
    said = []
    true = run.correct_dsm(src, tmp_path / "true.tif", _spec(pair), log=said.append, **kw)
    # the log says how many of the occupied boxes are interpolated
    n_interp = true["lattice_occupied_boxes"] - true["lattice_exact_boxes"]
    assert any(f"{n_interp} of {true['lattice_occupied_boxes']} occupied boxes interpolated"
               in line for line in said), said
    run.correct_dsm(src, tmp_path / "exact.tif", _spec(pair), accuracy_m=0.0, mode="serial")
    real = heights.summarize_band

    def lying(band, nodata, **kw):
        s = real(band, nodata, **kw)
        mid = 0.5 * (s.h_min + s.h_max)
        lie = heights.HeightSummary(s.tile, s.width, s.height, np.minimum(s.tile_min, mid),
                                    np.minimum(s.tile_max, mid), s.n_valid)
        lie.h_min, lie.h_max = s.h_min, s.h_max     # the range itself is right
        return lie

    monkeypatch.setattr(heights, "summarize_band", lying)
    lied = run.correct_dsm(src, tmp_path / "lied.tif", _spec(pair), **kw)
    t, l_, e = (_read(tmp_path / n) for n in ("true.tif", "lied.tif", "exact.tif"))
    assert np.array_equal(np.isnan(l_), np.isnan(e))
    assert np.nanmax(np.abs(l_ - e)) <= 1e-4
    assert np.nanmax(np.abs(l_ - t)) <= 1e-4
    # slower: the cells above the claimed heights went exact
    high = np.isfinite(e) & (a > 0.5 * (np.nanmin(a) + np.nanmax(a)) + 200.0)
    assert high.sum() > 1000
    assert lied["cells_exact"] >= true["cells_exact"] + 0.8 * high.sum()
    assert lied["lattice_occupied_boxes"] < true["lattice_occupied_boxes"]
    assert lied["CELLS_CORRECTED"] == true["CELLS_CORRECTED"]


def test_the_halo_bound_covers_every_cell(tmp_path, pair):
    """The block runner's halo follows Lattice.max_shift_cells: with a summary that
    holds heights in one tile only (the model's centre, where the horizontal shift
    is least), few nodes are corrected, and the bound must still reach the shift of
    the raster's cells (exact corrections of all of them), with the halo's margin."""
    a = _terrain(160, 120)
    path = _write(tmp_path / "t.tif", a, "EPSG:32633", 1000.0)
    spec, grid, summary = _lattices(pair, path)
    lo = np.full_like(summary.tile_min, np.nan)
    hi = np.full_like(summary.tile_max, np.nan)
    lo[3, 4], hi[3, 4] = summary.tile_min[3, 4], summary.tile_max[3, 4]
    one = heights.HeightSummary(summary.tile, summary.width, summary.height, lo, hi, 256)
    lat = lattice.build_lattice(spec, grid, summary.h_min, summary.h_max, 1e-4,
                                n_cells=a.size / 0.05, heights=one)
    assert lat.occupied.sum() < 0.02 * lat.occupied.size
    jj, ii = np.nonzero(np.isfinite(a))
    ok, _, ex = cells.exact_corrections(spec, grid, ii, jj, a[jj, ii])
    cell_max = np.abs(ex[:2, ok]).max()
    nodes = np.abs(lat.values[:2])
    # the halo is ceil(1.5 · max_shift_cells) + 3 cells (run.py): the nodes alone
    # would not cover the cells' shift with that margin, the bound does
    assert 1.5 * np.nanmax(nodes) < cell_max
    assert 1.5 * lat.max_shift_cells() >= cell_max


@pytest.mark.parametrize("options", [("TILED=YES", "BLOCKXSIZE=256", "BLOCKYSIZE=256"), ()])
def test_height_pass_tiles_serve_the_blocks(tmp_path, pair, monkeypatch, options):
    """The height pass hands the tiles it decoded to the blocks (blocks.TileSeeds):
    on a tiled input no tile is decoded twice, on a striped one the tiles its windows
    held are not; the raster is the one decoding every tile again gives, and no
    tile is left held after the run (nor after a failed one)."""
    a = _terrain(600, 530)
    src = _write(tmp_path / "in.tif", a, "EPSG:32633", 150.0, options=options)
    decodes = []
    real = blocks._band

    def counting(job):
        decodes.append(1)
        return real(job)

    monkeypatch.setattr(blocks, "_band", counting)
    kw = dict(mode="serial", cells_per_node=0.5)
    run.correct_dsm(src, tmp_path / "seeded.tif", _spec(pair), **kw)
    seeded = len(decodes)
    assert not blocks._seeds and blocks._seeds_bytes[0] == 0
    monkeypatch.setattr(blocks, "SEED_MB", 0.0)
    decodes.clear()
    run.correct_dsm(src, tmp_path / "decoded.tif", _spec(pair), **kw)
    tiles = (-(-600 // blocks.BLOCK)) * (-(-530 // blocks.BLOCK))
    assert len(decodes) == tiles
    assert seeded == (0 if options else seeded) and seeded < tiles
    # (to 1e-9 m: two runs in one process differ by ~4e-10 m, seeded or not; they did
    # before the seeds too)
    x, y = _read(tmp_path / "seeded.tif"), _read(tmp_path / "decoded.tif")
    assert np.array_equal(np.isnan(x), np.isnan(y))
    assert np.nanmax(np.abs(x - y)) <= 1e-9
    # a run that fails after the height pass leaves no tile held
    monkeypatch.setattr(blocks, "SEED_MB", 160.0)

    def failing(*args, **kw):
        assert blocks._seeds                      # the pass seeded tiles
        raise RuntimeError("lattice failed")

    monkeypatch.setattr(run, "build_lattice", failing)
    with pytest.raises(RuntimeError, match="lattice failed"):
        run.correct_dsm(src, tmp_path / "failed.tif", _spec(pair), **kw)
    assert not blocks._seeds and blocks._seeds_bytes[0] == 0


def test_a_run_clears_only_its_own_tiles(monkeypatch):
    """blocks.clear_tiles(run_id) forgets that run's cached and seeded tiles and keeps
    another's (QGIS may run two corrections at once), their byte counts with them."""
    monkeypatch.setattr(blocks, "_tiles", blocks.OrderedDict())
    monkeypatch.setattr(blocks, "_seeds", {})
    monkeypatch.setattr(blocks, "_tiles_bytes", [0])
    monkeypatch.setattr(blocks, "_seeds_bytes", [0])
    for run_id in ("a", "b"):
        blocks.TileSeeds("x.tif", 1, run_id, 512, 300)(0, 0, np.zeros((300, 512)))
        with blocks._tiles_lock:
            blocks._remember((run_id, "x.tif", 1, 0, 9, 9), np.zeros((4, 4)))
    # (the window is the raster: its 2 × 2 tiles, the lower ones 44 rows high)
    assert len(blocks._seeds) == 2 * 4 and blocks._seeds_bytes[0] == 2 * 300 * 512 * 8
    blocks.clear_tiles("a")
    assert {k[0] for k in blocks._seeds} == {"b"} and {k[0] for k in blocks._tiles} == {"b"}
    assert blocks._seeds_bytes[0] == 300 * 512 * 8 and blocks._tiles_bytes[0] == 16 * 8
    blocks.clear_tiles()
    assert not blocks._seeds and not blocks._tiles
    assert blocks._seeds_bytes[0] == 0 and blocks._tiles_bytes[0] == 0

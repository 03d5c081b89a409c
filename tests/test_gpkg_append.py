"""core.formats.gpkg_append against GDAL writing the same features one by one.

The oracle is OGR itself: the same empty GeoPackage is filled once with
ogr.Layer.CreateFeature and once with PointAppender; the files must agree row for row
(ids, attributes, geometry bytes), in their extent, feature count, triggers and
R-tree, and stay valid GeoPackages (GDAL's validate_gpkg) that OGR goes on editing
correctly.  No QGIS.
"""
import sqlite3

import numpy as np
import pytest
from osgeo import gdal, ogr, osr

from stereo_refraction.processing.core.formats import gpkg_append

gdal.UseExceptions()

#: (name, OGR type, values for row i: a function)
FIELDS = [
    ("name", ogr.OFTString, lambda i: None if i % 7 == 3 else f"Pünkt {i} «ü»"),
    ("count", ogr.OFTInteger, lambda i: None if i % 5 == 1 else i * 3 - 100),
    ("big", ogr.OFTInteger64, lambda i: (1 << 40) + i),
    ("value", ogr.OFTReal, lambda i: None if i % 4 == 2 else i * 0.125 - 3.3),
]


def make_empty(path, epsg=32633, has_z=True, spatial_index="YES", table="pts", fill=None):
    """A point GeoPackage as GDAL creates it (the sink's way): empty, or with the
    features ``fill`` (fill_with_ogr's arguments) written one by one before closing."""
    srs = osr.SpatialReference()
    srs.ImportFromEPSG(epsg)
    ds = ogr.GetDriverByName("GPKG").CreateDataSource(str(path))
    lyr = ds.CreateLayer(table, srs, ogr.wkbPoint25D if has_z else ogr.wkbPoint,
                         [f"SPATIAL_INDEX={spatial_index}"])
    for name, kind, _ in FIELDS:
        lyr.CreateField(ogr.FieldDefn(name, kind))
    if fill is not None:
        write_features(lyr, *fill)
    ds = None
    return str(path)


def sample(n, seed=0, lon_like=False):
    rng = np.random.default_rng(seed)
    if lon_like:
        x, y = rng.uniform(12.0, 14.5, n), rng.uniform(51.5, 53.5, n)
    else:
        x, y = rng.uniform(3.3e5, 4.1e5, n), rng.uniform(5.7e6, 5.9e6, n)
    z = rng.uniform(-50.0, 2500.0, n)
    rows = [[f(i) for _, _, f in FIELDS] for i in range(n)]
    return rows, x, y, z


def fill_with_ogr(path, rows, x, y, z, fids=None):
    """Features written to an existing file by OGR."""
    ds = ogr.Open(path, 1)
    write_features(ds.GetLayer(0), rows, x, y, z, fids)
    ds = None


def write_features(lyr, rows, x, y, z, fids=None):
    for k, row in enumerate(rows):
        f = ogr.Feature(lyr.GetLayerDefn())
        for (name, _, _), v in zip(FIELDS, row):
            if v is None:
                f.SetFieldNull(name)
            else:
                f.SetField(name, v)
        if fids is not None:
            f.SetFID(fids[k])
        g = ogr.Geometry(ogr.wkbPoint25D if z is not None else ogr.wkbPoint)
        if z is not None:
            g.AddPoint(float(x[k]), float(y[k]), float(z[k]))
        else:
            g.AddPoint_2D(float(x[k]), float(y[k]))
        f.SetGeometry(g)
        assert lyr.CreateFeature(f) == 0


def fill_with_appender(path, rows, x, y, z, chunk=37, fid_name=None, names=None):
    names = names or [n for n, _, _ in FIELDS]
    app = gpkg_append.PointAppender(path, names, fid_name)
    for s in range(0, len(rows), chunk):
        app.append([list(r) for r in rows[s:s + chunk]], x[s:s + chunk], y[s:s + chunk],
                    None if z is None else z[s:s + chunk])
    app.finish()
    return app


def dump(path, table="pts"):
    """Everything but the timestamp: rows, contents, counts, triggers, extensions, R-tree."""
    con = sqlite3.connect(path)
    tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master")}

    def q(sql):
        words = sql.replace("(", " ").replace("'", " ").split()
        needed = [w.strip('"') for w in words if w.startswith(("gpkg_", "rtree_", "sqlite_s"))
                  and not w.startswith("rtreecheck")]
        if any(n not in tables for n in needed):
            return None
        return con.execute(sql).fetchall()
    out = {
        "rows": q(f'SELECT * FROM "{table}" ORDER BY fid'),
        "types": q(f'SELECT typeof(name), typeof(count), typeof(big), typeof(value) '
                   f'FROM "{table}" ORDER BY fid'),
        "contents": q("SELECT table_name, data_type, identifier, description, min_x, min_y, "
                      "max_x, max_y, srs_id FROM gpkg_contents"),
        "ogr": q("SELECT * FROM gpkg_ogr_contents"),
        "columns": q(f'PRAGMA table_info("{table}")'),
        "geometry_columns": q("SELECT * FROM gpkg_geometry_columns"),
        "extensions": q("SELECT * FROM gpkg_extensions ORDER BY extension_name"),
        "triggers": sorted(q("SELECT name, sql FROM sqlite_master WHERE type = 'trigger'")),
        "sequence": q("SELECT * FROM sqlite_sequence"),
        "rtree": q(f"SELECT * FROM rtree_{table}_geom ORDER BY id"),
        "check": q(f"SELECT rtreecheck('rtree_{table}_geom')"),
    }
    con.close()
    return out


def validate(path):
    from osgeo_utils.samples import validate_gpkg

    assert validate_gpkg.check(path, abort_at_first_error=False, warning_msg=False) == []


@pytest.mark.parametrize("n,epsg,has_z,lon_like,with_fids", [
    (1, 32633, True, False, False),
    (500, 32633, True, False, False),          # several chunks, projected
    (300, 4326, True, True, False),            # geographic
    (200, 4326, False, True, False),           # 2D table
    (250, 32633, True, False, True),           # ids given (the input's fid), with gaps
])
def test_appender_gives_the_file_ogr_gives(tmp_path, n, epsg, has_z, lon_like, with_fids):
    rows, x, y, z = sample(n, seed=n, lon_like=lon_like)
    z = z if has_z else None
    fids = None
    names = None
    if with_fids:
        fids = (np.cumsum(np.random.default_rng(1).integers(1, 5, n)) + 10).tolist()
        rows = [[f] + r for f, r in zip(fids, rows)]
        names = ["fid"] + [nm for nm, _, _ in FIELDS]
    a = make_empty(tmp_path / "a.gpkg", epsg, has_z,
                   fill=([r[1:] for r in rows] if with_fids else rows, x, y, z, fids))
    b = make_empty(tmp_path / "b.gpkg", epsg, has_z)
    app = fill_with_appender(b, rows, x, y, z, fid_name="fid" if with_fids else None,
                             names=names)
    da, db = dump(a), dump(b)
    for key in da:
        assert da[key] == db[key], key
    assert db["check"] == [("ok",)] and len(db["rtree"]) == n == app.count
    assert ("text",) in {t[:1] for t in db["types"]}           # text as TEXT, not BLOB
    validate(b)


def test_geometry_blobs_are_gdals(tmp_path):
    """The blobs byte for byte as GDAL writes a PointZ and a Point."""
    rows, x, y, z = sample(20, seed=4)
    for has_z in (True, False):
        path = make_empty(tmp_path / f"g{has_z}.gpkg", has_z=has_z,
                          fill=(rows, x, y, z if has_z else None))
        con = sqlite3.connect(path)
        stored = [r[0] for r in con.execute("SELECT geom FROM pts ORDER BY fid")]
        srs_id = con.execute("SELECT srs_id FROM gpkg_geometry_columns").fetchone()[0]
        con.close()
        assert gpkg_append.point_blobs(x, y, z if has_z else None, srs_id) == stored


def test_the_rtree_answers_like_brute_force_and_ogr_keeps_it_right(tmp_path):
    rows, x, y, z = sample(3000, seed=8)
    path = make_empty(tmp_path / "r.gpkg")
    fill_with_appender(path, rows, x, y, z, chunk=700)
    ds = ogr.Open(path, 1)
    lyr = ds.GetLayer(0)
    rng = np.random.default_rng(2)
    fid = np.arange(1, len(x) + 1)
    for _ in range(10):
        x0, y0 = rng.uniform(3.3e5, 4.1e5), rng.uniform(5.7e6, 5.9e6)
        x1, y1 = x0 + rng.uniform(1e3, 3e4), y0 + rng.uniform(1e3, 8e4)
        lyr.SetSpatialFilterRect(x0, y0, x1, y1)
        got = sorted(f.GetFID() for f in lyr)
        inside = (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
        assert got == fid[inside].tolist()
    lyr.SetSpatialFilter(None)
    # the triggers are back: OGR's own edits keep the index and the count right
    f = ogr.Feature(lyr.GetLayerDefn())
    f.SetGeometry(ogr.CreateGeometryFromWkt("POINT Z (500000 6000000 10)"))
    assert lyr.CreateFeature(f) == 0
    moved = lyr.GetFeature(5)
    moved.SetGeometry(ogr.CreateGeometryFromWkt("POINT Z (100000 5000000 1)"))
    assert lyr.SetFeature(moved) == 0
    assert lyr.DeleteFeature(7) == 0
    ds = None
    con = sqlite3.connect(path)
    assert con.execute("SELECT rtreecheck('rtree_pts_geom')").fetchone() == ("ok",)
    assert con.execute("SELECT minx, miny FROM rtree_pts_geom WHERE id = 5").fetchone() == (
        100000.0, 5000000.0)
    assert con.execute("SELECT count(*) FROM rtree_pts_geom WHERE id = 7").fetchone() == (0,)
    new = con.execute("SELECT max(fid) FROM pts").fetchone()[0]
    assert new == len(x) + 1
    assert con.execute("SELECT minx FROM rtree_pts_geom WHERE id = ?", (new,)).fetchone() == (
        500000.0,)
    assert con.execute("SELECT feature_count FROM gpkg_ogr_contents").fetchone() == (len(x),)
    con.close()
    validate(path)


def test_abort_leaves_the_empty_file_as_it_was(tmp_path):
    rows, x, y, z = sample(100, seed=3)
    path = make_empty(tmp_path / "a.gpkg")
    before = dump(path)
    app = gpkg_append.PointAppender(path, [n for n, _, _ in FIELDS])
    app.append(rows, x, y, z)
    app.abort()
    app.abort()                                    # twice is harmless
    after = dump(path)
    assert after == before and after["rows"] == [] and after["triggers"]
    validate(path)


@pytest.mark.parametrize("spoil,match", [
    ("rows", "not empty"),
    ("no-rtree", "no R-tree"),
    ("columns", "are not the fields"),
    ("fid", "is not the primary key"),
    ("two-tables", "2 feature tables"),
])
def test_a_file_not_as_expected_is_refused_untouched(tmp_path, spoil, match):
    path = make_empty(tmp_path / "a.gpkg", spatial_index="NO" if spoil == "no-rtree" else "YES")
    names = [n for n, _, _ in FIELDS]
    fid_name = None
    if spoil == "rows":
        rows, x, y, z = sample(3)
        fill_with_ogr(path, rows, x, y, z)
    elif spoil == "columns":
        names = names[::-1]
    elif spoil == "fid":
        names, fid_name = ["id"] + names, "id"
    elif spoil == "two-tables":
        ds = ogr.Open(path, 1)
        ds.CreateLayer("other", None, ogr.wkbPoint)
        ds = None
    before = dump(path)
    with pytest.raises(gpkg_append.GpkgLayoutError, match=match):
        gpkg_append.PointAppender(path, names, fid_name)
    assert dump(path) == before


def test_a_failing_chunk_rolls_everything_back(tmp_path):
    """A row the table refuses (a duplicate id) fails the append; abort then leaves the
    file as QGIS created it."""
    rows, x, y, z = sample(10, seed=5)
    path = make_empty(tmp_path / "a.gpkg")
    before = dump(path)
    names = ["fid"] + [n for n, _, _ in FIELDS]
    app = gpkg_append.PointAppender(path, names, "fid")
    app.append([[i + 1] + r for i, r in enumerate(rows)], x, y, z)
    with pytest.raises(sqlite3.IntegrityError):
        app.append([[1] + rows[0]], x[:1], y[:1], z[:1])
    app.abort()
    assert dump(path) == before

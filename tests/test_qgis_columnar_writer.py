"""correctpoints' columnar GeoPackage writer (point_writing.ColumnarWriter) against the
QGIS sink (PointWriter): the same input through both must give the same file, table
for table (schema, ids, attributes, geometry bytes, extent, counts, triggers, R-tree);
the fast path is taken only where that holds, and a cancel or a failure in it leaves
nothing (issue 9)."""
import os
import sqlite3

import numpy as np
import pytest


@pytest.fixture(scope="module")
def sim(metric_sim):
    return metric_sim(6)


def add_typed_fields(path):
    """32/64-bit integers, NULLs and names that clash with the added fields."""
    from osgeo import ogr

    ds = ogr.Open(path, 1)
    lyr = ds.GetLayer(0)
    for name, kind in (("count", ogr.OFTInteger), ("big", ogr.OFTInteger64),
                       ("D_East", ogr.OFTString), ("miss_after_m", ogr.OFTReal)):
        lyr.CreateField(ogr.FieldDefn(name, kind))
    for f in lyr:
        i = f.GetFID()
        if i % 3:
            f.SetField("count", i * 7 - 50)
        f.SetField("big", (1 << 41) + i)
        f.SetField("D_East", f"östlich {i}" if i % 4 else None)
        if i % 5:
            f.SetField("miss_after_m", i / 8)
        lyr.SetFeature(f)
    ds = None


def delete_some(path, fids=(2, 9, 10, 30)):
    from osgeo import ogr

    ds = ogr.Open(path, 1)
    for fid in fids:
        ds.GetLayer(0).DeleteFeature(fid)
    ds = None


#: name -> (make_layer keywords, image mode, what is done to the file after)
INPUTS = {
    "spoiled-geographic": (dict(extra="spoil"), True, None),
    "spoiled-projected": (dict(crs="EPSG:32633", extra="spoil"), True, None),
    "typed-and-clashing": (dict(extra="spoil"), True, add_typed_fields),
    "fid-gaps": (dict(), True, delete_some),
    "point-mode-2d-input": (dict(with_image=False, with_z=False), False, None),
}


@pytest.fixture
def writers_used(monkeypatch):
    """The class of the writer of every run."""
    from stereo_refraction.processing.algorithms import point_writing

    used = []
    original = point_writing.open_writer

    def spy(*args, **kwargs):
        writer = original(*args, **kwargs)
        used.append(type(writer).__name__)
        return writer

    monkeypatch.setattr(point_writing, "open_writer", spy)
    return used


def make_input(helpers, sim, tmp_path, name):
    kwargs, image, after = INPUTS[name]
    kwargs = dict(kwargs)
    if kwargs.get("extra") == "spoil":
        kwargs["extra"] = helpers.spoil
    layer = helpers.make_layer(sim, tmp_path / "in.gpkg", **kwargs)
    if after:
        after(layer)
    return layer, image


def run_into(helpers, folder, layer, cams, image, **extra):
    folder.mkdir()
    params = helpers.base_params(folder, layer, cams, image)
    if not image:
        for key in ("CHECK_X_FIELD", "CHECK_Y_FIELD", "CHECK_Z_FIELD"):
            params.pop(key)
        params["Z_FIELD"] = "h"
    params.update(extra)
    return helpers.run(params)


def dump(path):
    """A GeoPackage's content but gpkg_contents.last_change, and OGR's view of it."""
    from osgeo import ogr

    con = sqlite3.connect(path)
    table = con.execute("SELECT table_name FROM gpkg_contents").fetchone()[0]

    def q(sql):
        return con.execute(sql).fetchall()

    out = {
        "rows": q(f'SELECT * FROM "{table}" ORDER BY fid'),
        "types": q(f'SELECT typeof("left"), typeof("name") FROM "{table}" ORDER BY fid'),
        "columns": q(f'PRAGMA table_info("{table}")'),
        "contents": q("SELECT table_name, data_type, identifier, description, min_x, min_y, "
                      "max_x, max_y, srs_id FROM gpkg_contents"),
        "srs": q("SELECT * FROM gpkg_spatial_ref_sys ORDER BY srs_id"),
        "ogr_contents": q("SELECT * FROM gpkg_ogr_contents"),
        "geometry_columns": q("SELECT * FROM gpkg_geometry_columns"),
        "extensions": q("SELECT * FROM gpkg_extensions ORDER BY table_name, extension_name"),
        "triggers": sorted(q("SELECT name, tbl_name, sql FROM sqlite_master "
                             "WHERE type = 'trigger'")),
        "sequence": q("SELECT * FROM sqlite_sequence"),
        "rtree": q(f'SELECT * FROM "rtree_{table}_geom" ORDER BY id'),
        "rtreecheck": q(f"SELECT rtreecheck('rtree_{table}_geom')"),
    }
    con.close()
    ds = ogr.Open(path)
    lyr = ds.GetLayer(0)
    defn = lyr.GetLayerDefn()
    out["ogr_schema"] = (lyr.GetName(), lyr.GetGeomType(), lyr.GetFIDColumn(),
                         lyr.GetSpatialRef().ExportToWkt(),
                         [(defn.GetFieldDefn(i).GetName(), defn.GetFieldDefn(i).GetTypeName(),
                           defn.GetFieldDefn(i).GetWidth())
                          for i in range(defn.GetFieldCount())])
    out["ogr_count"] = lyr.GetFeatureCount()
    return out


def validate(path):
    from osgeo_utils.samples import validate_gpkg

    assert validate_gpkg.check(path, abort_at_first_error=False, warning_msg=False) == []


@pytest.mark.parametrize("name", list(INPUTS))
def test_both_writers_give_the_same_file(qgis_app, tmp_path, sim, helpers, monkeypatch,
                                         writers_used, name):
    from stereo_refraction.processing.algorithms import correct_points, point_writing

    monkeypatch.setattr(correct_points, "CHUNK", 13)           # several chunks
    layer, image = make_input(helpers, sim, tmp_path, name)
    cams = helpers.write_cameras(sim, tmp_path / "cams.json")
    fast = run_into(helpers, tmp_path / "fast", layer, cams, image)
    monkeypatch.setattr(point_writing, "columnar_problem", lambda *a: "forced (test)")
    sink = run_into(helpers, tmp_path / "sink", layer, cams, image)
    assert writers_used == ["ColumnarWriter", "PointWriter"]
    for key in ("POINTS_IN", "POINTS_CORRECTED", "POINTS_REJECTED"):
        assert fast[key] == sink[key]
    a, b = dump(fast["OUTPUT"]), dump(sink["OUTPUT"])
    for key in b:
        assert a[key] == b[key], key
    assert a["rtreecheck"] == [("ok",)]
    assert len(a["rows"]) == len(a["rtree"]) == a["ogr_count"] == fast["POINTS_CORRECTED"] > 0
    assert a["ogr_contents"][0][1] == fast["POINTS_CORRECTED"]
    assert {t for t, _ in a["types"]} <= {"text", "null"}           # TEXT, never BLOB
    if INPUTS[name][0].get("extra"):
        assert fast["POINTS_REJECTED"] > 0
    assert dump(fast["ERRORS"])["rows"] == dump(sink["ERRORS"])["rows"]
    validate(fast["OUTPUT"])


def test_the_rtree_of_a_run_answers_like_brute_force(qgis_app, tmp_path, sim, helpers,
                                                     writers_used):
    from osgeo import ogr

    layer, image = make_input(helpers, sim, tmp_path, "spoiled-projected")
    cams = helpers.write_cameras(sim, tmp_path / "cams.json")
    res = run_into(helpers, tmp_path / "run", layer, cams, image)
    assert writers_used == ["ColumnarWriter"]
    ds = ogr.Open(res["OUTPUT"])
    lyr = ds.GetLayer(0)
    pts = {f.GetFID(): f.GetGeometryRef().GetPoint() for f in lyr}
    fid = np.array(sorted(pts))
    xy = np.array([pts[i][:2] for i in fid])
    rng = np.random.default_rng(3)
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    for _ in range(12):
        a, b = np.sort(rng.uniform(lo, hi, (2, 2)), axis=0)
        lyr.SetSpatialFilterRect(a[0], a[1], b[0], b[1])
        got = sorted(f.GetFID() for f in lyr)
        inside = np.all((xy >= a) & (xy <= b), axis=1)
        assert got == fid[inside].tolist()


def test_an_unexpected_file_falls_back_to_the_sink(qgis_app, tmp_path, sim, helpers,
                                                   monkeypatch, writers_used):
    from stereo_refraction.processing.core.formats import gpkg_append

    def refuse(self, path, names, fid_name=None):
        raise gpkg_append.GpkgLayoutError(f"{path}: refused (test)")

    layer, image = make_input(helpers, sim, tmp_path, "spoiled-geographic")
    cams = helpers.write_cameras(sim, tmp_path / "cams.json")
    fast = run_into(helpers, tmp_path / "fast", layer, cams, image)
    monkeypatch.setattr(gpkg_append.PointAppender, "__init__", refuse)
    back = run_into(helpers, tmp_path / "back", layer, cams, image)
    assert writers_used == ["ColumnarWriter", "PointWriter"]
    a, b = dump(fast["OUTPUT"]), dump(back["OUTPUT"])
    assert a["rows"] == b["rows"] and a["contents"] == b["contents"]
    assert not [f for f in os.listdir(tmp_path / "back") if ".partial" in f]


@pytest.mark.parametrize("how", ["cancel", "failing-append", "failing-finish"])
def test_cancel_or_failure_on_the_fast_path_leaves_nothing(qgis_app, tmp_path, sim, helpers,
                                                           monkeypatch, writers_used, how):
    import processing
    from qgis.core import QgsProcessingContext, QgsProcessingException, QgsProcessingFeedback

    from stereo_refraction.processing.algorithms import correct_points
    from stereo_refraction.processing.core.formats import gpkg_append

    class CancelAfterFirstChunk(QgsProcessingFeedback):
        def setProgress(self, value):  # noqa: N802
            self.cancel()

    calls = []
    append = gpkg_append.PointAppender.append

    def failing_append(self, *args):
        calls.append(self.path)
        if len(calls) == 2:
            raise sqlite3.OperationalError("database or disk is full")
        return append(self, *args)

    def failing_finish(self):
        calls.append(self.path)
        self.con.execute("COMMIT")     # a commit that went through, then a failure
        self.con.execute("BEGIN")
        raise sqlite3.OperationalError("disk I/O error")

    monkeypatch.setattr(correct_points, "CHUNK", 5)
    if how == "failing-append":
        monkeypatch.setattr(gpkg_append.PointAppender, "append", failing_append)
    elif how == "failing-finish":
        monkeypatch.setattr(gpkg_append.PointAppender, "finish", failing_finish)
    layer, image = make_input(helpers, sim, tmp_path, "spoiled-geographic")
    cams = helpers.write_cameras(sim, tmp_path / "cams.json")
    out = tmp_path / "out"
    out.mkdir()
    params = helpers.base_params(out, layer, cams, image)
    params["REPORT"] = str(out / "r.html")
    feedback = CancelAfterFirstChunk() if how == "cancel" else QgsProcessingFeedback()
    match = "canceled" if how == "cancel" else "OUTPUT: writing failed: .*(full|I/O)"
    with pytest.raises(QgsProcessingException, match=match):
        processing.run("stereorefraction:correctpoints", params,
                       context=QgsProcessingContext(), feedback=feedback)
    assert writers_used == ["ColumnarWriter"]
    assert how == "cancel" or calls
    assert os.listdir(out) == []


@pytest.mark.parametrize("case,problem", [
    ("gpkg", None),
    ("shp", "no plain GeoPackage"),
    ("geojson", "no plain GeoPackage"),
    ("existing", "exists already"),
    ("layername", "no plain GeoPackage"),
    ("ogr-uri", "no plain GeoPackage"),
    ("memory", "no plain GeoPackage"),
    ("temporary", "no plain GeoPackage"),
    ("layer-options", "creation options"),
    ("encoding-only", None),
    ("feature-reader", "not read through GDAL's Arrow stream"),
])
def test_the_fast_path_only_where_it_writes_the_sinks_file(qgis_app, tmp_path, sim, helpers,
                                                           case, problem):
    from qgis.core import (QgsProcessing, QgsProcessingContext,
                           QgsProcessingOutputLayerDefinition, QgsVectorLayer)

    from stereo_refraction.processing.algorithms import outputs, point_reading, point_writing
    from stereo_refraction.processing.algorithms.correct_points import CorrectPointsAlgorithm

    layer = helpers.make_layer(sim, tmp_path / "in.gpkg")
    qlayer = QgsVectorLayer(layer, "in", "ogr")
    fields, _ = outputs.fields_with(qlayer.fields(), point_writing.added_fields())
    alg = CorrectPointsAlgorithm()
    alg.initAlgorithm()
    context = QgsProcessingContext()
    lyr, ds = point_reading.plain_ogr({"INPUT": layer}, "INPUT", context, alg)
    reader = point_reading.ArrowReader(lyr, qlayer.fields(), {}, True, ds, 10)
    value = {
        "gpkg": str(tmp_path / "o.gpkg"), "shp": str(tmp_path / "o.shp"),
        "geojson": str(tmp_path / "o.geojson"), "existing": layer,
        "layername": f"{tmp_path / 'o.gpkg'}|layername=x",
        "ogr-uri": f"ogr:dbname='{tmp_path / 'o.gpkg'}' table=\"x\" (geom)",
        "memory": "memory:", "temporary": QgsProcessing.TEMPORARY_OUTPUT,
    }.get(case, str(tmp_path / "o.gpkg"))
    if case in ("layer-options", "encoding-only"):
        value = QgsProcessingOutputLayerDefinition(value)
        value.createOptions = ({"fileEncoding": "UTF-8", "layerOptions": ["FID=id"]}
                               if case == "layer-options" else {"fileEncoding": "UTF-8"})
    if case == "feature-reader":
        reader = point_reading.FeatureReader(qlayer, {}, 10)
    got = point_writing.columnar_problem(value, context, reader, fields)
    if problem is None:
        assert got is None
    else:
        assert problem in got


def test_a_field_called_fid_that_is_no_feature_id_takes_the_sink(qgis_app, tmp_path, sim,
                                                                helpers):
    """A Shapefile with an attribute "fid": QGIS's GeoPackage writer would take it as
    the feature id; the fast path leaves that case to the sink."""
    from qgis.core import (QgsProcessingContext, QgsProject, QgsVectorFileWriter,
                           QgsVectorLayer)

    from stereo_refraction.processing.algorithms import outputs, point_reading, point_writing
    from stereo_refraction.processing.algorithms.correct_points import CorrectPointsAlgorithm

    gpkg = QgsVectorLayer(helpers.make_layer(sim, tmp_path / "in.gpkg"), "in", "ogr")
    opts = QgsVectorFileWriter.SaveVectorOptions()
    opts.driverName = "ESRI Shapefile"
    shp = str(tmp_path / "in.shp")
    err = QgsVectorFileWriter.writeAsVectorFormatV3(
        gpkg, shp, QgsProject.instance().transformContext(), opts)
    assert err[0] == QgsVectorFileWriter.WriterError.NoError, err
    qlayer = QgsVectorLayer(shp, "shp", "ogr")
    assert "fid" in qlayer.fields().names()
    alg = CorrectPointsAlgorithm()
    alg.initAlgorithm()
    context = QgsProcessingContext()
    lyr, ds = point_reading.plain_ogr({"INPUT": shp}, "INPUT", context, alg)
    reader = point_reading.ArrowReader(lyr, qlayer.fields(), {}, True, ds, 10)
    fields, _ = outputs.fields_with(qlayer.fields(), point_writing.added_fields())
    got = point_writing.columnar_problem(str(tmp_path / "o.gpkg"), context, reader, fields)
    assert "fid" in got

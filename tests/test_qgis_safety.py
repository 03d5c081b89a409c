"""correctpoints never writes over its input, checks every destination before the
first feature, leaves nothing that looks complete after a failure, a cancel or a kill,
and keeps every value when field names clash (issue 10, items 1, 3, 4)."""
import hashlib
import os
from pathlib import Path

import pytest



@pytest.fixture(scope="module")
def sim(metric_sim):
    return metric_sim(5)


def digest(path):
    with open(path, "rb") as handle:
        return hashlib.sha256(handle.read()).hexdigest()


def files_in(folder):
    return sorted(os.listdir(folder))


@pytest.fixture
def setup(qgis_app, tmp_path, sim, helpers):
    layer = helpers.make_layer(sim, tmp_path / "in.gpkg")
    cams = helpers.write_cameras(sim, tmp_path / "cams.json")
    return layer, cams


@pytest.mark.parametrize("name,value", [
    ("OUTPUT", "{layer}"),
    ("ERRORS", "{layer}"),
    ("REPORT", "{layer}"),
    ("OUTPUT", "{layer}|layername=in"),
    ("ERRORS", "{layer}|layername=other"),
    ("OUTPUT", "{link}"),
    ("REPORT", "{cams}"),
])
def test_an_output_on_an_input_is_refused_before_anything_is_written(
        setup, tmp_path, sim, name, value, helpers):
    from qgis.core import QgsProcessingException

    layer, cams = setup
    link = tmp_path / "link.gpkg"
    link.symlink_to(layer)
    before = digest(layer), digest(cams)
    listing = files_in(tmp_path)
    params = helpers.base_params(tmp_path, layer, cams)
    params[name] = value.format(layer=layer, link=link, cams=cams)
    with pytest.raises(QgsProcessingException, match=f"{name}: .* is the input"):
        helpers.run(params)
    assert (digest(layer), digest(cams)) == before
    assert files_in(tmp_path) == listing           # nothing created


def test_two_outputs_on_one_file_are_refused(setup, tmp_path, helpers):
    from qgis.core import QgsProcessingException

    layer, cams = setup
    params = helpers.base_params(tmp_path, layer, cams)
    params["ERRORS"] = params["OUTPUT"]
    with pytest.raises(QgsProcessingException, match="OUTPUT and ERRORS are the same file"):
        helpers.run(params)
    assert not os.path.exists(params["OUTPUT"])


@pytest.mark.parametrize("where", ["missing-folder", "read-only-folder", "folder-in-place"])
@pytest.mark.parametrize("name", ["REPORT", "ERRORS", "OUTPUT"])
def test_an_unwritable_destination_stops_the_run_before_the_first_feature(
        setup, tmp_path, name, where, helpers):
    from qgis.core import QgsProcessingException

    layer, cams = setup
    params = helpers.base_params(tmp_path, layer, cams)
    ext = ".html" if name == "REPORT" else ".gpkg"
    if where == "missing-folder":
        target = tmp_path / "nowhere" / f"x{ext}"
        match = "does not exist"
    elif where == "read-only-folder":
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o555)
        # root writes into a 0555 folder: then take one nobody can write into
        target = (ro if os.geteuid() != 0 else Path("/proc")) / f"x{ext}"
        match = "not writable"
    else:
        target = tmp_path / f"x{ext}"
        target.mkdir()
        match = "is a folder"
    params[name] = str(target)
    with pytest.raises(QgsProcessingException, match=f"{name}: cannot write .*{match}"):
        helpers.run(params)
    for other in ("OUTPUT", "ERRORS"):
        if other != name:
            assert not os.path.exists(params[other])
    assert not [f for f in os.listdir(tmp_path) if ".partial" in f]


def test_outputs_are_written_under_a_temporary_name_and_renamed_at_the_end(
        setup, tmp_path, monkeypatch, helpers):
    """While features are written the destinations do not exist (a kill -9 leaves only
    only .partial- files); after the run only the destinations are there."""
    from stereo_refraction.processing.algorithms import point_writing

    layer, cams = setup
    params = helpers.base_params(tmp_path, layer, cams)
    params["REPORT"] = str(tmp_path / "r.html")
    (tmp_path / "out.gpkg").write_text("an old output")     # replaced by the run
    seen = []
    original = point_writing.PointWriter.write     # once a chunk

    def spy(self, *args):
        seen.append((os.path.exists(params["ERRORS"]),
                     sorted(f for f in os.listdir(tmp_path) if ".partial" in f)))
        return original(self, *args)

    monkeypatch.setattr(point_writing.PointWriter, "write", spy)
    res = helpers.run(params)
    assert seen and not seen[0][0]
    assert any(f.startswith("out.partial-") and f.endswith(".gpkg") for f in seen[0][1])
    assert any(f.startswith("err.partial-") for f in seen[0][1])
    assert res["OUTPUT"] == params["OUTPUT"] and res["REPORT"] == params["REPORT"]
    assert not [f for f in os.listdir(tmp_path) if ".partial" in f]
    from qgis.core import QgsVectorLayer

    out = QgsVectorLayer(params["OUTPUT"], "o", "ogr")
    assert out.isValid() and out.featureCount() == res["POINTS_CORRECTED"] > 0
    # the layer inside the GeoPackage has the destination's name, not the temporary one
    from osgeo import ogr

    ds = ogr.Open(params["OUTPUT"])
    assert [ds.GetLayer(i).GetName() for i in range(ds.GetLayerCount())] == ["out"]


@pytest.mark.parametrize("ext", ["shp", "gpkg", "csv", "geojson"])
def test_cancel_leaves_no_file_at_all(setup, tmp_path, monkeypatch, ext, helpers):
    import processing
    from qgis.core import QgsProcessingContext, QgsProcessingException, QgsProcessingFeedback

    from stereo_refraction.processing.algorithms import correct_points

    class CancelAfterFirstChunk(QgsProcessingFeedback):
        def setProgress(self, value):  # noqa: N802
            self.cancel()

    monkeypatch.setattr(correct_points, "CHUNK", 5)
    layer, cams = setup
    listing = files_in(tmp_path)
    params = helpers.base_params(tmp_path, layer, cams)
    params.update(OUTPUT=str(tmp_path / f"out.{ext}"), ERRORS=str(tmp_path / f"err.{ext}"),
                  REPORT=str(tmp_path / "r.html"))
    with pytest.raises(QgsProcessingException, match="canceled"):
        processing.run("stereorefraction:correctpoints", params,
                       context=QgsProcessingContext(), feedback=CancelAfterFirstChunk())
    assert files_in(tmp_path) == listing


def test_a_failure_while_writing_removes_everything(setup, tmp_path, monkeypatch, helpers):
    from qgis.core import QgsProcessingException

    from stereo_refraction.processing.algorithms import correct_points

    def boom(*args, **kwargs):
        raise OSError("disk full")

    layer, cams = setup
    listing = files_in(tmp_path)
    params = helpers.base_params(tmp_path, layer, cams)
    params.update(OUTPUT=str(tmp_path / "out.shp"), REPORT=str(tmp_path / "r.html"))
    monkeypatch.setattr(correct_points, "correction_report", boom)
    with pytest.raises((QgsProcessingException, OSError)):
        helpers.run(params)
    assert files_in(tmp_path) == listing


def test_field_name_clashes_keep_every_value(setup, tmp_path, sim, helpers):
    from qgis.core import (QgsFeatureRequest, QgsProcessingContext,
                           QgsProcessingFeedback, QgsVectorLayer)
    from stereo_refraction.processing.algorithms.compat import make_field
    import processing

    layer_path, cams = setup
    src = QgsVectorLayer(layer_path, "in", "ogr")
    mem = src.materialize(QgsFeatureRequest())
    mem.startEditing()
    for name in ("error", "d_up", "D_EAST", "d_up_in"):
        mem.addAttribute(make_field(name, str if name == "error" else float))
    mem.commitChanges()
    mem.startEditing()
    for i, f in enumerate(mem.getFeatures()):
        mem.changeAttributeValue(f.id(), mem.fields().indexOf("error"), "user text")
        mem.changeAttributeValue(f.id(), mem.fields().indexOf("d_up"), 1000.0 + i)
        mem.changeAttributeValue(f.id(), mem.fields().indexOf("D_EAST"), -5.0)
        mem.changeAttributeValue(f.id(), mem.fields().indexOf("d_up_in"), 7.0)
    # one feature rejected: an unknown photo
    first = next(mem.getFeatures())
    mem.changeAttributeValue(first.id(), mem.fields().indexOf("left"), "NOPE")
    mem.commitChanges()
    params = helpers.base_params(tmp_path, mem, cams)
    feedback = QgsProcessingFeedback()
    warnings = []
    feedback.pushWarning = warnings.append
    res = processing.run("stereorefraction:correctpoints", params,
                         context=QgsProcessingContext(), feedback=feedback)
    out = QgsVectorLayer(res["OUTPUT"], "o", "ogr")
    names = [f.name() for f in out.fields()]
    assert {"d_up", "d_east", "d_up_in", "D_EAST_in", "d_up_in2"} <= set(names)
    for f in out.getFeatures():
        assert abs(f["d_up"]) < 100                 # our correction, not the user's 1000+
        assert f["d_up_in2"] >= 1000.0 and f["D_EAST_in"] == -5.0 and f["d_up_in"] == 7.0
    err = QgsVectorLayer(res["ERRORS"], "e", "ogr")
    feats = list(err.getFeatures())
    assert len(feats) == 1
    assert "unknown photo id 'NOPE'" in feats[0]["error"]
    assert feats[0]["error_in"] == "user text"
    text = " ".join(warnings)
    assert "d_up -> d_up_in2" in text and "D_EAST -> D_EAST_in" in text
    assert "error -> error_in" in text


def test_layers_to_load_name_the_destination_not_the_temporary_file(setup, tmp_path, helpers):
    """The desktop loads the outputs listed in the context: after the rename they are
    the destinations."""
    import processing
    from qgis.core import (QgsProcessingContext, QgsProcessingFeedback,
                           QgsProcessingOutputLayerDefinition, QgsProject)

    layer, cams = setup
    params = helpers.base_params(tmp_path, layer, cams)
    for key in ("OUTPUT", "ERRORS"):
        params[key] = QgsProcessingOutputLayerDefinition(params[key], QgsProject.instance())
    context = QgsProcessingContext()
    res = processing.run("stereorefraction:correctpoints", params, context=context,
                         feedback=QgsProcessingFeedback())
    keys = sorted(context.layersToLoadOnCompletion())
    # an empty ERRORS layer is not loaded (issue 11): only the destinations, never a
    # temporary name
    expected = [str(tmp_path / "out.gpkg")]
    if res["POINTS_REJECTED"]:
        expected.append(str(tmp_path / "err.gpkg"))
    assert keys == sorted(expected)
    assert res["OUTPUT"] == str(tmp_path / "out.gpkg")


def _tables(path):
    from osgeo import ogr

    ds = ogr.Open(str(path))
    return {ds.GetLayer(i).GetName(): ds.GetLayer(i).GetFeatureCount()
            for i in range(ds.GetLayerCount())}


def _table_uri(path, table):
    """QGIS's "Save to GeoPackage…" destination: a table of a GeoPackage."""
    return f"ogr:dbname='{path}' table=\"{table}\" (geom)"


@pytest.fixture
def project_gpkg(tmp_path, setup):
    """A GeoPackage of the user's with two tables of their own (copies of the input)."""
    from osgeo import gdal

    path = tmp_path / "project.gpkg"
    for name, mode in (("keep", None), ("other", "update")):
        gdal.VectorTranslate(str(path), str(setup[0]), layerName=name, accessMode=mode,
                             format="GPKG")
    return path


def test_a_failed_run_into_a_table_keeps_the_users_table(setup, tmp_path, monkeypatch,
                                                         project_gpkg, helpers):
    """A table of an existing GeoPackage as OUTPUT (QGIS's "Save to GeoPackage…"): the
    features go to a temporary table of that file; a failed run drops it and leaves the
    table of that name as it was (QGIS's sink would have replaced it when created)."""
    from qgis.core import QgsProcessingException

    from stereo_refraction.processing.algorithms import correct_points

    def boom(*args, **kwargs):
        raise OSError("disk full")

    before = _tables(project_gpkg)
    layer, cams = setup
    params = helpers.base_params(tmp_path, layer, cams)
    params.update(OUTPUT=_table_uri(project_gpkg, "keep"), REPORT=str(tmp_path / "r.html"))
    monkeypatch.setattr(correct_points, "correction_report", boom)
    with pytest.raises((QgsProcessingException, OSError)):
        helpers.run(params)
    assert _tables(project_gpkg) == before
    from osgeo import ogr

    ds = ogr.Open(str(project_gpkg))                # (kept: its layers die with it)
    assert ds.GetLayerByName("keep").GetLayerDefn().GetFieldIndex("d_up") < 0  # theirs


def test_a_run_into_a_table_replaces_it_only_at_the_end(setup, tmp_path, monkeypatch,
                                                        project_gpkg, helpers):
    from stereo_refraction.processing.algorithms import point_writing

    layer, cams = setup
    params = helpers.base_params(tmp_path, layer, cams)
    params["OUTPUT"] = _table_uri(project_gpkg, "keep")
    seen = []
    original = point_writing.PointWriter.write

    def spy(self, *args):
        seen.append(_tables(project_gpkg))
        return original(self, *args)

    monkeypatch.setattr(point_writing.PointWriter, "write", spy)
    res = helpers.run(params)
    assert seen
    during = seen[0]
    assert set(during) - {"keep", "other"} and all("_partial_" in t
                                                   for t in set(during) - {"keep", "other"})
    assert during["keep"] == _tables(setup[0])["in"]          # still the user's table
    after = _tables(project_gpkg)
    assert set(after) == {"keep", "other"}
    assert after["keep"] == res["POINTS_CORRECTED"] > 0
    assert res["OUTPUT"].endswith("|layername=keep")
    from osgeo import ogr

    ds = ogr.Open(str(project_gpkg))
    assert ds.GetLayerByName("keep").GetLayerDefn().GetFieldIndex("d_up") >= 0
    # the spatial index went with the table
    rows = ds.ExecuteSQL('SELECT COUNT(*) FROM "rtree_keep_geom"')
    assert rows.GetNextFeature().GetField(0) == after["keep"]
    ds.ReleaseResultSet(rows)


def test_a_new_table_and_a_new_file_through_a_table_destination(setup, tmp_path, monkeypatch,
                                                                project_gpkg, helpers):
    from qgis.core import QgsProcessingException

    from stereo_refraction.processing.algorithms import correct_points

    layer, cams = setup
    params = helpers.base_params(tmp_path, layer, cams)
    params["OUTPUT"] = _table_uri(project_gpkg, "new table")
    res = helpers.run(params)
    assert _tables(project_gpkg)["new table"] == res["POINTS_CORRECTED"]
    assert set(_tables(project_gpkg)) == {"keep", "other", "new table"}
    # a file that did not exist: created by the run, removed by a failed one
    fresh = tmp_path / "fresh.gpkg"
    params["OUTPUT"] = _table_uri(fresh, "t")
    params["REPORT"] = str(tmp_path / "r.html")
    monkeypatch.setattr(correct_points, "correction_report",
                        lambda *a, **k: (_ for _ in ()).throw(OSError("disk full")))
    with pytest.raises((QgsProcessingException, OSError)):
        helpers.run(params)
    assert not fresh.exists()
    assert not [f for f in os.listdir(tmp_path) if f.startswith("fresh.gpkg")]


def test_the_input_file_is_never_a_table_destination(setup, tmp_path, helpers):
    """Neither the input's own table nor another table of its GeoPackage (as for
    ``|layername=`` destinations: the input's file is never written), and the input
    stays as it was."""
    from qgis.core import QgsProcessingException

    layer, cams = setup
    before = digest(layer)
    params = helpers.base_params(tmp_path, layer, cams)
    for table in ("in", "corrected"):
        params["OUTPUT"] = _table_uri(layer, table)
        with pytest.raises(QgsProcessingException, match="OUTPUT: .* is the input"):
            helpers.run(params)
    assert digest(layer) == before


def test_output_and_errors_as_two_tables_of_one_geopackage(setup, tmp_path, project_gpkg,
                                                           helpers, sim):
    layer, cams = setup
    params = helpers.base_params(tmp_path, layer, cams)
    params.update(OUTPUT=_table_uri(project_gpkg, "corrected"),
                  ERRORS=_table_uri(project_gpkg, "rejected"))
    res = helpers.run(params)
    tables = _tables(project_gpkg)
    assert tables["corrected"] == res["POINTS_CORRECTED"] > 0
    assert tables["rejected"] == res["POINTS_REJECTED"]
    assert tables["corrected"] + tables["rejected"] == res["POINTS_IN"]
    assert {"keep", "other"} <= set(tables) and not [t for t in tables if "_partial_" in t]


def test_a_layername_suffix_is_a_table_of_that_geopackage(setup, tmp_path, project_gpkg,
                                                          helpers):
    """``project.gpkg|layername=x`` (a layer source's form) adds or replaces the table x
    of project.gpkg, as the ogr: form does; QGIS 3.22 alone would write a file named
    ``project.gpkg|layername=x.gpkg``. A file that does not exist yet is created."""
    layer, cams = setup
    params = helpers.base_params(tmp_path, layer, cams)
    for path, table in ((project_gpkg, "keep"), (project_gpkg, "x"),
                        (tmp_path / "made.gpkg", "y")):
        params["OUTPUT"] = f"{path}|layername={table}"
        res = helpers.run(params)
        assert res["OUTPUT"] == f"{path}|layername={table}"
        assert _tables(path)[table] == res["POINTS_CORRECTED"] > 0
    assert set(_tables(project_gpkg)) == {"keep", "other", "x"}
    assert set(_tables(tmp_path / "made.gpkg")) == {"y"}
    assert not [f for f in os.listdir(tmp_path) if "|" in f or "_partial_" in f]

"""A camera file that cannot be read stops every algorithm that takes one with the
same message: the parameter's label and id, then the reason with its JSON path."""
import json

import pytest


@pytest.mark.parametrize("alg,params", [
    ("stereorefraction:correctpoints", {"INPUT": "{points}", "OUTPUT": "memory:"}),
    ("stereorefraction:correctdsm", {"INPUT": "{dsm}", "OUTPUT": "{tmp}/o.tif"}),
    ("stereorefraction:refractionprofile", {"ALTITUDE": 250, "OUTPUT": "memory:"}),
])
def test_a_broken_camera_file_is_named_the_same_everywhere(qgis_app, tmp_path, alg, params,
                                                           metric_sim, helpers):
    import processing
    from osgeo import gdal
    from qgis.core import (QgsApplication, QgsProcessingContext, QgsProcessingException,
                           QgsProcessingFeedback)

    sim = metric_sim(3)
    with open(helpers.write_cameras(sim, tmp_path / "good.json")) as handle:
        good = json.load(handle)
    name = next(iter(good["cameras"]))
    good["cameras"][name]["focal_length_mm"] = "long"
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(good))
    points = helpers.make_layer(sim, tmp_path / "in.gpkg")
    dsm = tmp_path / "dsm.tif"
    ds = gdal.GetDriverByName("GTiff").Create(str(dsm), 4, 4, 1, gdal.GDT_Float32)
    ds.SetGeoTransform((400000.0, 100.0, 0.0, 5800000.0, 0.0, -100.0))
    ds.SetProjection("EPSG:32633")
    ds = None
    values = {k: (v.format(points=points, dsm=dsm, tmp=tmp_path) if isinstance(v, str) else v)
              for k, v in params.items()}
    values["CAMERAS"] = str(bad)
    label = QgsApplication.processingRegistry().algorithmById(alg) \
        .parameterDefinition("CAMERAS").description()
    with pytest.raises(QgsProcessingException) as err:
        processing.run(alg, values, context=QgsProcessingContext(),
                       feedback=QgsProcessingFeedback())
    text = str(err.value).splitlines()[-1]        # (after "Unable to execute algorithm")
    assert text.startswith(f"{label} (CAMERAS): bad.json: ")
    assert f"cameras.{name}.focal_length_mm" in text

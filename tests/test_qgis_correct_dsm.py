"""stereorefraction:correctdsm inside QGIS (offscreen) and through qgis_process.

The input DSM is the straight-ray oracle's (processing/core/simulation/dsm.py) over a
sloped surface, written here with GDAL; the truth is the surface.
"""
import json
import os

import numpy as np
import pytest
from osgeo import gdal, osr

NODATA = -32768.0


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    from stereo_refraction.processing.core.formats import cameras
    from stereo_refraction.processing.core.geometry import geodesy
    from stereo_refraction.processing.core.physics import refraction
    from stereo_refraction.processing.core.simulation import dsm as sim_dsm
    from stereo_refraction.processing.core.simulation import simulate

    folder = tmp_path_factory.mktemp("dsm")
    sim = simulate.simulate_pair("metric_camera", grid=3, center_lon=13.4, center_lat=52.5,
                                 tilt_deg=0.5)
    cams = str(folder / "cams.json")
    cameras.dump_cameras(cams, {sim["camera"].name: sim["camera"]}, sim["photos"],
                         [list(p) for p in sim["pairs"]])
    tr = geodesy.CrsTransform("EPSG:32633")
    x0, y0, _ = tr.from_geodetic(13.0, 52.7, 0.0)
    gt = (float(x0), 200.0, 0.0, float(y0), 0.0, -200.0)

    def surface(x, y):
        return 600.0 + 0.25 * (x - gt[0]) - 0.2 * (y - gt[3])

    cam = sim["camera"]
    o = sim_dsm.straight_dsm(sim["photos"]["L"], sim["photos"]["R"], cam, cam, gt, 40, 30,
                             "EPSG:32633", surface, refraction.get_model("raytrace"))
    a = o["dsm"].copy()
    a[5:8, 10:13] = np.nan
    path = str(folder / "dsm.tif")
    ds = gdal.GetDriverByName("GTiff").Create(path, 40, 30, 1, gdal.GDT_Float64)
    ds.SetGeoTransform(gt)
    srs = osr.SpatialReference()
    srs.ImportFromEPSG(32633)
    ds.SetProjection(srs.ExportToWkt())
    ds.GetRasterBand(1).SetNoDataValue(NODATA)
    ds.GetRasterBand(1).WriteArray(np.where(np.isnan(a), NODATA, a))
    ds = None
    return {"dsm": path, "cams": cams, "truth": o["truth"], "holes": np.isnan(a)}


def _run(params, feedback=None):
    import processing
    from qgis.core import QgsProcessingContext, QgsProcessingFeedback

    return processing.run("stereorefraction:correctdsm", params,
                          context=QgsProcessingContext(),
                          feedback=feedback or QgsProcessingFeedback())


def _read(path, band=1):
    ds = gdal.Open(path)
    b = ds.GetRasterBand(band)
    a = b.ReadAsArray().astype(float)
    a[a == b.GetNoDataValue()] = np.nan
    return a


def test_correctdsm_recovers_the_surface(qgis_app, tmp_path, data):
    out, corr, rep = (str(tmp_path / n) for n in ("out.tif", "corr.tif", "r.html"))
    res = _run({"INPUT": data["dsm"], "CAMERAS": data["cams"], "OUTPUT": out,
                "CORRECTIONS": corr, "REPORT": rep})
    got = _read(out)
    assert np.array_equal(np.isnan(got), data["holes"])
    assert np.nanmax(np.abs(got - data["truth"])) < 1e-3
    n = data["holes"].size
    assert res["CELLS_NODATA"] == data["holes"].sum()
    assert res["CELLS_IN"] == res["CELLS_CORRECTED"] == n - data["holes"].sum()
    assert res["CELLS_REJECTED"] == 0
    assert 1.0 < res["RMS_D_UP"] <= res["MAX_D_UP"] < 20.0
    assert 0.0 < res["MAX_D_HORIZONTAL"] < 5.0
    assert 0.0 <= res["ACCURACY_CHECKED"] <= 1e-4
    d_up = _read(corr, 3)
    assert np.nanmax(np.abs(d_up)) == pytest.approx(res["MAX_D_UP"], rel=1e-6)
    with open(rep, encoding="utf-8") as handle:
        text = handle.read()
    assert "Accuracy check" in text and text.count("<img") == 3
    assert "raytrace" in text
    # what ran the per-cell loops (inside QGIS too: numba, installed by make setup)
    import numba

    assert f"compiled (numba {numba.__version__})" in text
    # the run details name each parameter by its label, with its id
    from qgis.core import QgsApplication

    alg = QgsApplication.processingRegistry().algorithmById("stereorefraction:correctdsm")
    for name in ("INPUT", "CAMERAS", "REFRACTION_MODEL", "ACCURACY", "RESAMPLING"):
        assert f"{alg.parameterDefinition(name).description()} ({name})" in text
    distortion = f"{alg.parameterDefinition('DISTORTION').description()} (DISTORTION)"
    assert text[text.index(distortion):].split("</tr>")[0].count("corrected") == 1


@pytest.mark.parametrize("change,message", [
    ({"OUTPUT": "out.asc"}, "OUTPUT"),
    ({"LEFT": "X", "RIGHT": "R"}, "LEFT"),
    ({"LEFT": "L"}, "LEFT and RIGHT"),
    ({"ACCURACY": -1}, "ACCURACY"),
])
def test_bad_parameters_are_named(qgis_app, tmp_path, data, change, message):
    from qgis.core import QgsProcessingException

    params = {"INPUT": data["dsm"], "CAMERAS": data["cams"],
              "OUTPUT": str(tmp_path / "out.tif")}
    params.update({k: (str(tmp_path / v) if k == "OUTPUT" else v) for k, v in change.items()})
    with pytest.raises(QgsProcessingException, match=message):
        _run(params)
    assert not (tmp_path / "out.tif").exists()


def test_cancel_deletes_the_outputs(qgis_app, tmp_path, data):
    from qgis.core import QgsProcessingException, QgsProcessingFeedback

    feedback = QgsProcessingFeedback()
    feedback.cancel()
    with pytest.raises(QgsProcessingException, match="Cancelled"):
        _run({"INPUT": data["dsm"], "CAMERAS": data["cams"],
              "OUTPUT": str(tmp_path / "out.tif"), "CORRECTIONS": str(tmp_path / "c.tif")},
             feedback)
    assert not (tmp_path / "out.tif").exists() and not (tmp_path / "c.tif").exists()


def test_dask_scheduler_without_a_cluster_says_so(qgis_app, tmp_path, data):
    from qgis.core import QgsProcessingException

    with pytest.raises(QgsProcessingException, match="DASK_SCHEDULER|Dask|scheduler"):
        _run({"INPUT": data["dsm"], "CAMERAS": data["cams"],
              "OUTPUT": str(tmp_path / "out.tif"), "DASK_SCHEDULER": "tcp://127.0.0.1:1"})
    assert not (tmp_path / "out.tif").exists()


def test_qgis_process_end_to_end(qgis_app, tmp_path, data, qgis_process):
    out = str(tmp_path / "out.tif")
    proc = qgis_process("run", "stereorefraction:correctdsm", "--json", "--",
                        f"INPUT={data['dsm']}", f"CAMERAS={data['cams']}",
                        "RESAMPLING=bilinear", "ACCURACY=0", f"OUTPUT={out}")
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    res = json.loads(proc.stdout)["results"]
    assert res["CELLS_CORRECTED"] == data["holes"].size - data["holes"].sum()
    assert res["ACCURACY_CHECKED"] == 0
    assert np.nanmax(np.abs(_read(out) - data["truth"])) < 1e-3


def test_a_camera_file_of_another_place_fails_and_keeps_no_output(qgis_app, tmp_path, data):
    """The photos of the pair see none of the DSM (the cameras moved 30° east): not one
    cell can be corrected, so the run fails with the reason and writes nothing."""
    from qgis.core import QgsProcessingException

    doc = json.load(open(data["cams"]))
    for photo in doc["photos"].values():
        photo["position"][0] += 30.0         # lon (EPSG:4979 positions)
    cams = tmp_path / "elsewhere.json"
    cams.write_text(json.dumps(doc))
    out, corr = tmp_path / "out.tif", tmp_path / "corr.tif"
    with pytest.raises(QgsProcessingException, match="No cell of the DSM was corrected"):
        _run({"INPUT": data["dsm"], "CAMERAS": str(cams), "OUTPUT": str(out),
              "CORRECTIONS": str(corr)})
    assert not out.exists() and not corr.exists()


def test_the_input_is_never_an_output(qgis_app, tmp_path, data):
    """OUTPUT or CORRECTIONS naming the input raster (even through a link) is refused
    before anything is written, and the input stays as it was."""
    import shutil

    from qgis.core import QgsProcessingException

    src = tmp_path / "in.tif"
    shutil.copy(data["dsm"], src)
    link = tmp_path / "link.tif"
    os.symlink(src, link)
    before = src.read_bytes()
    for params in ({"OUTPUT": str(link)},
                   {"OUTPUT": str(tmp_path / "o.tif"), "CORRECTIONS": str(src)}):
        with pytest.raises(QgsProcessingException, match="the input is never written over"):
            _run({"INPUT": str(src), "CAMERAS": data["cams"], **params})
    assert src.read_bytes() == before
    assert not (tmp_path / "o.tif").exists()


def test_outputs_appear_under_their_names_only_when_complete(qgis_app, tmp_path, data):
    """While the run writes, the files are temporary (``.partial-``) names beside the
    destinations: a killed run leaves nothing that looks complete. A failed run keeps
    an earlier file of the destination's name as it was and leaves no temporary file."""
    from qgis.core import QgsProcessingException, QgsProcessingFeedback

    out, corr = tmp_path / "out.tif", tmp_path / "corr.tif"
    seen = []
    feedback = QgsProcessingFeedback()
    feedback.progressChanged.connect(lambda _: seen.append(sorted(os.listdir(tmp_path))))
    _run({"INPUT": data["dsm"], "CAMERAS": data["cams"], "OUTPUT": str(out),
          "CORRECTIONS": str(corr)}, feedback)
    assert seen
    for names in seen:
        assert "out.tif" not in names and "corr.tif" not in names
        assert any(n.startswith("out.partial-") for n in names)
        assert any(n.startswith("corr.partial-") for n in names)
    assert out.exists() and corr.exists()
    assert not [n for n in os.listdir(tmp_path) if ".partial-" in n]

    earlier = out.read_bytes()
    doc = json.load(open(data["cams"]))
    for photo in doc["photos"].values():
        photo["position"][0] += 30.0         # the pair sees none of the DSM: fails
    cams = tmp_path / "elsewhere.json"
    cams.write_text(json.dumps(doc))
    with pytest.raises(QgsProcessingException, match="No cell of the DSM was corrected"):
        _run({"INPUT": data["dsm"], "CAMERAS": str(cams), "OUTPUT": str(out)})
    assert out.read_bytes() == earlier
    assert not [n for n in os.listdir(tmp_path) if ".partial-" in n]

"""What the DSM tests share (test_dsm, test_dsm_kernels, test_dsm_occupancy): the
simulated Spacelab Metric Camera pair they correct for, and GeoTIFF writers.

Registered by tests/conftest.py as the module ``dsm_testing`` (under pytest's
importlib mode test modules cannot import each other).
"""
import functools

import numpy as np
from osgeo import gdal, osr

from stereo_refraction.processing.core.dsm import cells
from stereo_refraction.processing.core.geometry import geodesy
from stereo_refraction.processing.core.simulation import simulate

NODATA = -9999.0
#: the pair's model centre (degrees)
LON0, LAT0 = 13.4, 52.5


@functools.lru_cache(maxsize=1)
def metric_pair():
    """(left photo, right photo, camera) of the simulated pair over (LON0, LAT0)."""
    res = simulate.simulate_pair("metric_camera", grid=3, center_lon=LON0, center_lat=LAT0,
                                 tilt_deg=0.5)
    return res["photos"]["L"], res["photos"]["R"], res["camera"]


def spec_of(pair, **kw):
    """cells.CorrectionSpec of a (left, right, camera) pair, options ``kw``."""
    left, right, cam = pair
    return cells.CorrectionSpec(left, right, cam, cam, **kw)


def write_tif(path, a, gt, crs, dtype=gdal.GDT_Float64, nodata=NODATA, options=()):
    """``a`` (NaN: nodata; written as ``nodata`` unless None) as a one-band GeoTIFF of
    geotransform ``gt`` in ``crs``; returns the path."""
    ds = gdal.GetDriverByName("GTiff").Create(str(path), a.shape[1], a.shape[0], 1, dtype,
                                              list(options))
    ds.SetGeoTransform(gt)
    srs = osr.SpatialReference()
    srs.SetFromUserInput(crs)
    ds.SetProjection(srs.ExportToWkt())
    band = ds.GetRasterBand(1)
    if nodata is not None:
        band.SetNoDataValue(nodata)
        a = np.where(np.isnan(a), nodata, a)
    band.WriteArray(a)
    ds = None
    return str(path)


def centred_geotransform(w, h, crs, cell_m):
    """The geotransform of a w × h grid centred on the model, cells of ``cell_m`` m (in
    EPSG:4326 that length in degrees of latitude, and of longitude scaled by
    1/cos φ)."""
    if crs == "EPSG:4326":
        dlat = cell_m / 111000.0
        dlon = dlat / np.cos(np.radians(LAT0))
        return (LON0 - w / 2 * dlon, dlon, 0.0, LAT0 + h / 2 * dlat, 0.0, -dlat)
    x0, y0, _ = geodesy.CrsTransform(crs).from_geodetic(LON0, LAT0, 0.0)
    return (float(x0) - w / 2 * cell_m, cell_m, 0.0, float(y0) + h / 2 * cell_m, 0.0, -cell_m)


def write_dsm(path, a, crs, cell_m, options=(), nodata=NODATA, dtype=gdal.GDT_Float64):
    """``a`` (NaN: nodata) as a GeoTIFF centred on the model (:func:`centred_geotransform`)."""
    h, w = a.shape
    return write_tif(path, a, centred_geotransform(w, h, crs, cell_m), crs, dtype, nodata,
                     options)

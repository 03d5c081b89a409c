"""Features of a point layer decoded into arrays for correctpoints (issue 10, items 8, 9).

* :func:`check_layer_type`: a layer whose geometry type is not points is refused with
  a clear error naming its type (a LineString layer never reaches the maths);
* :func:`decode`: x, y, z (NaN where there is none) and a reason per feature:
  a point, or a multipoint of one part, is a point; an empty or missing geometry, a
  multipoint of several parts, or any other geometry (a LineString among points in a
  GeoJSON) is a reason for the ERRORS layer;
* :func:`photo_ids`: attribute values as photo ids, NULL (and empty text) as None
  (the pairs are then keyed by codes in core/correction/points.py, no separator).
"""
import numpy as np
from qgis.core import QgsProcessingException, QgsWkbTypes
from qgis.PyQt.QtCore import QVariant


def check_layer_type(source):
    """Raise QgsProcessingException unless ``source`` holds points (or is of unknown
    type, as a GeoJSON of mixed features may be: then each feature is checked)."""
    kind = QgsWkbTypes.geometryType(source.wkbType())
    if kind not in (QgsWkbTypes.GeometryType.PointGeometry, QgsWkbTypes.GeometryType.UnknownGeometry):
        raise QgsProcessingException(
            f"INPUT: the layer holds {QgsWkbTypes.displayString(source.wkbType())} "
            "geometries; correctpoints needs points (PointZ, or Point with Z_FIELD, DEM "
            "or image coordinates)")


def decode(features):
    """(x, y, z, reason) arrays of the features' geometries; z NaN for 2D points,
    reason '' for a point."""
    n = len(features)
    x = np.full(n, np.nan)
    y = np.full(n, np.nan)
    z = np.full(n, np.nan)
    reason = np.empty(n, dtype=object)
    reason.fill("")
    for i, f in enumerate(features):
        g = f.geometry().constGet()
        if g is None or g.isEmpty():
            reason[i] = "null geometry"
            continue
        flat = QgsWkbTypes.flatType(g.wkbType())
        if flat == QgsWkbTypes.Type.MultiPoint:
            if g.numGeometries() != 1:
                reason[i] = f"multipoint with {g.numGeometries()} parts"
                continue
            g = g.geometryN(0)
        elif flat != QgsWkbTypes.Type.Point:
            reason[i] = (f"geometry is a {QgsWkbTypes.displayString(flat)}, not a point")
            continue
        x[i] = g.x()
        y[i] = g.y()
        if g.is3D():
            z[i] = g.z()
    return x, y, z, reason


def _photo_id(v):
    """One attribute value -> its photo id (str) or None (NULL, empty text)."""
    if v is None or (isinstance(v, QVariant) and v.isNull()):
        return None
    if isinstance(v, float) and v.is_integer():
        v = int(v)
    text = str(v)
    return text if text.strip() else None


def photo_ids(values):
    """Attribute values -> photo ids (str) or None for NULL / empty; integers as their
    digits (a field of type integer holding 12 names photo "12").  A layer holds few
    distinct ids: each distinct value is converted once and the values are mapped by
    dict lookups at C level (no Python loop over the points)."""
    values = list(values)
    out = np.empty(len(values), dtype=object)
    if bool in set(map(type, values)):
        # True == 1 as a dict key would name photo "1" as "True" (or back)
        out[:] = [_photo_id(v) for v in values]
        return out
    try:
        ids = {v: _photo_id(v) for v in dict.fromkeys(values)}
    except TypeError:                       # an unhashable value: one by one
        out[:] = [_photo_id(v) for v in values]
        return out
    out[:] = list(map(ids.__getitem__, values))
    return out

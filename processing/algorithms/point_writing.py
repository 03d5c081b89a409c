"""Writing correctpoints' chunks: corrected features to OUTPUT, rejected ones to ERRORS.

The output features carry the input attributes, the added columns
(core.correction.points.ADDED_FIELDS) and a PointZ in the layer CRS; the rejected
ones the input attributes, their input geometry and the reason in ``error``.

Two writers with one interface (``write(chunk, result)`` per chunk, ``finish()`` after
the last, ``close()`` always; ``reasons`` counts the rejections, ``dest``/``err_dest``
name the outputs, ``description`` says how OUTPUT was written):

- :class:`PointWriter`: through the QGIS Processing sinks, one reused QgsFeature at a
  time (the sink copies each on ``addFeature``, so no million QgsFeature objects are
  made and freed); any destination;
- :class:`ColumnarWriter`: QGIS creates OUTPUT (schema, layer name, CRS, field types:
  exactly the sink's) and writes no feature; the rows then go in bulk through SQLite
  (core.formats.gpkg_append), the write-side twin of point_reading.ArrowReader.
  ERRORS (few features) keeps its sink.

:func:`open_writer` chooses (:func:`columnar_problem` lists the conditions).
"""
import os
from collections import Counter
from contextlib import contextmanager

import numpy as np
from qgis.core import (QgsFeature, QgsFeatureSink, QgsFields, QgsPoint,
                       QgsProcessingException, QgsWkbTypes)

from ..core.correction.points import ADDED_FIELDS
from ..core.formats import gpkg_append
from ..core.reporting import reasons as reasons_text
from . import outputs
from .compat import PLAIN_TYPES, make_field


#: SQLite page cache (MB) of a GeoPackage output while it is created: the R-tree that
#: GDAL builds when the file is closed reads the whole table back, and with SQLite's
#: default 2 MB cache a million 20-column rows thrash it (a quarter of the close time)
SQLITE_CACHE_MB = 128


@contextmanager
def sqlite_cache(megabytes=SQLITE_CACHE_MB):
    """GDAL's OGR_SQLITE_CACHE set while a sink is created (read when GDAL opens an
    SQLite/GeoPackage dataset), the previous value restored after."""
    from osgeo import gdal

    old = gdal.GetConfigOption("OGR_SQLITE_CACHE")
    gdal.SetConfigOption("OGR_SQLITE_CACHE", str(int(megabytes)))
    try:
        yield
    finally:
        gdal.SetConfigOption("OGR_SQLITE_CACHE", old)


def added_fields():
    """The fields correctpoints adds to OUTPUT (the public contract: these names carry
    our values; outputs.fields_with renames a clashing input field)."""
    fields = QgsFields()
    for name in ADDED_FIELDS:
        fields.append(make_field(name, float))
    return fields


def error_field():
    """The field ERRORS adds: ``error``, the reason."""
    fields = QgsFields()
    fields.append(make_field("error", str))
    return fields


class PointWriter:
    """Writes chunks through the sinks (:meth:`write`) and counts the rejection
    reasons (``reasons``)."""
    description = "QGIS feature sink"

    def __init__(self, sink, err_sink, out_fields, err_fields):
        self.sink = sink
        self.err_sink = err_sink
        self.out = QgsFeature(out_fields)
        self.err = QgsFeature(err_fields)
        self.reasons = Counter()
        self.dest = self.err_dest = None

    def finish(self):
        """The last chunk was written (the sinks finish when they are let go)."""

    def close(self):
        """Let go of the sinks (QGIS closes a file when its last reference goes: the
        output is renamed into place after that)."""
        self.sink = self.err_sink = None

    @staticmethod
    def prepare(chunk, result):
        """The plain Python lists of a chunk's output (no QGIS object): rows of the
        corrected features (input attributes + added columns), the indices of the
        corrected ones and of the rejected ones."""
        ok = result.ok
        good = np.flatnonzero(ok)
        rows, extra = chunk.rows, result.added[good].tolist()
        attrs = [rows[i] + e for i, e in zip(good.tolist(), extra)]
        return attrs, good, np.flatnonzero(~ok).tolist()

    def write(self, chunk, result):
        """``chunk``: a reader's chunk (rows, geometry(i)); ``result``: its
        core.correction.points.ChunkResult."""
        attrs, good, bad = self.prepare(chunk, result)
        self._write_output(attrs, result.x[good], result.y[good], result.z[good])
        self._write_errors(chunk, result, bad)

    def _write_output(self, attrs, x, y, z):
        out, add = self.out, self.sink.addFeature
        fast = QgsFeatureSink.Flag.FastInsert
        for values, px, py, pz in zip(attrs, x.tolist(), y.tolist(), z.tolist()):
            out.setAttributes(values)
            out.setGeometry(QgsPoint(px, py, pz))
            if not add(out, fast):
                raise QgsProcessingException(f"OUTPUT: writing failed: {self.sink.lastError()}")

    def _write_errors(self, chunk, result, bad):
        fast = QgsFeatureSink.Flag.FastInsert
        for i in bad:
            text = str(result.reason[i])
            self.reasons[reasons_text.key(text)] += 1
            if self.err_sink is not None:
                self.err.setAttributes(chunk.rows[i] + [text])
                self.err.setGeometry(chunk.geometry(i))
                if not self.err_sink.addFeature(self.err, fast):
                    raise QgsProcessingException(
                        f"ERRORS: writing failed: {self.err_sink.lastError()}")


class ColumnarWriter(PointWriter):
    """OUTPUT through a gpkg_append.PointAppender (an empty GeoPackage QGIS created),
    ERRORS through its sink; the appended rows are committed by :meth:`finish` only,
    :meth:`close` before that rolls them back (the file closed, so the OutputGuard can
    remove it)."""
    description = "columnar GeoPackage writer (SQLite bulk insert)"

    def __init__(self, appender, err_sink, out_fields, err_fields):
        super().__init__(None, err_sink, out_fields, err_fields)
        self.appender = appender

    def _write_output(self, attrs, x, y, z):
        try:
            self.appender.append(attrs, x, y, z)
        except (gpkg_append.sqlite3.Error, ValueError) as exc:
            raise QgsProcessingException(f"OUTPUT: writing failed: {exc}") from None

    def finish(self):
        try:
            self.appender.finish()
        except gpkg_append.sqlite3.Error as exc:
            raise QgsProcessingException(f"OUTPUT: writing failed: {exc}") from None

    def close(self):
        self.appender.abort()
        super().close()


#: createOptions of a destination that the columnar writer still writes as the sink
#: would (the encoding is QGIS's for text files; a GeoPackage is UTF-8 always)
NEUTRAL_CREATE_OPTIONS = {"fileEncoding"}


def fid_field(out_fields, reader):
    """The output field (name) that QGIS's GeoPackage writer takes as the feature id:
    the input GeoPackage's FID column, which QGIS lists as a field named "fid"; None
    when there is none."""
    fid = getattr(getattr(reader, "layer", None), "GetFIDColumn", lambda: "")()
    names = [out_fields.at(i).name() for i in range(out_fields.count())]
    return fid if fid and fid.lower() == "fid" and fid in names else None


def columnar_problem(value, context, reader, out_fields):
    """Why OUTPUT (``value``: its parameter value, after OutputGuard.parameters) cannot
    go through the columnar writer, or None when it can. It can when the file it gives
    is the one the sink gives:

    - the rows come from point_reading.ArrowReader (plain Python values: int, float,
      str, None, exactly what the sink is given);
    - every output field has a plain type (compat.PLAIN_TYPES: 32/64-bit integers,
      doubles, text);
    - OUTPUT is a plain ``.gpkg`` file that does not exist yet (the guard's temporary
      name), no ``|layername=`` (a layer added to an existing GeoPackage), no URI
      (``ogr:``, ``memory:``, ``postgres://``, TEMPORARY_OUTPUT), no creation options
      but the encoding;
    - an output field called "fid" is the input GeoPackage's FID column (QGIS writes it
      as the feature id: the appender does the same) or there is none;
    - Python's sqlite3 is there.

    After QGIS has created the file, gpkg_append.PointAppender checks the table too
    (columns, one primary key, empty, an R-tree); open_writer falls back to the sink
    when that fails.
    """
    from .point_reading import ArrowReader

    if not isinstance(reader, ArrowReader):
        return "the input is not read through GDAL's Arrow stream"
    for i in range(out_fields.count()):
        if out_fields.at(i).type() not in PLAIN_TYPES:
            return f"field {out_fields.at(i).name()} is of no plain type"
        if out_fields.at(i).name().lower() == "fid" and fid_field(out_fields, reader) is None:
            return "a field fid that is not the input's feature id"
    dest, definition = outputs.static_sink(value, context)
    path = outputs.file_of(dest)
    if path is None or "|" in dest or not path.lower().endswith(".gpkg"):
        return "OUTPUT is no plain GeoPackage file"
    if os.path.exists(path):
        return "OUTPUT exists already"
    options = getattr(definition, "createOptions", None) or {}
    if set(options) - NEUTRAL_CREATE_OPTIONS:
        return f"OUTPUT has creation options {sorted(set(options) - NEUTRAL_CREATE_OPTIONS)}"
    return None


def open_writer(alg, parameters, context, source, reader, out_fields, err_fields, feedback,
                output="OUTPUT", errors="ERRORS"):
    """The writer of a run (module docstring), its sinks created: the columnar writer
    when :func:`columnar_problem` finds nothing and QGIS's empty file is as expected,
    else the PointWriter. ``feedback`` gets a debug line naming the one chosen."""
    crs = source.sourceCrs()
    problem = columnar_problem(parameters.get(output), context, reader, out_fields)
    appender = None
    with sqlite_cache():
        sink, dest = alg.parameterAsSink(parameters, output, context, out_fields,
                                         QgsWkbTypes.addZ(QgsWkbTypes.Type.Point), crs)
    if sink is None:
        raise QgsProcessingException(alg.invalidSinkError(parameters, output))
    if problem is None:
        del sink            # QGIS closes the empty file
        sink = None
        path = outputs.file_of(dest)
        names = [out_fields.at(i).name() for i in range(out_fields.count())]
        try:
            appender = gpkg_append.PointAppender(path, names, fid_field(out_fields, reader))
        except (gpkg_append.GpkgLayoutError, gpkg_append.sqlite3.Error) as exc:
            problem = str(exc)
            for part in outputs.sidecars_of(path):
                os.remove(part)
            with sqlite_cache():
                sink, dest = alg.parameterAsSink(parameters, output, context, out_fields,
                                                 QgsWkbTypes.addZ(QgsWkbTypes.Type.Point),
                                                 crs)
            if sink is None:
                raise QgsProcessingException(alg.invalidSinkError(parameters, output))
    try:
        err_sink, err_dest = alg.parameterAsSink(parameters, errors, context, err_fields,
                                                 source.wkbType(), crs)
    except BaseException:
        if appender is not None:
            appender.abort()
        raise
    if appender is not None:
        writer = ColumnarWriter(appender, err_sink, out_fields, err_fields)
    else:
        writer = PointWriter(sink, err_sink, out_fields, err_fields)
    writer.dest, writer.err_dest = dest, err_dest
    feedback.pushDebugInfo(f"OUTPUT written by the {writer.description}"
                           + (f" ({problem})" if problem else ""))
    return writer

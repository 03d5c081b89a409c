"""stereorefraction:correctpoints — correct stereo points for refraction and distortion.

Thin, in three parts: the parameters (:class:`CorrectPointsParams`, from ``_read``, so
``checkParameterValues`` checks them before the run), reading chunks of arrays
(point_reading.py: GDAL's Arrow stream for plain OGR files, QGIS features otherwise),
the correction of each chunk in the core (``core.correction.points.PointCorrector``
over the block API) and writing (point_writing.py); progress and cancel between
chunks.  The maths is in the core.
"""
import os
from dataclasses import dataclass
from typing import Optional

from qgis.core import (Qgis, QgsCoordinateReferenceSystem, QgsProcessing,
                       QgsProcessingException,
                       QgsProcessingOutputNumber,
                       QgsProcessingParameterFeatureSink, QgsProcessingParameterFeatureSource,
                       QgsProcessingParameterField, QgsProcessingParameterFile,
                       QgsProcessingParameterFileDestination,
                       QgsProcessingParameterRasterLayer, QgsWkbTypes)

from ..core.correction import options as correction_options
from ..core.correction.points import PointCorrector, PointJob
from ..core.geometry import geodesy
from ..core.physics import refraction
from ..core.reporting import reasons as reasons_text
from ..core.reporting.report import correction_report, run_details
from . import outputs, point_reading, point_writing
from . import plausibility_glue as plausibility
from .base import StereoAlgorithm
from .correction_parameters import (CorrectionParameterNames, add_correction_parameters,
                                    correction_values)
from .points import check_layer_type

#: features per chunk (the memory of a chunk: ~1 kB a feature)
CHUNK = 20000
#: parameter -> the column key of core.correction.points (and "left"/"right")
FIELD_PARAMETERS = {"LEFT_FIELD": "left", "RIGHT_FIELD": "right", "X1_FIELD": "x1",
                    "Y1_FIELD": "y1", "X2_FIELD": "x2", "Y2_FIELD": "y2", "Z_FIELD": "z",
                    "CHECK_X_FIELD": "check_x", "CHECK_Y_FIELD": "check_y",
                    "CHECK_Z_FIELD": "check_z"}
MODE_TEXT = {
    "image": "Image mode: the measured image coordinates are re-intersected.",
    "point": "Back-projection mode (no image coordinate fields): each uncorrected point is "
             "projected into both photos and corrected from there."}



def _camera_rows(cam_set):
    """(name, description) of every camera and photo of a camera file, for the report."""
    rows = []
    for name, cam in sorted(cam_set.cameras.items()):
        dist = getattr(cam.distortion, "name", "none") if cam.distortion is not None else "none"
        rows.append((name, f"f {cam.focal_length_mm:g} mm, format "
                           f"{' × '.join(f'{v:g}' for v in cam.format_mm)} mm, distortion "
                           f"{dist}"))
    for pid, photo in sorted(cam_set.photos.items()):
        rows.append((f"photo {pid}", f"camera {photo.camera}, height {photo.h_m / 1000:.3f} km"))
    return rows



@dataclass
class CorrectPointsParams:
    """The checked parameters of a run: the source (QgsProcessingFeatureSource) and
    its CRS transform (geodesy.CrsTransform), the camera file (``path``, its
    CameraSet ``cameras``), ``fields`` (column key -> attribute index, None: not
    given), the input ``mode`` ("image"/"point"), the DEM sampler, the correction
    Options, the pair of every point when the layer names none, ``model_name`` and
    whether check points are given, and whether the plausibility checks reject
    (``strict``) or only warn."""
    source: object
    transform: object
    path: str
    cameras: object
    fields: dict
    mode: str
    has_z: bool
    sampler: object
    options: object
    default_pair: Optional[tuple]
    model_name: str
    check: bool
    strict: bool = True

    def job(self, screen=None):
        return PointJob(self.cameras, self.options, self.transform, self.mode, self.sampler,
                        self.default_pair, self.check, screen)


class CorrectPointsAlgorithm(CorrectionParameterNames, StereoAlgorithm):
    INPUT = "INPUT"
    CAMERAS = "CAMERAS"
    LEFT_FIELD = "LEFT_FIELD"
    RIGHT_FIELD = "RIGHT_FIELD"
    X1_FIELD = "X1_FIELD"
    Y1_FIELD = "Y1_FIELD"
    X2_FIELD = "X2_FIELD"
    Y2_FIELD = "Y2_FIELD"
    Z_FIELD = "Z_FIELD"
    DEM = "DEM"
    CHECK_X_FIELD = "CHECK_X_FIELD"
    CHECK_Y_FIELD = "CHECK_Y_FIELD"
    CHECK_Z_FIELD = "CHECK_Z_FIELD"
    OUTPUT = "OUTPUT"
    ERRORS = "ERRORS"
    REPORT = "REPORT"
    PLAUSIBILITY_CHECKS = "PLAUSIBILITY_CHECKS"
    RESULTS = ["POINTS_IN", "POINTS_CORRECTED", "POINTS_REJECTED", "RMS_D_EAST",
               "RMS_D_NORTH", "RMS_D_UP", "MAX_D_3D", "RMSE_BEFORE", "RMSE_AFTER"]

    def name(self):
        return "correctpoints"

    def displayName(self):
        return self.tr("Correct stereo points for refraction and distortion")

    def initAlgorithm(self, config=None):
        self.addParameter(QgsProcessingParameterFeatureSource(
            self.INPUT, self.tr("Stereo points"), [QgsProcessing.SourceType.TypeVectorPoint]))
        self.addParameter(QgsProcessingParameterFile(
            self.CAMERAS, self.tr("Camera file (.json or Metashape .xml)"),
            fileFilter="Camera files (*.json *.xml);;All files (*)"))   # the content decides
        for name, label in ((self.LEFT_FIELD, "Left photo id field"),
                            (self.RIGHT_FIELD, "Right photo id field")):
            self.addParameter(QgsProcessingParameterField(
                name, self.tr(label),
                parentLayerParameterName=self.INPUT, optional=True))
        for name, label in ((self.X1_FIELD, "x1"), (self.Y1_FIELD, "y1"),
                            (self.X2_FIELD, "x2"), (self.Y2_FIELD, "y2")):
            self.addParameter(QgsProcessingParameterField(
                name, self.tr(f"Image coordinate {label} field (mm)"),
                parentLayerParameterName=self.INPUT, type=QgsProcessingParameterField.DataType.Numeric,
                optional=True))
        self.addParameter(QgsProcessingParameterField(
            self.Z_FIELD, self.tr("Height field (m)"),
            parentLayerParameterName=self.INPUT, type=QgsProcessingParameterField.DataType.Numeric,
            optional=True))
        self.addParameter(QgsProcessingParameterRasterLayer(
            self.DEM, self.tr("DEM (m)"), optional=True))
        add_correction_parameters(self)
        for name, label in ((self.CHECK_X_FIELD, "x field"), (self.CHECK_Y_FIELD, "y field"),
                            (self.CHECK_Z_FIELD, "height field (m)")):
            self.addParameter(QgsProcessingParameterField(
                name, self.tr(f"Check point {label}"),
                parentLayerParameterName=self.INPUT, type=QgsProcessingParameterField.DataType.Numeric,
                optional=True))
        self.addParameter(QgsProcessingParameterFeatureSink(
            self.OUTPUT, self.tr("Corrected points"), QgsProcessing.SourceType.TypeVectorPoint))
        self.addParameter(QgsProcessingParameterFeatureSink(
            self.ERRORS, self.tr("Rejected points"), QgsProcessing.SourceType.TypeVectorAnyGeometry,
            optional=True, createByDefault=True))
        self.addParameter(QgsProcessingParameterFileDestination(
            self.REPORT, self.tr("Report (HTML)"), self.tr("HTML files (*.html)"),
            optional=True, createByDefault=False))
        for key in self.RESULTS:
            self.addOutput(QgsProcessingOutputNumber(key, key))
        self.addParameter(plausibility.plausibility_parameter(self.PLAUSIBILITY_CHECKS,
                                                              self.tr))

    # --------------------------------------------------------------- parameters
    def _field(self, parameters, name, context, fields):
        value = self.parameterAsString(parameters, name, context)
        if not value:
            return None
        index = fields.lookupField(value)
        if index < 0:
            label = self.parameterDefinition(name).description()
            raise QgsProcessingException(f"{label} ({name}): the layer has no field {value!r}")
        return index

    def _read(self, parameters, context):
        source = self.parameterAsSource(parameters, self.INPUT, context)
        if source is None:
            raise QgsProcessingException(self.invalidSourceError(parameters, self.INPUT))
        check_layer_type(source)
        crs = source.sourceCrs()
        # GeoPackage stores "no CRS" as the placeholders srs_id 0 / -1 ("Undefined
        # geographic SRS", "Undefined Cartesian SRS"), which QGIS reads as valid CRSs
        if not crs.isValid() or crs.description().lower().startswith("undefined"):
            raise QgsProcessingException("Stereo points (INPUT): the layer has no CRS; set one "
                                         "(Layer Properties > Source) before correcting")
        path = self.parameterAsFile(parameters, self.CAMERAS, context)
        cam_set = self.load_camera_file(path)
        idx = {name: self._field(parameters, name, context, source.fields())
               for name in FIELD_PARAMETERS}
        self._check_field_groups(idx)
        default_pair = None
        if idx[self.LEFT_FIELD] is None:
            if len(cam_set.pairs) != 1:
                raise QgsProcessingException(
                    "Left/right photo id fields (LEFT_FIELD, RIGHT_FIELD): not given, and the "
                    f"camera file {os.path.basename(path)} has {len(cam_set.pairs)} pairs; "
                    "choose the fields naming the photos of each point, or list exactly one "
                    "pair in the file")
            default_pair = tuple(cam_set.pairs[0])
        mode = "image" if idx[self.X1_FIELD] is not None else "point"
        has_z = QgsWkbTypes.hasZ(source.wkbType())
        sampler = self._dem(parameters, context)
        if mode == "point" and not has_z and idx[self.Z_FIELD] is None and sampler is None:
            raise QgsProcessingException(
                "Stereo points (INPUT): the points have no Z (no geometry Z, no height field, "
                "no DEM) and no image coordinate fields: there is nothing to correct")
        values = correction_values(self, parameters, context)
        model_name = values["model_name"]
        try:
            transform = geodesy.CrsTransform(
                crs.toWkt(QgsCoordinateReferenceSystem.WktVariant.WKT2_2019))
        except ValueError as exc:
            raise QgsProcessingException(f"INPUT: CRS {crs.authid()}: {exc}") from None
        return CorrectPointsParams(
            source=source, transform=transform, path=path, cameras=cam_set,
            fields={FIELD_PARAMETERS[k]: v for k, v in idx.items()}, mode=mode, has_z=has_z,
            sampler=sampler, options=self._options(values),
            default_pair=default_pair, model_name=model_name,
            check=idx[self.CHECK_X_FIELD] is not None,
            strict=self.parameterAsBool(parameters, self.PLAUSIBILITY_CHECKS, context))

    def _check_field_groups(self, idx):
        """Image coordinates and check points come complete or not at all; left and
        right photo fields together."""
        for names, what in (((self.X1_FIELD, self.Y1_FIELD, self.X2_FIELD, self.Y2_FIELD),
                             "Image coordinates: give all four fields x1, y1, x2, y2 (image "
                             "mode) or none (back-projection mode)"),
                            ((self.CHECK_X_FIELD, self.CHECK_Y_FIELD, self.CHECK_Z_FIELD),
                             "Check points: give all three reference fields or none")):
            missing = [f"{self.parameterDefinition(n).description()} ({n})"
                       for n in names if idx[n] is None]
            if missing and len(missing) != len(names):
                raise QgsProcessingException(f"{what}; missing {', '.join(missing)}")
        if (idx[self.LEFT_FIELD] is None) != (idx[self.RIGHT_FIELD] is None):
            raise QgsProcessingException("Left and right photo id fields (LEFT_FIELD, "
                                         "RIGHT_FIELD) go together: give both or none")

    def _dem(self, parameters, context):
        dem = self.parameterAsRasterLayer(parameters, self.DEM, context)
        if dem is None:
            return None
        from ..core.formats.dem import DemSampler

        try:
            return DemSampler(dem.source())
        except ValueError as exc:
            raise QgsProcessingException(f"DEM: {exc}") from None

    @staticmethod
    def _options(values):
        """Options from correction_values (the shared parameters)."""
        model = refraction.get_model(values.pop("model_name"),
                                     wavelength_nm=values.pop("wavelength_nm"))
        return correction_options.Options(model=model, **values)

    # ------------------------------------------------------------------ running
    def processAlgorithm(self, parameters, context, feedback):
        p = self._read(parameters, context)
        feedback.pushInfo(MODE_TEXT[p.mode])
        screen = plausibility.screen_for(p.cameras, p.model_name,
                                         p.options.geoid_undulation_m, p.strict, feedback)
        guard = self._output_guard(parameters, context, p)
        try:
            results = self._process(guard.parameters(), context, feedback, p, screen, guard)
        except BaseException:
            guard.abort()       # a failed or cancelled run leaves nothing it created
            raise
        results = guard.commit(results)
        # the desktop loads (and styles) the renamed files, not the temporary ones
        self._sinks = [(n, results.get(n, d)) for n, d in getattr(self, "_sinks", [])]
        return results

    def _output_guard(self, parameters, context, p):
        """Destinations checked (not an input, writable) before anything is created."""
        layer = self.parameterAsVectorLayer(parameters, self.INPUT, context)
        inputs = {self.INPUT: layer.source() if layer is not None else
                  self.parameterAsString(parameters, self.INPUT, context),
                  self.CAMERAS: p.path}
        if p.sampler is not None:
            inputs[self.DEM] = self.parameterAsRasterLayer(parameters, self.DEM,
                                                           context).source()
        report = self.parameterAsFileOutput(parameters, self.REPORT, context)
        guard = outputs.OutputGuard(parameters, context, inputs, (self.OUTPUT, self.ERRORS),
                                    {self.REPORT: report})
        guard.check()
        return guard

    def _process(self, parameters, context, feedback, p, screen, guard):
        fields = p.source.fields()
        out_fields, renamed = outputs.fields_with(fields, point_writing.added_fields())
        err_fields, err_renamed = outputs.fields_with(fields, point_writing.error_field())
        notes = [w for w in (outputs.clash_warning(self.OUTPUT, renamed),
                             outputs.clash_warning(self.ERRORS, err_renamed)) if w]
        for note in notes:
            feedback.pushWarning(note)
        reader = self._reader(parameters, context, p)
        writer = None
        try:
            writer = point_writing.open_writer(self, parameters, context, p.source, reader,
                                               out_fields, err_fields, feedback)
            corrector = self._run(p, screen, reader, writer, feedback)
            writer.finish()
        finally:
            if writer is not None:
                writer.close()      # flush and close the files
        dest, err_dest = writer.dest, writer.err_dest
        warnings = notes + corrector.warnings
        results = {self.OUTPUT: dest}
        if err_dest:
            results[self.ERRORS] = err_dest
        summary = corrector.stats.summary()
        for key in self.RESULTS:
            if key in summary:
                results[key] = summary[key]
        feedback.pushInfo(
            f"{summary['POINTS_IN']} points in, {summary['POINTS_CORRECTED']} corrected, "
            f"{summary['POINTS_REJECTED']} rejected; RMS correction E/N/U "
            f"{summary['RMS_D_EAST']:.3f}/{summary['RMS_D_NORTH']:.3f}/"
            f"{summary['RMS_D_UP']:.3f} m")
        if writer.reasons:
            feedback.pushInfo(reasons_text.top_reasons(writer.reasons))
        plausibility.conclude(screen, summary["POINTS_IN"], warnings, feedback)
        if summary["POINTS_IN"] and not summary["POINTS_CORRECTED"]:
            raise QgsProcessingException(reasons_text.all_rejected(summary["POINTS_IN"],
                                                                   writer.reasons))
        if "RMSE_BEFORE" in summary:
            feedback.pushInfo(f"check points: RMSE before {summary['RMSE_BEFORE']:.3f} m, "
                              f"after {summary['RMSE_AFTER']:.3f} m (3D)")
        report = guard.report_path(self.REPORT)
        if report:
            self._write_report(report, parameters, context, p, corrector, writer, warnings)
            results[self.REPORT] = report
        return results

    def _reader(self, parameters, context, p):
        """The Arrow reader for a plain OGR file layer, else the feature reader."""
        plain = point_reading.plain_ogr(parameters, self.INPUT, context, self)
        if plain is not None:
            return point_reading.ArrowReader(plain[0], p.source.fields(), p.fields, p.has_z,
                                             plain[1], CHUNK)
        return point_reading.FeatureReader(p.source, p.fields, CHUNK)

    def _run(self, p, screen, reader, writer, feedback):
        total = p.source.featureCount()
        corrector = PointCorrector(p.job(screen), expected_points=total)
        done = pushed = 0
        for chunk in reader.chunks():
            writer.write(chunk, corrector.correct(chunk))
            for msg in corrector.warnings[pushed:]:
                feedback.pushWarning(msg)
            pushed = len(corrector.warnings)
            done += chunk.size
            if feedback.isCanceled():
                raise QgsProcessingException("canceled: no output was kept")
            if total > 0:
                feedback.setProgress(100.0 * done / total)
        if feedback.isCanceled():
            raise QgsProcessingException("canceled: no output was kept")
        return corrector

    def _write_report(self, report, parameters, context, p, corrector, writer, warnings):
        with open(report, "w", encoding="utf-8") as handle:
            handle.write(correction_report(
                corrector.stats.summary(), corrector.stats.pair_summaries(),
                corrector.stats.sample(),
                self._inputs_table(parameters, context, p)
                + [("OUTPUT written by", writer.description)], warnings,
                sorted(writer.reasons.items(), key=lambda r: -r[1]),
                [(f"{a} / {b}", t) for (a, b), t in sorted(corrector.standard_points.items())],
                split=corrector.split))

    def _inputs_table(self, parameters, context, p):
        """The run details of the report: versions, inputs, field mapping, cameras,
        models, wavelength, mode."""
        o = p.options
        layer = self.parameterAsVectorLayer(parameters, self.INPUT, context)
        source = layer.source() if layer is not None else str(parameters.get(self.INPUT))
        mapping = ", ".join(f"{self.parameterDefinition(k).description()} = {v}" for k, v in (
            (k, self.parameterAsString(parameters, k, context)) for k in FIELD_PARAMETERS) if v)
        crs = p.source.sourceCrs()
        return run_details(Qgis.QGIS_VERSION) + [
            ("input layer", source),
            ("CRS", crs.authid() or crs.description()),
            ("camera file", p.path),
            ("field mapping", mapping or "none (geometry only)"),
            ("mode", MODE_TEXT[p.mode]),
            ("refraction model", p.model_name),
            ("wavelength (nm)", f"{o.model.wavelength_nm:g}" if p.model_name == "raytrace"
             else "— (only the ray trace uses it)"),
            ("zenith angle", o.zenith),
            ("lens distortion", "corrected" if o.distortion else "ignored"),
            ("Earth curvature", "corrected" if o.earth_curvature else "not corrected"),
            ("method", o.method), ("geoid undulation N (m)", f"{o.geoid_undulation_m:g}")
        ] + [(f"camera {name}", cam) for name, cam in _camera_rows(p.cameras)]

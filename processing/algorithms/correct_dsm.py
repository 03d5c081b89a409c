"""stereorefraction:correctdsm — correct a stereo DSM raster (method.md §9).

Thin: reads the parameters, builds the pair's correction spec, hands the raster to
``core.dsm.run.correct_dsm`` (GDAL blocks, lattice, resampling, threads or Dask),
relays progress and cancel, writes the report.  The maths is in the core.
"""
import os

from qgis.core import (Qgis, QgsProcessingException, QgsProcessingOutputNumber,
                       QgsProcessingParameterBand,
                       QgsProcessingParameterEnum, QgsProcessingParameterFile,
                       QgsProcessingParameterFileDestination, QgsProcessingParameterNumber,
                       QgsProcessingParameterRasterDestination,
                       QgsProcessingParameterRasterLayer, QgsProcessingParameterString)

from ..core.dsm import blocks, cells, run
from ..core.dsm.resample import RESAMPLINGS
from ..core.reporting.dsm_report import dsm_report
from ..core.reporting.report import run_details
from . import outputs
from .base import StereoAlgorithm
from .correction_parameters import (CorrectionParameterNames, add_correction_parameters,
                                    correction_values)

RESULTS = ["CELLS_IN", "CELLS_CORRECTED", "CELLS_NODATA", "CELLS_REJECTED", "RMS_D_UP",
           "MAX_D_UP", "MAX_D_HORIZONTAL", "ACCURACY_CHECKED"]
RESULT_LABELS = {
    "CELLS_IN": "Valid cells", "CELLS_CORRECTED": "Cells corrected",
    "CELLS_NODATA": "Nodata cells", "CELLS_REJECTED": "Valid cells rejected",
    "RMS_D_UP": "RMS of d_up (m)", "MAX_D_UP": "Largest |d_up| (m)",
    "MAX_D_HORIZONTAL": "Largest horizontal correction (m)",
    "ACCURACY_CHECKED": "Largest difference from exact correction found (m)"}


class CorrectDsmAlgorithm(CorrectionParameterNames, StereoAlgorithm):
    INPUT = "INPUT"
    BAND = "BAND"
    CAMERAS = "CAMERAS"
    LEFT = "LEFT"
    RIGHT = "RIGHT"
    ACCURACY = "ACCURACY"
    RESAMPLING = "RESAMPLING"
    OUTPUT = "OUTPUT"
    CORRECTIONS = "CORRECTIONS"
    REPORT = "REPORT"
    DASK_SCHEDULER = "DASK_SCHEDULER"

    def name(self):
        return "correctdsm"

    def displayName(self):
        return self.tr("Correct a stereo DSM raster")

    def initAlgorithm(self, config=None):
        num = QgsProcessingParameterNumber
        self._add(QgsProcessingParameterRasterLayer(self.INPUT, self.tr("DSM (heights in m)")),
                  "The DSM made from the pair by uncorrected software.")
        self._add(QgsProcessingParameterBand(self.BAND, self.tr("Band"), 1, self.INPUT,
                                             optional=True),
                  "The band holding the heights (default 1).")
        self._add(QgsProcessingParameterFile(
            self.CAMERAS, self.tr("Camera file (.json or Metashape .xml)"),
            fileFilter="Camera files (*.json *.xml);;All files (*)"),
                  "The camera file of the pair (format stereo-refraction/cameras/1).")
        for name, label in ((self.LEFT, "Left photo id"), (self.RIGHT, "Right photo id")):
            self._add(QgsProcessingParameterString(
                name, self.tr(label),
                optional=True), "A photo id of the camera file.")
        add_correction_parameters(self)
        self._add(num(self.ACCURACY, self.tr(
            "Lattice accuracy (m; 0: all cells exact)"), num.Type.Double,
            defaultValue=0.0001, minValue=0.0),
            "Largest allowed difference from correcting every cell exactly.")
        self._add(QgsProcessingParameterEnum(
            self.RESAMPLING, self.tr("Resampling"), list(RESAMPLINGS),
            defaultValue="bilinear", usesStaticStrings=True),
            "How the corrected surface is put back on the grid: bilinear (default) or "
            "nearest.")
        self._add(QgsProcessingParameterRasterDestination(
            self.OUTPUT, self.tr("Corrected DSM (GeoTIFF)")),
            "The corrected DSM on the input's grid.")
        self._add(QgsProcessingParameterRasterDestination(
            self.CORRECTIONS, self.tr("Corrections (4 bands, m)"),
            optional=True, createByDefault=False),
            "Four float32 bands (m) on the same grid.")
        self._add(QgsProcessingParameterFileDestination(
            self.REPORT, self.tr("Report (HTML)"), self.tr("HTML files (*.html)"),
            optional=True, createByDefault=False),
            "Statistics, maps of the corrections, the accuracy check.")
        self._add(QgsProcessingParameterString(
            self.DASK_SCHEDULER, self.tr("Dask scheduler address"),
            optional=True),
            "tcp://host:8786: the blocks are corrected on the workers of this Dask "
            "distributed cluster (they must import the plugin's core and see the input "
            "path); empty: this machine's cores.")
        for key in RESULTS:
            self.addOutput(QgsProcessingOutputNumber(key, self.tr(RESULT_LABELS[key])))

    # ---------------------------------------------------------------- parameters
    def _read(self, parameters, context):
        p = {"accuracy": self.parameterAsDouble(parameters, self.ACCURACY, context),
             "correction": correction_values(self, parameters, context)}
        if not p["accuracy"] >= 0:
            raise QgsProcessingException(f"Lattice accuracy (ACCURACY) must not be negative, "
                                         f"got {p['accuracy']:g} m")
        return p

    def _pair(self, parameters, context, cam_set, path):
        left = self.parameterAsString(parameters, self.LEFT, context).strip()
        right = self.parameterAsString(parameters, self.RIGHT, context).strip()
        if bool(left) != bool(right):
            raise QgsProcessingException("LEFT and RIGHT go together: give both or neither")
        if not left:
            if len(cam_set.pairs) != 1:
                raise QgsProcessingException(
                    f"LEFT/RIGHT: not given, and CAMERAS ({os.path.basename(path)}) has "
                    f"{len(cam_set.pairs)} pairs; name the pair's photos")
            left, right = cam_set.pairs[0]
        for name, pid in ((self.LEFT, left), (self.RIGHT, right)):
            if pid not in cam_set.photos:
                raise QgsProcessingException(
                    f"{name}: unknown photo id {pid!r}; the camera file has "
                    f"{', '.join(sorted(cam_set.photos)) or 'no photos'}")
        if left == right:
            raise QgsProcessingException(f"LEFT and RIGHT are the same photo ({left!r})")
        return left, right

    def _spec(self, parameters, context):
        p = self._read(parameters, context)
        path = self.parameterAsFile(parameters, self.CAMERAS, context)
        cam_set = self.load_camera_file(path)
        left, right = self._pair(parameters, context, cam_set, path)
        pl, pr = cam_set.photos[left], cam_set.photos[right]
        spec = cells.CorrectionSpec(pl, pr, cam_set.camera_of(pl), cam_set.camera_of(pr),
                                    **p["correction"])
        return spec, p, path, (left, right)

    @staticmethod
    def _tif(name, path):
        if path and os.path.splitext(path)[1].lower() not in (".tif", ".tiff"):
            raise QgsProcessingException(f"{name}: the output is a GeoTIFF; give a .tif "
                                         f"file name, not {os.path.basename(path)}")

    # ---------------------------------------------------------------- run
    def processAlgorithm(self, parameters, context, feedback):
        spec, p, cams_path, pair = self._spec(parameters, context)
        layer = self.parameterAsRasterLayer(parameters, self.INPUT, context)
        if layer is None:
            raise QgsProcessingException(self.invalidRasterError(parameters, self.INPUT))
        band = self.parameterAsInt(parameters, self.BAND, context) or 1
        out = self.parameterAsOutputLayer(parameters, self.OUTPUT, context)
        corr = self.parameterAsOutputLayer(parameters, self.CORRECTIONS, context) or None
        report = self.parameterAsFileOutput(parameters, self.REPORT, context)
        self._tif(self.OUTPUT, out)
        self._tif(self.CORRECTIONS, corr)
        source = layer.source()
        # written under temporary names beside the destinations and renamed at the end
        # of a successful run: a failed, cancelled or killed run leaves no file under
        # a name the user asked for, and an earlier file there stays as it was
        guard = outputs.OutputGuard(parameters, context,
                                    {self.INPUT: source, self.CAMERAS: cams_path}, (),
                                    {self.OUTPUT: out, self.CORRECTIONS: corr,
                                     self.REPORT: report})
        guard.check()
        try:
            results = self._correct(parameters, context, feedback, spec, p, cams_path, pair,
                                    source, band, guard)
        except BaseException:
            guard.abort()
            raise
        return guard.commit(results)

    def _correct(self, parameters, context, feedback, spec, p, cams_path, pair, source,
                 band, guard):
        out = guard.report_path(self.OUTPUT)
        corr = guard.report_path(self.CORRECTIONS)
        report = guard.report_path(self.REPORT)
        scheduler = self.parameterAsString(parameters, self.DASK_SCHEDULER, context).strip()
        resampling = self.parameterAsEnumString(parameters, self.RESAMPLING, context)
        feedback.pushInfo(f"Pair {pair[0]}/{pair[1]}, refraction {spec.model_name}, "
                          f"resampling {resampling}, accuracy {p['accuracy']:g} m, "
                          + (f"Dask scheduler {scheduler}" if scheduler else
                             "this machine's cores") + ".")
        try:
            res = run.correct_dsm(
                source, out, spec, band=band, accuracy_m=p["accuracy"],
                resampling=resampling, corrections_path=corr,
                mode="dask" if scheduler else "threads", scheduler=scheduler or None,
                progress=lambda f: feedback.setProgress(100.0 * f),
                cancelled=feedback.isCanceled, log=feedback.pushInfo)
        except run.Cancelled:
            raise QgsProcessingException("Cancelled: the outputs begun were deleted") from None
        except (run.DsmError, blocks.DaskUnavailable) as exc:
            raise QgsProcessingException(str(exc)) from None
        except OSError as exc:
            raise QgsProcessingException(f"DASK_SCHEDULER {scheduler}: {exc}" if scheduler
                                         else str(exc)) from None
        for reason, count in sorted(res["reasons"].items()):
            feedback.pushInfo(f"{count} cells rejected: {reason}")
        if res["CELLS_IN"] and res["CELLS_CORRECTED"] == 0:
            # an output without one corrected cell cannot be right: fail, keep nothing
            top = ", ".join(f"{r} ({c})" for r, c in res["reasons"].most_common(3))
            raise QgsProcessingException(
                f"No cell of the DSM was corrected ({res['CELLS_IN']} valid cells: {top}): "
                "is the camera file the pair's, and the DSM's CRS right?")
        if report:
            with open(report, "w", encoding="utf-8") as handle:
                handle.write(dsm_report(res, self._inputs_table(
                    parameters, context, spec, p, cams_path, pair, source, band, resampling,
                    scheduler)))
        results = {self.OUTPUT: out}
        if corr:
            results[self.CORRECTIONS] = corr
        if report:
            results[self.REPORT] = report
        results.update({k: res[k] for k in RESULTS})
        return results

    def _label(self, name):
        """A parameter's label with its id, as the report names it."""
        return f"{self.parameterDefinition(name).description()} ({name})"

    def _inputs_table(self, parameters, context, spec, p, cams_path, pair, source, band,
                      resampling, scheduler):
        """The report's run details: versions, inputs, pair, models and options, each
        under its parameter's label."""
        label = self._label
        return run_details(Qgis.QGIS_VERSION) + [
            (label(self.INPUT), source), (label(self.BAND), band),
            (label(self.CAMERAS), cams_path),
            (f"{label(self.LEFT)} / {label(self.RIGHT)}", f"{pair[0]} / {pair[1]}"),
            (label(self.REFRACTION_MODEL), spec.model_name),
            (label(self.WAVELENGTH), f"{spec.wavelength_nm:g}" if spec.model_name == "raytrace"
             else "— (only the ray trace uses it)"),
            (label(self.ZENITH), spec.zenith),
            (label(self.DISTORTION), "corrected" if spec.distortion else "ignored"),
            (label(self.EARTH_CURVATURE),
             "corrected" if spec.earth_curvature else "not corrected"),
            (label(self.METHOD), spec.method),
            (label(self.GEOID_UNDULATION), f"{spec.geoid_undulation_m:g}"),
            (label(self.ACCURACY), f"{p['accuracy']:g}"),
            (label(self.RESAMPLING), resampling),
            (label(self.DASK_SCHEDULER), scheduler or "— (this machine's cores)")]

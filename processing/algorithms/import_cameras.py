"""stereorefraction:importcameras — the camera file from photogrammetry software."""
import os

from qgis.core import (QgsProcessingException, QgsProcessingOutputNumber,
                       QgsProcessingParameterCrs, QgsProcessingParameterEnum,
                       QgsProcessingParameterFile, QgsProcessingParameterFileDestination,
                       QgsProcessingParameterNumber, QgsProcessingParameterString)

from ..core.formats import importers
from .base import StereoAlgorithm

EXPORTS = "Camera exports (*.xml *.tsai *.txt *.csv);;All files (*)"


class ImportCamerasAlgorithm(StereoAlgorithm):
    INPUT = "INPUT"
    MORE_INPUTS = "MORE_INPUTS"
    FORMAT = "FORMAT"
    POSITION_CRS = "POSITION_CRS"
    INTERIOR = "INTERIOR"
    PIXEL_SIZE = "PIXEL_SIZE"
    PAIRS = "PAIRS"
    OUTPUT = "OUTPUT"
    CAMERAS = "CAMERAS"
    PHOTOS = "PHOTOS"
    SKIPPED = "SKIPPED"

    def name(self):
        return "importcameras"

    def displayName(self):
        return self.tr("Import cameras from photogrammetry software")

    def initAlgorithm(self, config=None):
        self._add(QgsProcessingParameterFile(
            self.INPUT, self.tr("Camera export (.xml, .tsai, .txt, .csv)"), fileFilter=EXPORTS),
            "The file the other program wrote.")
        self._add(QgsProcessingParameterString(
            self.MORE_INPUTS, self.tr("Further .tsai files (;-separated)"), optional=True),
            "ASP writes one .tsai per photo: the others of the block, separated by ';'.")
        self._add(QgsProcessingParameterEnum(
            self.FORMAT, self.tr("Format"), list(importers.FORMATS), defaultValue="auto",
            usesStaticStrings=True),
            "auto (from the content), metashape, asp_tsai or opk.")
        self._add(QgsProcessingParameterCrs(
            self.POSITION_CRS, self.tr("CRS of the positions"), optional=True),
            "Where the file does not name one: ASP (default EPSG:4978, ECEF) and "
            "omega-phi-kappa tables (required; projected or geographic).")
        self._add(QgsProcessingParameterFile(
            self.INTERIOR, self.tr("Camera interior (.json or .xml)"),
            optional=True, fileFilter="Camera files (*.json *.xml);;All files (*)"),
            "For omega-phi-kappa tables: the cameras (focal length, format, lens).")
        self._add(QgsProcessingParameterNumber(
            self.PIXEL_SIZE, self.tr("Pixel size (mm)"), QgsProcessingParameterNumber.Type.Double,
            optional=True, minValue=0.0),
            "Where the file gives pixels but no pixel size (mm per pixel).")
        self._add(QgsProcessingParameterString(
            self.PAIRS, self.tr("Stereo pairs (L1,R1;L2,R2)"), optional=True),
            "Default: consecutive photos of each strip or group whose footprints overlap.")
        self.addParameter(QgsProcessingParameterFileDestination(
            self.OUTPUT, self.tr("Camera file"), self.tr("JSON files (*.json)")))
        for key, label in ((self.CAMERAS, "Cameras"), (self.PHOTOS, "Photos"),
                           (self.PAIRS, "Pairs"),
                           (self.SKIPPED, "Photos skipped (without an orientation)")):
            self.addOutput(QgsProcessingOutputNumber(key, self.tr(label)))

    def _read(self, parameters, context):
        p = {"input": self.parameterAsFile(parameters, self.INPUT, context),
             "more": [s.strip() for s in (self.parameterAsString(
                 parameters, self.MORE_INPUTS, context) or "").split(";") if s.strip()],
             "format": self.parameterAsEnumString(parameters, self.FORMAT, context) or "auto",
             "interior": self.parameterAsFile(parameters, self.INTERIOR, context) or None,
             "pairs": (self.parameterAsString(parameters, self.PAIRS, context) or "").strip(),
             "crs": None, "pixel": None}
        if not p["input"]:
            raise QgsProcessingException("INPUT: no camera export given")
        crs = self.parameterAsCrs(parameters, self.POSITION_CRS, context)
        if crs.isValid():
            p["crs"] = crs.authid() or crs.toWkt()
        if parameters.get(self.PIXEL_SIZE) not in (None, ""):
            p["pixel"] = self.parameterAsDouble(parameters, self.PIXEL_SIZE, context)
            if not p["pixel"] > 0:
                raise QgsProcessingException(f"PIXEL_SIZE (mm) must be greater than 0, "
                                             f"got {p['pixel']:g}")
        return p

    def processAlgorithm(self, parameters, context, feedback):
        p = self._read(parameters, context)
        out = self.parameterAsFileOutput(parameters, self.OUTPUT, context)
        feedback.pushInfo(f"Importing {os.path.basename(p['input'])}"
                          + (f" and {len(p['more'])} more" if p["more"] else "") + ".")
        try:
            res = importers.import_cameras(
                p["input"], p["more"], p["format"], p["crs"], p["interior"], p["pixel"],
                p["pairs"] or None)
            importers.write_camera_file(res, out, [p["input"], *p["more"], p["interior"]])
        except (importers.CameraImportError, ValueError, OSError) as exc:
            raise QgsProcessingException(str(exc)) from None
        for w in res.warnings:
            feedback.pushWarning(w)
        for pid, reason in res.skipped:
            feedback.pushWarning(f"photo {pid} skipped: {reason}")
        feedback.pushInfo(f"{len(res.photos)} photos, {len(res.pairs)} pairs, "
                          f"{len(res.skipped)} skipped; written to {out}.")
        used = {ph.camera for ph in res.photos.values()}
        return {self.OUTPUT: out, self.CAMERAS: len(used), self.PHOTOS: len(res.photos),
                self.PAIRS: len(res.pairs), self.SKIPPED: len(res.skipped)}

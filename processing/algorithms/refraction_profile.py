"""stereorefraction:refractionprofile — refraction and distortion profile of a mission."""
import json
import math

from qgis.core import (Qgis, QgsProcessing, QgsProcessingException, QgsProcessingOutputString,
                       QgsProcessingParameterEnum, QgsProcessingParameterFeatureSink,
                       QgsProcessingParameterFile, QgsProcessingParameterFileDestination,
                       QgsProcessingParameterNumber, QgsProcessingParameterString)

from ..core.geometry.zenith import ZENITH_MODES
from ..core.reporting import profile
from ..core.reporting.report import run_details
from .base import (HIGHEST_CAMERA_KM, HIGHEST_GROUND_KM, StereoAlgorithm,
                   require_height_km, require_non_negative, require_positive)

#: Ciddor (1996) holds 300..1700 nm
WAVELENGTH_RANGE_NM = (300.0, 1700.0)
#: focal length without a camera and without FOCAL_LENGTH: the Spacelab Metric
#: Camera's, which matches the default camera height of 250 km
DEFAULT_FOCAL_LENGTH_MM = 305.0


class RefractionProfileAlgorithm(StereoAlgorithm):
    ALTITUDE = "ALTITUDE"
    GROUND_HEIGHT = "GROUND_HEIGHT"
    FOCAL_LENGTH = "FOCAL_LENGTH"
    MAX_RADIUS = "MAX_RADIUS"
    STEP = "STEP"
    ZENITH = "ZENITH"
    CAMERAS = "CAMERAS"
    CAMERA = "CAMERA"
    WAVELENGTH = "WAVELENGTH"
    OUTPUT = "OUTPUT"
    REPORT = "REPORT"
    TABLE = "TABLE"
    WARNINGS = "WARNINGS"

    def name(self):
        return "refractionprofile"

    def displayName(self):
        return self.tr("Refraction and distortion profile")

    def initAlgorithm(self, config=None):
        num = QgsProcessingParameterNumber
        self.addParameter(num(self.ALTITUDE, self.tr("Camera height above sea level (km)"),
                              num.Type.Double, defaultValue=250.0))
        self.addParameter(num(self.GROUND_HEIGHT, self.tr("Ground height above sea level (km)"),
                              num.Type.Double, defaultValue=0.0))
        self.addParameter(num(self.FOCAL_LENGTH, self.tr("Focal length f (mm)"), num.Type.Double,
                              optional=True))
        self.addParameter(num(self.MAX_RADIUS, self.tr("Largest radius r (mm)"),
                              num.Type.Double, defaultValue=160.0))
        self.addParameter(num(self.STEP, self.tr("Radius step (mm)"), num.Type.Double,
                              defaultValue=10.0))
        self.addParameter(QgsProcessingParameterEnum(
            self.ZENITH, self.tr("Zenith angle at the ground"), list(ZENITH_MODES),
            defaultValue="geocentric", usesStaticStrings=True))
        self.addParameter(QgsProcessingParameterFile(
            self.CAMERAS, self.tr("Camera metadata file (.json)"),
            fileFilter="Camera metadata (*.json);;All files (*)", optional=True))
        camera = QgsProcessingParameterString(self.CAMERA, self.tr("Camera"), optional=True)
        # a drop-down of the chosen file's cameras in the dialog (plugin/camera_widget.py)
        camera.setMetadata({"widget_wrapper": {
            "class": "stereo_refraction.plugin.camera_widget.CameraNameWidgetWrapper"}})
        self.addParameter(camera)
        self.addParameter(num(self.WAVELENGTH, self.tr("Wavelength for the ray trace (nm)"),
                              num.Type.Double, defaultValue=550.0))
        self.addParameter(QgsProcessingParameterFeatureSink(
            self.OUTPUT, self.tr("Profile"), QgsProcessing.SourceType.TypeVector))
        self.addParameter(QgsProcessingParameterFileDestination(
            self.REPORT, self.tr("Report (HTML)"), self.tr("HTML files (*.html)"),
            optional=True, createByDefault=False))
        self.addOutput(QgsProcessingOutputString(self.TABLE, self.tr("Table (JSON rows)")))
        self.addOutput(QgsProcessingOutputString(self.WARNINGS,
                                                 self.tr("Validity warnings (JSON list)")))

    @staticmethod
    def _given(parameters, name):
        value = parameters.get(name)
        return not (value is None or (isinstance(value, str) and not value.strip()))

    def _read(self, parameters, context):
        p = {
            "altitude_km": self.parameterAsDouble(parameters, self.ALTITUDE, context),
            "ground_km": self.parameterAsDouble(parameters, self.GROUND_HEIGHT, context),
            "max_radius": self.parameterAsDouble(parameters, self.MAX_RADIUS, context),
            "step": self.parameterAsDouble(parameters, self.STEP, context),
            "zenith": self.parameterAsEnumString(parameters, self.ZENITH, context),
            "wavelength": self.parameterAsDouble(parameters, self.WAVELENGTH, context),
            "cameras": (self.parameterAsFile(parameters, self.CAMERAS, context) or "").strip()
            if self._given(parameters, self.CAMERAS) else "",
            "camera_name": (self.parameterAsString(parameters, self.CAMERA, context) or "").strip()
            if self._given(parameters, self.CAMERA) else "",
            "f": None,
            "camera": None,
        }
        for key, name in (("altitude_km", self.ALTITUDE), ("ground_km", self.GROUND_HEIGHT),
                          ("max_radius", self.MAX_RADIUS), ("step", self.STEP),
                          ("wavelength", self.WAVELENGTH)):
            if not math.isfinite(p[key]):
                raise QgsProcessingException(f"{name} must be a finite number, got {p[key]}")
        if p["ground_km"] < -0.5:
            raise QgsProcessingException(
                f"Ground height (GROUND_HEIGHT) must be at least -0.5 km, got "
                f"{p['ground_km']:g} km")
        require_height_km(self.GROUND_HEIGHT, "Ground height", p["ground_km"], HIGHEST_GROUND_KM)
        require_height_km(self.ALTITUDE, "Camera height", p["altitude_km"], HIGHEST_CAMERA_KM)
        if not p["altitude_km"] > p["ground_km"]:
            raise QgsProcessingException(
                f"Camera height (ALTITUDE) must be above the ground height "
                f"({p['ground_km']:g} km), got {p['altitude_km']:g} km")
        require_positive(self.STEP, "Radius step (mm)", p["step"])
        require_non_negative(self.MAX_RADIUS, "Largest radius r (mm)", p["max_radius"])
        n = int(math.floor(p["max_radius"] / p["step"] * (1 + 1e-12) + 1e-9)) + 1
        if n > profile.MAX_ROWS:
            raise QgsProcessingException(
                f"STEP ({p['step']:g} mm) gives {n} radii up to MAX_RADIUS "
                f"({p['max_radius']:g} mm), more than {profile.MAX_ROWS}; use a larger step")
        lo, hi = WAVELENGTH_RANGE_NM
        if not lo <= p["wavelength"] <= hi:
            raise QgsProcessingException(
                f"Wavelength (WAVELENGTH) must be within {lo:g}..{hi:g} nm (Ciddor 1996), "
                f"got {p['wavelength']:g}")
        if p["cameras"]:
            cset = self.load_camera_file(p["cameras"])
            names = list(cset.cameras)
            listed = ", ".join(f'"{c}"' for c in names) or "none"
            if p["camera_name"]:
                if p["camera_name"] not in cset.cameras:
                    raise QgsProcessingException(
                        f'Camera (CAMERA): unknown camera "{p["camera_name"]}" in '
                        f"{cset.path}; its cameras: {listed}")
                p["camera"] = cset.cameras[p["camera_name"]]
            elif len(names) == 1:
                p["camera"] = cset.cameras[names[0]]
                p["camera_name"] = names[0]
            elif not names:
                raise QgsProcessingException(
                    f"Camera metadata file (CAMERAS): {cset.path} defines no camera")
            else:
                raise QgsProcessingException(
                    f"Camera (CAMERA): the file {cset.path} has {len(names)} cameras ({listed}); "
                    "name one")
        elif p["camera_name"]:
            raise QgsProcessingException(
                f'Camera (CAMERA) "{p["camera_name"]}" given without a camera metadata file '
                "(CAMERAS)")
        if self._given(parameters, self.FOCAL_LENGTH):
            p["f"] = self.parameterAsDouble(parameters, self.FOCAL_LENGTH, context)
            if not math.isfinite(p["f"]):
                raise QgsProcessingException(
                    f"FOCAL_LENGTH must be a finite number, got {p['f']}")
            require_positive(self.FOCAL_LENGTH, "Focal length (mm)", p["f"])
        elif p["camera"] is not None:
            p["f"] = p["camera"].focal_length_mm
        else:
            p["f"] = DEFAULT_FOCAL_LENGTH_MM
        return p

    def processAlgorithm(self, parameters, context, feedback):
        p = self._read(parameters, context)
        try:
            prof = profile.refraction_profile(
                p["altitude_km"] * 1000.0, p["ground_km"] * 1000.0, p["f"], p["max_radius"],
                p["step"], zenith=p["zenith"], camera=p["camera"],
                wavelength_nm=p["wavelength"])
        except ValueError as exc:
            raise QgsProcessingException(str(exc)) from None
        warnings = prof["warnings"]
        for w in warnings:
            feedback.pushWarning(w)
        src = (f"camera {p['camera_name']} (f {p['camera'].focal_length_mm:g} mm)"
               if p["camera"] is not None else "no camera (distortion 0)")
        feedback.pushInfo(f"Camera height {p['altitude_km']:g} km, ground {p['ground_km']:g} km, "
                          f"f {p['f']:g} mm, {p['zenith']} zenith, {src}; "
                          f"{prof['radius_mm'].size} radii.")

        cols = profile.columns()
        rows = []
        for i in range(prof["radius_mm"].size):
            row = {}
            for name in cols:
                v = float(prof[name][i])
                row[name] = v + 0.0 if math.isfinite(v) else None
            rows.append(row)
        dest_id = self.write_table(parameters, self.OUTPUT, context, cols, rows)
        results = {self.OUTPUT: dest_id, self.TABLE: json.dumps(rows),
                   self.WARNINGS: json.dumps(warnings)}
        report = self.parameterAsFileOutput(parameters, self.REPORT, context)
        if report:
            inputs = run_details(Qgis.QGIS_VERSION) + [("camera height (km)", f"{p['altitude_km']:g}"),
                      ("ground height (km)", f"{p['ground_km']:g}"),
                      ("focal length (mm)", f"{p['f']:g}"),
                      ("radii (mm)", f"0 … {p['max_radius']:g}, step {p['step']:g}"),
                      ("zenith", p["zenith"]), ("wavelength (nm)", f"{p['wavelength']:g}"),
                      ("camera", src)]
            with open(report, "w", encoding="utf-8") as handle:
                handle.write(profile.profile_report(
                    prof, inputs, warnings,
                    camera_name=p["camera_name"] if p["camera"] is not None else None))
            results[self.REPORT] = report
        return results

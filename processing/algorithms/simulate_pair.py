"""stereorefraction:simulatepair — a synthetic stereo pair with known truth."""
import numpy as np
from qgis.core import (QgsCoordinateReferenceSystem, QgsFeature, QgsFeatureSink,
                       QgsFields, QgsGeometry, QgsPoint, QgsProcessing,
                       QgsProcessingException, QgsProcessingOutputNumber,
                       QgsProcessingParameterBoolean, QgsProcessingParameterCrs,
                       QgsProcessingParameterEnum, QgsProcessingParameterFeatureSink,
                       QgsProcessingParameterFileDestination, QgsProcessingParameterNumber,
                       QgsProcessingParameterRasterDestination,
                       QgsProcessingParameterRasterLayer, QgsWkbTypes)

from ..core.geometry import geodesy
from ..core.physics import refraction
from ..core.simulation import simulate
from ..core.formats.dem import DemSampler
from .base import StereoAlgorithm
from .compat import make_field

MISSION_KEYS = list(simulate.MISSIONS)
FIELDS = ["left", "right", "x1", "y1", "x2", "y2", "x_ref", "y_ref", "z_ref"]
CHUNK = 5000


class SimulatePairAlgorithm(StereoAlgorithm):
    MISSION = "MISSION"
    CENTER_LON = "CENTER_LON"
    CENTER_LAT = "CENTER_LAT"
    OVERLAP = "OVERLAP"
    GRID = "GRID"
    GROUND_HEIGHT = "GROUND_HEIGHT"
    DEM = "DEM"
    NOISE_UM = "NOISE_UM"
    TILT_DEG = "TILT_DEG"
    SEED = "SEED"
    REFRACTION_MODEL = "REFRACTION_MODEL"
    DISTORTION = "DISTORTION"
    FLIGHT_AZIMUTH = "FLIGHT_AZIMUTH"
    OUTPUT_CRS = "OUTPUT_CRS"
    POINTS = "POINTS"
    CAMERAS = "CAMERAS"
    DSM = "DSM"
    DSM_TRUTH = "DSM_TRUTH"
    DSM_CELL = "DSM_CELL"
    N_POINTS = "N_POINTS"
    N_DROPPED = "N_DROPPED"
    RMSE_UNCORRECTED = "RMSE_UNCORRECTED"

    def name(self):
        return "simulatepair"

    def displayName(self):
        return self.tr("Simulate a stereo pair")

    def initAlgorithm(self, config=None):
        num = QgsProcessingParameterNumber
        self._add(QgsProcessingParameterEnum(
            self.MISSION, self.tr("Mission (camera and height preset)"), MISSION_KEYS,
            defaultValue="genov", usesStaticStrings=True),
            "genov: f 200 mm, 1:1 200 000 (240 km); metric_camera: Spacelab 1983, f 305 mm, "
            "230 mm, 250 km; kh9: f 305 mm, 230×460 mm, 170 km; aerial: f 153 mm, 230 mm, "
            "3 km. Each preset camera has a lens distortion of a few µm.")
        self._add(num(self.CENTER_LON, self.tr("Centre longitude (degrees, WGS84)"),
                      num.Type.Double, defaultValue=13.4),
                  "Longitude of the centre of the stereo model (the midpoint of the nadir "
                  "points).")
        self._add(num(self.CENTER_LAT, self.tr("Centre latitude (degrees, WGS84)"),
                      num.Type.Double, defaultValue=52.5),
                  "Latitude of the centre of the stereo model, -90 to 90.")
        self._add(num(self.OVERLAP, self.tr("Forward overlap (%)"), num.Type.Double,
                      defaultValue=60.0),
                  "Overlap of the two photos along the flight line, between 0 and 100 %.")
        self._add(num(self.GRID, self.tr("Grid points per side"), num.Type.Integer,
                      defaultValue=21),
                  "The model is sampled by GRID × GRID ground points (at least 2).")
        self._add(num(self.GROUND_HEIGHT, self.tr("Ground height (m, ellipsoidal)"),
                      num.Type.Double, defaultValue=0.0),
                  "Constant terrain height, used when no DEM is given.")
        self._add(QgsProcessingParameterRasterLayer(
            self.DEM, self.tr("DEM (m, ellipsoidal)"), optional=True),
            "Terrain heights instead of GROUND_HEIGHT (band 1, bilinear). Grid points "
            "outside the DEM or on nodata are dropped.")
        self._add(num(self.NOISE_UM, self.tr("Image measurement noise σ (µm)"), num.Type.Double,
                      defaultValue=0.0),
                  "Gaussian noise added to each measured image coordinate.")
        self._add(num(self.TILT_DEG, self.tr("Photo tilt (degrees)"), num.Type.Double,
                      defaultValue=0.0),
                  "t ≠ 0 gives the photos small, different attitudes: left (ω, φ, κ) += "
                  "(t, −t/2, t/4), right (−t/2, t, −t/4).")
        self._add(num(self.SEED, self.tr("Random seed of the noise"), num.Type.Integer,
                      defaultValue=0, minValue=0),
                  "The same seed gives the same noise.")
        self._add(QgsProcessingParameterEnum(
            self.REFRACTION_MODEL, self.tr("Refraction model of the atmosphere"),
            list(refraction.MODELS), defaultValue="raytrace", usesStaticStrings=True),
            "raytrace (default, the reference: direct ray trace through the US Standard "
            "Atmosphere 1976), kustin, saastamoinen, ardc, or none (no refraction).")
        self._add(QgsProcessingParameterBoolean(
            self.DISTORTION, self.tr("Lens distortion of the preset camera"),
            defaultValue=True),
            "Off: ideal lens; the camera file then has no distortion either.")
        self._add(num(self.FLIGHT_AZIMUTH, self.tr("Flight azimuth (degrees from North)"),
                      num.Type.Double, defaultValue=90.0),
                  "Direction from the left to the right photo, clockwise from North "
                  "(90 = East).")
        self._add(QgsProcessingParameterCrs(
            self.OUTPUT_CRS, self.tr("CRS of the point layer"), defaultValue="EPSG:4326",
            optional=True),
            "CRS of the geometries and of x_ref, y_ref, z_ref. Default EPSG:4326 "
            "(Z = ellipsoidal height).")
        self.addParameter(QgsProcessingParameterFeatureSink(
            self.POINTS, self.tr("Simulated points (uncorrected)"),
            QgsProcessing.SourceType.TypeVectorPoint))
        self.addParameter(QgsProcessingParameterFileDestination(
            self.CAMERAS, self.tr("Camera metadata file"), self.tr("JSON files (*.json)")))
        self._add(QgsProcessingParameterRasterDestination(
            self.DSM, self.tr("DSM of uncorrected software"), optional=True,
            createByDefault=False),
            "The DSM that uncorrected software would make from the pair over the terrain: "
            "for each cell centre (in OUTPUT_CRS) the ground point whose straight-ray "
            "intersection lands there, its height (ellipsoidal). Feed it to Correct a "
            "stereo DSM raster.")
        self._add(QgsProcessingParameterRasterDestination(
            self.DSM_TRUTH, self.tr("True terrain on the DSM's grid"), optional=True,
            createByDefault=False), "The terrain height at the same cell centres (also "
                                    "where the photos do not both see it).")
        self._add(num(self.DSM_CELL, self.tr("DSM cell size (m)"),
                      num.Type.Double, defaultValue=100.0, minValue=0.0),
                  "Ground size of the cells (in a geographic OUTPUT_CRS: converted to "
                  "degrees at the centre).")
        self.addOutput(QgsProcessingOutputNumber(self.N_POINTS, self.tr("Number of points")))
        self.addOutput(QgsProcessingOutputNumber(self.N_DROPPED,
                                                 self.tr("Grid points dropped")))
        self.addOutput(QgsProcessingOutputNumber(
            self.RMSE_UNCORRECTED, self.tr("3D RMSE of the uncorrected points (m)")))

    # ---------------------------------------------------------------- parameters
    def _read(self, parameters, context):
        p = {
            "mission": self.parameterAsEnumString(parameters, self.MISSION, context),
            "lon": self.parameterAsDouble(parameters, self.CENTER_LON, context),
            "lat": self.parameterAsDouble(parameters, self.CENTER_LAT, context),
            "overlap": self.parameterAsDouble(parameters, self.OVERLAP, context),
            "grid": self.parameterAsInt(parameters, self.GRID, context),
            "ground": self.parameterAsDouble(parameters, self.GROUND_HEIGHT, context),
            "noise": self.parameterAsDouble(parameters, self.NOISE_UM, context),
            "tilt": self.parameterAsDouble(parameters, self.TILT_DEG, context),
            "seed": self.parameterAsInt(parameters, self.SEED, context),
            "model": self.parameterAsEnumString(parameters, self.REFRACTION_MODEL, context),
            "distortion": self.parameterAsBoolean(parameters, self.DISTORTION, context),
            "azimuth": self.parameterAsDouble(parameters, self.FLIGHT_AZIMUTH, context),
        }
        if p["mission"] not in simulate.MISSIONS:
            raise QgsProcessingException(
                f"MISSION: unknown mission {p['mission']!r} (use {', '.join(MISSION_KEYS)})")
        if p["grid"] < 2:
            raise QgsProcessingException(f"GRID (points per side) must be at least 2, "
                                         f"got {p['grid']}")
        if not 0.0 < p["overlap"] < 100.0:
            raise QgsProcessingException(f"OVERLAP (%) must be between 0 and 100 "
                                         f"(exclusive), got {p['overlap']:g}")
        if not p["noise"] >= 0.0:
            raise QgsProcessingException(f"NOISE_UM (µm) must not be negative, "
                                         f"got {p['noise']:g}")
        if not -90.0 <= p["lat"] <= 90.0:
            raise QgsProcessingException(f"CENTER_LAT (degrees) must be in [-90, 90], "
                                         f"got {p['lat']:g}")
        height = simulate.MISSIONS[p["mission"]].height_m
        if self.DEM not in parameters or not parameters.get(self.DEM):
            if not p["ground"] < height:
                raise QgsProcessingException(
                    f"GROUND_HEIGHT (m) must be below the camera height of the "
                    f"{p['mission']} mission ({height:g} m), got {p['ground']:g}")
        return p

    # ---------------------------------------------------------------- run
    def processAlgorithm(self, parameters, context, feedback):
        p = self._read(parameters, context)
        dem = None
        layer = self.parameterAsRasterLayer(parameters, self.DEM, context)
        if layer is not None:
            try:
                dem = DemSampler(layer.source())
            except ValueError as exc:
                raise QgsProcessingException(f"DEM: {exc}") from None
        crs = self.parameterAsCrs(parameters, self.OUTPUT_CRS, context)
        if not crs.isValid():
            crs = QgsCoordinateReferenceSystem("EPSG:4326")
        try:
            tr = geodesy.CrsTransform(crs.authid() or crs.toWkt())
        except ValueError as exc:
            raise QgsProcessingException(f"OUTPUT_CRS: {exc}") from None

        feedback.pushInfo(f"Simulating the {p['mission']} pair: {p['grid']}×{p['grid']} "
                          f"grid, refraction {p['model']}, distortion "
                          f"{'on' if p['distortion'] else 'off'}, noise {p['noise']:g} µm.")
        feedback.setProgress(1)
        try:
            res = simulate.simulate_pair(
                p["mission"], p["lon"], p["lat"], overlap_pct=p["overlap"], grid=p["grid"],
                ground_height_m=p["ground"], dem=dem, noise_um=p["noise"],
                tilt_deg=p["tilt"], seed=p["seed"], refraction_model=p["model"],
                distortion=p["distortion"], flight_azimuth_deg=p["azimuth"])
        except ValueError as exc:
            raise QgsProcessingException(str(exc)) from None
        for w in res["warnings"]:
            feedback.pushWarning(w)
        feedback.pushInfo(
            f"Base {res['base_m'] / 1000:.3f} km, flying height {res['flying_height_m'] / 1000:.3f}"
            f" km above the ground, {res['n_points']} points, {res['n_dropped']} dropped; "
            f"refraction angles by {res['refraction_method']}; 3D RMSE of the uncorrected "
            f"points {res['rmse_uncorrected_m']:.3f} m.")
        feedback.setProgress(20)

        cams_path = self.parameterAsFileOutput(parameters, self.CAMERAS, context)
        simulate.write_cameras(res, cams_path)

        fields = QgsFields()
        for name in FIELDS:
            fields.append(make_field(name, str if name in ("left", "right") else float))
        sink, dest_id = self.parameterAsSink(parameters, self.POINTS, context, fields,
                                             QgsWkbTypes.Type.PointZ, crs)
        if sink is None:
            raise QgsProcessingException(self.invalidSinkError(parameters, self.POINTS))
        x, y, z = tr.from_geodetic(res["lon"], res["lat"], res["h"])
        xr, yr, zr = tr.from_geodetic(res["lon_ref"], res["lat_ref"], res["h_ref"])
        cols = [res["x1"], res["y1"], res["x2"], res["y2"], xr, yr, zr]
        cols = [c.tolist() for c in cols]
        x, y, z = x.tolist(), y.tolist(), z.tolist()
        n = res["n_points"]
        for start in range(0, n, CHUNK):
            if feedback.isCanceled():
                feedback.pushWarning(f"Canceled after {start} of {n} points.")
                break
            feats = []
            for i in range(start, min(start + CHUNK, n)):
                feat = QgsFeature(fields)
                feat.setGeometry(QgsGeometry(QgsPoint(x[i], y[i], z[i])))
                feat.setAttributes(["L", "R"] + [c[i] for c in cols])
                feats.append(feat)
            sink.addFeatures(feats, QgsFeatureSink.Flag.FastInsert)
            feedback.setProgress(20 + 80 * min(start + CHUNK, n) / max(n, 1))
        out = {self.POINTS: dest_id, self.CAMERAS: cams_path,
               self.N_POINTS: n, self.N_DROPPED: res["n_dropped"],
               self.RMSE_UNCORRECTED: res["rmse_uncorrected_m"]}
        out.update(self._dsm(parameters, context, feedback, res, crs, dem, p["ground"]))
        return out

    def _dsm(self, parameters, context, feedback, res, crs, dem, ground):
        """The DSM and DSM_TRUTH outputs (core.simulation.dsm), when asked for."""
        from ..core.dsm.run import write_raster
        from ..core.simulation import dsm as sim_dsm

        paths = {k: self.parameterAsOutputLayer(parameters, k, context)
                 for k in (self.DSM, self.DSM_TRUTH)}
        paths = {k: v for k, v in paths.items() if v}
        if not paths or feedback.isCanceled():
            return {}
        for k, v in paths.items():
            if not v.lower().endswith((".tif", ".tiff")):
                raise QgsProcessingException(f"{k}: the raster is a GeoTIFF; give a .tif name")
        cell = self.parameterAsDouble(parameters, self.DSM_CELL, context)
        if not cell > 0:
            raise QgsProcessingException(f"DSM_CELL (m) must be greater than 0, got {cell:g}")

        def surface(lon, lat):
            if dem is not None:
                return dem.sample(lon, lat)
            return np.full(np.shape(lon), float(ground))

        feedback.pushInfo("Tracing the DSM of uncorrected software ...")
        try:
            d = sim_dsm.simulated_dsm(res, crs.authid() or crs.toWkt(), cell, surface)
        except ValueError as exc:
            raise QgsProcessingException(str(exc)) from None
        feedback.pushInfo(f"DSM {d['width']} × {d['height']} cells, "
                          f"{int(np.count_nonzero(d['seen']))} seen by both photos.")
        arrays = {self.DSM: d["dsm"], self.DSM_TRUTH: d["truth"]}
        for k, v in paths.items():
            write_raster(v, arrays[k], d["geotransform"], crs.authid() or crs.toWkt())
        return paths

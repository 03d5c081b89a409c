"""The parameters of a correction that correctpoints and correctdsm share (interface.md):
GEOID_UNDULATION, REFRACTION_MODEL, WAVELENGTH, ZENITH, DISTORTION, EARTH_CURVATURE,
METHOD, defined once with one label each (help, bounds and the advanced flag are data
in resources/help/<algorithm>.json), and read back once into the values of
``core.correction.options.Options``."""
from qgis.core import (QgsProcessingException, QgsProcessingParameterBoolean,
                       QgsProcessingParameterEnum, QgsProcessingParameterNumber)

from ..core.correction.options import METHODS
from ..core.geometry.zenith import ZENITH_MODES
from ..core.physics import refraction

NAMES = ("GEOID_UNDULATION", "REFRACTION_MODEL", "WAVELENGTH", "ZENITH", "DISTORTION",
         "EARTH_CURVATURE", "METHOD")


class CorrectionParameterNames:
    """The shared parameters' ids as class attributes (a mixin of the algorithms)."""
    GEOID_UNDULATION = "GEOID_UNDULATION"
    REFRACTION_MODEL = "REFRACTION_MODEL"
    WAVELENGTH = "WAVELENGTH"
    ZENITH = "ZENITH"
    DISTORTION = "DISTORTION"
    EARTH_CURVATURE = "EARTH_CURVATURE"
    METHOD = "METHOD"


def add_correction_parameters(alg):
    """Add the shared parameters to ``alg`` (a StereoAlgorithm), in the contract's order."""
    num = QgsProcessingParameterNumber
    tr = alg.tr
    alg.addParameter(num("GEOID_UNDULATION", tr("Geoid undulation N (m)"), num.Type.Double,
                         defaultValue=0.0))
    alg.addParameter(QgsProcessingParameterEnum(
        "REFRACTION_MODEL", tr("Refraction model"), list(refraction.MODELS),
        defaultValue="raytrace", usesStaticStrings=True))
    alg.addParameter(num("WAVELENGTH", tr("Wavelength for the ray trace (nm)"),
                         num.Type.Double, defaultValue=550.0))
    alg.addParameter(QgsProcessingParameterEnum(
        "ZENITH", tr("Zenith angle"), list(ZENITH_MODES), defaultValue="geocentric",
        usesStaticStrings=True))
    alg.addParameter(QgsProcessingParameterBoolean(
        "DISTORTION", tr("Correct the lens distortion"), defaultValue=True))
    alg.addParameter(QgsProcessingParameterBoolean(
        "EARTH_CURVATURE", tr("Earth curvature (flat-frame input only)"), defaultValue=False))
    alg.addParameter(QgsProcessingParameterEnum(
        "METHOD", tr("Method"), list(METHODS), defaultValue="rigorous",
        usesStaticStrings=True))


def correction_values(alg, parameters, context):
    """The shared parameters as keyword values: ``model_name``, ``wavelength_nm``,
    ``zenith``, ``distortion``, ``earth_curvature``, ``method``, ``geoid_undulation_m``;
    a wavelength that is not positive raises QgsProcessingException naming it."""
    wavelength = alg.parameterAsDouble(parameters, "WAVELENGTH", context)
    if not wavelength > 0:
        raise QgsProcessingException(
            f"Wavelength (WAVELENGTH) must be > 0 nm, got {wavelength:g}")
    return dict(
        model_name=alg.parameterAsEnumString(parameters, "REFRACTION_MODEL", context),
        wavelength_nm=wavelength,
        zenith=alg.parameterAsEnumString(parameters, "ZENITH", context),
        distortion=alg.parameterAsBool(parameters, "DISTORTION", context),
        earth_curvature=alg.parameterAsBool(parameters, "EARTH_CURVATURE", context),
        method=alg.parameterAsEnumString(parameters, "METHOD", context),
        geoid_undulation_m=alg.parameterAsDouble(parameters, "GEOID_UNDULATION", context))

"""Physical and geodetic constants shared by the core modules (method.md preamble)."""
from geographiclib.constants import Constants

#: arcseconds per radian
RHO_ARCSEC = 206264.806
#: WGS84 semi-major axis (m) and flattening, from GeographicLib
WGS84_A = Constants.WGS84_a
WGS84_F = Constants.WGS84_f
#: mean Earth radius (m) of the spherical models (refraction ray trace, curvature)
EARTH_RADIUS_M = 6371000.0

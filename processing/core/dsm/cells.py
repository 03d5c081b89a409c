"""Exact corrections of DSM cells, through ONE adapter onto the point corrector.

A DSM cell (i, j, h) is an uncorrected straight-ray intersection (method.md §9):
it is corrected as a point in back-projection mode (correctpoints without image
fields).  :func:`correct_ecef` is the only call into ``correction.correct``; the
rest of the DSM code sees its result through it.

Per cell the correction is given as the fields of :data:`FIELDS`: ``di``, ``dj``
(the horizontal shift in fractional cells), ``dh`` (the change of the raster
height, m), ``d_east``, ``d_north``, ``d_up`` (m, ENU at the uncorrected point, as
correctpoints reports) and ``miss_after`` (m, intersection residual after the
correction).
"""
import threading
from dataclasses import dataclass

import numpy as np

from ..correction import correct
from ..geometry.projection import object_to_image, outside_format
from ..physics import refraction

__all__ = ["FIELDS", "CorrectionSpec", "correct_ecef", "exact_corrections", "image_points",
           "seen_by_both", "seen_in_images"]

FIELDS = ("di", "dj", "dh", "d_east", "d_north", "d_up", "miss_after")
#: the fields the output DSM needs (the others only for the CORRECTIONS bands)
DSM_FIELDS = ("di", "dj", "dh")
#: the fields of the CORRECTIONS bands, in band order
BAND_FIELDS = ("d_east", "d_north", "d_up", "miss_after")

NOT_SEEN = "not seen by both photos (outside a photo's format or behind a camera)"
_MODELS = {}
_LOCK = threading.Lock()


@dataclass
class CorrectionSpec:
    """How to correct one pair, in a form that pickles (for worker processes and Dask):
    the two photos and cameras (formats.cameras objects) and the options of
    correctpoints by value; the refraction model is made once per process."""
    left: object
    right: object
    camera_left: object
    camera_right: object
    model_name: str = "raytrace"
    wavelength_nm: float = 550.0
    zenith: str = "geocentric"
    distortion: bool = True
    earth_curvature: bool = False
    method: str = "rigorous"
    geoid_undulation_m: float = 0.0

    def options(self):
        key = (self.model_name, float(self.wavelength_nm))
        with _LOCK:
            model = _MODELS.get(key)
            if model is None:
                model = _MODELS[key] = refraction.get_model(self.model_name,
                                                            wavelength_nm=self.wavelength_nm)
        return correct.Options(model=model, zenith=self.zenith, distortion=self.distortion,
                               earth_curvature=self.earth_curvature, method=self.method,
                               geoid_undulation_m=self.geoid_undulation_m)


def correct_ecef(spec, points_ecef):
    """THE adapter onto the point corrector: correct uncorrected points (ECEF (N, 3),
    m) of the pair ``spec`` in back-projection mode.  Returns ``(ok, reason, after,
    d_enu, miss_after)``: bool (N,), str (N,) ('' where ok), corrected ECEF (N, 3)
    (NaN where rejected), the correction in ENU at the point (N, 3) (m) and the miss
    distance after the correction (N,) (m)."""
    res = correct.correct_pair(spec.left, spec.right, spec.camera_left, spec.camera_right,
                               spec.options(), points_ecef=points_ecef)
    return res["ok"], res["reason"], res["after"], res["d_enu"], res["miss_after"]


#: points corrected at a time (memory: the corrector's arrays of a chunk)
CHUNK_POINTS = 65536


def exact_corrections(spec, grid, i, j, h, ecef=None, workers=1):
    """:func:`_exact` in chunks of CHUNK_POINTS (same results, bounded memory), on
    ``workers`` threads when there are several chunks (the lattice's nodes and checks,
    computed before the blocks start)."""
    i, j, h = (np.asarray(a, float).ravel() for a in (i, j, h))
    if i.size <= CHUNK_POINTS:
        return _exact(spec, grid, i, j, h, ecef)

    def part(s):
        return _exact(spec, grid, i[s:s + CHUNK_POINTS], j[s:s + CHUNK_POINTS],
                      h[s:s + CHUNK_POINTS], None if ecef is None else ecef[s:s + CHUNK_POINTS])

    starts = range(0, i.size, CHUNK_POINTS)
    if workers > 1:
        import concurrent.futures

        with concurrent.futures.ThreadPoolExecutor(max_workers=workers) as pool:
            parts = list(pool.map(part, starts))
    else:
        parts = [part(s) for s in starts]
    return (np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]),
            np.concatenate([p[2] for p in parts], axis=1))


def _exact(spec, grid, i, j, h, ecef=None):
    """Exact corrections of cells (i, j) at heights h (arrays (N,)) of ``grid``
    (dsm.grid.RasterGrid); ``ecef``: their ECEF positions when known.  Returns
    ``(ok, reason, values)``, values (len(FIELDS), N) float64, NaN where not ok."""
    i, j, h = (np.asarray(a, float).ravel() for a in (i, j, h))
    values = np.full((len(FIELDS), i.size), np.nan)
    if i.size == 0:
        return np.zeros(0, bool), np.zeros(0, object), values
    if ecef is None:
        ecef = grid.to_ecef(i, j, h)
    # the points no photo pair sees are rejected here: the corrector would write a
    # reason per point for them, slowly
    seen = seen_by_both(spec, ecef)
    ok = np.zeros(i.size, bool)
    reason = np.full(i.size, NOT_SEEN, dtype=object)
    after = np.full((i.size, 3), np.nan)
    d_enu = np.full((i.size, 3), np.nan)
    miss = np.full(i.size, np.nan)
    s = np.flatnonzero(seen)
    if s.size:
        ok[s], reason[s], after[s], d_enu[s], miss[s] = correct_ecef(spec, ecef[s])
    if np.any(ok):
        ia, ja, ha = grid.from_ecef(after[ok])
        values[0, ok] = ia - i[ok]
        values[1, ok] = ja - j[ok]
        values[2, ok] = ha - h[ok]
        values[3:6, ok] = d_enu[ok].T
        values[6, ok] = miss[ok]
    ok = ok & np.all(np.isfinite(values), axis=0)
    values[:, ~ok] = np.nan
    return ok, reason, values


def image_points(spec, points_ecef):
    """Straight back-projection of ECEF points into both photos (what uncorrected
    software measured): ((x1, y1), (x2, y2)) in mm, NaN behind a camera."""
    out = []
    for photo, cam in ((spec.left, spec.camera_left), (spec.right, spec.camera_right)):
        x, y, _ = object_to_image(photo.r_image_to_ecef, photo.position_ecef,
                                  cam.focal_length_mm, cam.principal_point_mm, points_ecef)
        out.append((x, y))
    return out


def seen_by_both(spec, points_ecef):
    """True where a point projects in front of both cameras and inside both formats:
    the test by which the point corrector rejects a point it cannot correct."""
    return seen_in_images(spec, image_points(spec, points_ecef))


def seen_in_images(spec, images):
    """:func:`seen_by_both` from the points' straight back-projections ``images``
    (as :func:`image_points` gives them: ((x1, y1), (x2, y2)), mm)."""
    seen = None
    for (x, y), cam in zip(images, (spec.camera_left, spec.camera_right)):
        inside = ~outside_format(cam.format_mm, x, y)
        seen = inside if seen is None else seen & inside
    return seen

"""Per-point refraction, distortion and Earth-curvature correction of a stereo pair.

The core of ``stereorefraction:correctpoints``, on numpy arrays of one pair's points.
Frames: WGS84 ECEF (m) for all geometry; corrections reported in the local
East-North-Up frame at the uncorrected point (method.md §1).

Per point (method.md §2–§6):

1. Measured image coordinates (mm) come either from the layer (mode ``image``) or from
   back-projecting the uncorrected 3D point into both photos along straight rays (mode
   ``point``: that is what the uncorrected software must have measured).
2. The uncorrected point is the least-squares intersection of the straight rays of the
   measured coordinates (§4) — in mode ``point`` the input point itself.
3. Lens distortion is removed (§3) by iteration; a point whose removal does not
   converge is rejected.
4. ``rigorous`` (default): the refraction angle λ of each ray is taken from the model at
   the ground zenith angle Z of the current ground point (``geocentric``: between the
   ellipsoid normal at the point and the chord to the camera; ``flat``: tan Z = L/H
   with L the geodesic distance from the nadir point), each ray is turned toward nadir
   by λ (and away by the Earth-curvature angle of §6 when asked), the rays are
   re-intersected, and this repeats until the point moves by less than 1 mm.
   ``genov``: Genov's published linearization (§5) in a normal-case model frame (X along
   the horizontal base, Y left of it, Z down at the pair's reference point), applied to
   the uncorrected point and rotated into ENU; the distortion and curvature angles are
   treated exactly like refraction angles, as in the paper.

Everything is vectorized over the points of a pair; loops run over iterations only.
"""
from dataclasses import dataclass, field

import numpy as np

from . import geodesy
from .curvature import curvature_angle_rad
from .genov import components, genov_corrections
from .intersection import intersect_rays
from .projection import image_to_ray, object_to_image, outside_format
from .rays import turn_toward

METHODS = ("rigorous", "genov")
ZENITH_MODES = ("geocentric", "flat")


@dataclass
class Options:
    """How to correct.  ``model``: a refraction model (refraction.get_model);
    ``geoid_undulation_m`` N: ellipsoidal = layer height + N, and the atmosphere is
    entered with heights above sea level (ellipsoidal − N)."""
    model: object
    zenith: str = "geocentric"
    distortion: bool = True
    earth_curvature: bool = False
    method: str = "rigorous"
    geoid_undulation_m: float = 0.0
    tolerance_m: float = 1e-4
    max_iterations: int = 20
    min_intersection_angle_deg: float = 0.5
    earth_radius_m: float = 6371000.0
    warnings: list = field(default_factory=list)


def _reject(reason, mask, text):
    """Record ``text`` as the reason of the points in ``mask`` that have none yet."""
    new = mask & (reason == "")
    reason[new] = text
    return new


def _nadir_angle(direction, nadir):
    d = direction / np.linalg.norm(direction, axis=-1, keepdims=True)
    c = np.clip(d @ nadir, -1.0, 1.0)
    return np.arccos(c)


class _PhotoGeometry:
    """A photo's camera, centre, nadir direction and heights, ready for arrays."""

    def __init__(self, photo, camera, undulation_m):
        self.photo = photo
        self.camera = camera
        self.centre = np.asarray(photo.position_ecef, float)
        self.r = np.asarray(photo.r_image_to_ecef, float)
        self.f = float(camera.focal_length_mm)
        self.pp = tuple(float(v) for v in camera.principal_point_mm)
        self.up = geodesy.enu_basis(photo.lon_deg, photo.lat_deg)[:, 2]
        self.nadir = -self.up
        self.height_msl_m = float(photo.h_m) - undulation_m

    def ray(self, x, y):
        return image_to_ray(self.r, self.f, self.pp, x, y)


def zenith_angles(points_ecef, lon_deg, lat_deg, h_m, geo, mode):
    """Ground zenith angle Z (rad) of the chord from each point to the camera ``geo``.

    ``geocentric``: angle between the ellipsoid normal at the point and the chord
    (ECEF vectors, method.md §2); ``flat``: tan Z = L/H (seed eq. 2), L the geodesic
    distance of the point from the photo's nadir point (GeographicLib), H the camera
    height above the point.
    """
    if mode == "geocentric":
        lat = np.radians(lat_deg)
        lon = np.radians(lon_deg)
        cl = np.cos(lat)
        up = np.stack([cl * np.cos(lon), cl * np.sin(lon), np.sin(lat)], axis=-1)
        chord = geo.centre - points_ecef
        cosz = np.einsum("ij,ij->i", chord, up) / np.linalg.norm(chord, axis=-1)
        return np.arccos(np.clip(cosz, -1.0, 1.0))
    if mode == "flat":
        dist, _ = geodesy.geodesic_inverse(geo.photo.lon_deg, geo.photo.lat_deg, lon_deg,
                                           lat_deg)
        return np.arctan2(dist, geo.photo.h_m - h_m)
    raise ValueError(f"unknown zenith mode {mode!r}; use one of {', '.join(ZENITH_MODES)}")


def correct_pair(left, right, camera_left, camera_right, options, image=None,
                 points_ecef=None):
    """Correct the points of one stereo pair.

    ``left``/``right``: cameras.Photo; ``camera_left``/``camera_right``: cameras.Camera.
    Give either ``image`` = (x1, y1, x2, y2) measured image coordinates (mm, arrays) or
    ``points_ecef`` (N, 3) uncorrected points (WGS84 ECEF, m).

    Returns a dict of arrays over the N points: ``ok`` (bool), ``reason`` (str, '' where
    ok), ``before`` and ``after`` (ECEF, m; NaN where rejected), ``d_enu`` (N, 3) (m,
    after − before in ENU at the uncorrected point), ``refr1 refr2 dist1 dist2``
    (rad: refraction and distortion angle in the left/right photo), ``zenith1 zenith2``
    (rad), ``miss_before miss_after`` (m), and ``iterations`` (int) and
    ``outside_table`` (count of image points where a radial table was extrapolated).
    """
    if options.method not in METHODS:
        raise ValueError(f"unknown method {options.method!r}; use one of {', '.join(METHODS)}")
    und = float(options.geoid_undulation_m)
    g1 = _PhotoGeometry(left, camera_left, und)
    g2 = _PhotoGeometry(right, camera_right, und)

    if image is not None:
        x1, y1, x2, y2 = (np.asarray(a, float).ravel() for a in image)
        n = x1.size
        reason = np.full(n, "", dtype=object)
        for name, arr in (("X1", x1), ("Y1", y1), ("X2", x2), ("Y2", y2)):
            _reject(reason, ~np.isfinite(arr), f"missing or NaN image coordinate {name}")
        before_given = None
    else:
        pts = np.asarray(points_ecef, float).reshape(-1, 3)
        n = pts.shape[0]
        reason = np.full(n, "", dtype=object)
        _reject(reason, ~np.all(np.isfinite(pts), axis=1), "point has no finite 3D position")
        x1, y1, front1 = object_to_image(g1.r, g1.centre, g1.f, g1.pp, pts)
        x2, y2, front2 = object_to_image(g2.r, g2.centre, g2.f, g2.pp, pts)
        _reject(reason, ~front1, f"point behind camera of photo {left.id}")
        _reject(reason, ~front2, f"point behind camera of photo {right.id}")
        before_given = pts

    for g, x, y in ((g1, x1, y1), (g2, x2, y2)):
        out = outside_format(g.camera.format_mm, x, y)
        bad = out & (reason == "")
        if np.any(bad):
            w, h = g.camera.format_mm
            for i in np.flatnonzero(bad):
                reason[i] = (f"image point outside the camera format of photo {g.photo.id} "
                             f"(x={x[i]:.3f}, y={y[i]:.3f} mm; format {w:g} x {h:g} mm)")

    ok = reason == ""
    idx = np.flatnonzero(ok)
    result = {
        "ok": ok, "reason": reason,
        "before": np.full((n, 3), np.nan), "after": np.full((n, 3), np.nan),
        "d_enu": np.full((n, 3), np.nan),
        **{k: np.full(n, np.nan) for k in ("refr1", "refr2", "dist1", "dist2", "zenith1",
                                            "zenith2", "miss_before", "miss_after")},
        "iterations": 0, "outside_table": 0,
    }
    if idx.size == 0:
        return result

    mx1, my1, mx2, my2 = x1[idx], y1[idx], x2[idx], y2[idx]
    sub_reason = reason[idx]

    # 2. the uncorrected intersection of the straight measured rays
    d1 = g1.ray(mx1, my1)
    d2 = g2.ray(mx2, my2)
    inter = intersect_rays(g1.centre, d1, g2.centre, d2)
    _reject(sub_reason, ~((inter["t1"] > 0) & (inter["t2"] > 0)),
            "point behind a camera (the measured rays meet behind a projection centre)")
    min_sin = np.sin(np.radians(options.min_intersection_angle_deg))
    flat_rays = inter["sin_angle"] < min_sin
    if np.any(flat_rays & (sub_reason == "")):
        for i in np.flatnonzero(flat_rays & (sub_reason == "")):
            ang = np.degrees(np.arcsin(min(inter["sin_angle"][i], 1.0)))
            sub_reason[i] = (f"rays nearly parallel: intersection angle {ang:.3f}° < "
                             f"{options.min_intersection_angle_deg:g}° (ill-conditioned)")
    before = inter["point"] if before_given is None else before_given[idx]
    miss_before = inter["miss"]

    # 3. lens distortion
    ux1, uy1, ux2, uy2 = mx1, my1, mx2, my2
    if options.distortion:
        outs = []
        for g, mx, my, label in ((g1, mx1, my1, 1), (g2, mx2, my2, 2)):
            dx, dy, conv = g.camera.distortion.undistort(mx - g.pp[0], my - g.pp[1])
            _reject(sub_reason, ~conv,
                    f"lens distortion removal did not converge in photo {g.photo.id}")
            outs.append((dx + g.pp[0], dy + g.pp[1]))
            result["outside_table"] += int(np.count_nonzero(
                g.camera.distortion.outside_table(np.hypot(mx - g.pp[0], my - g.pp[1]))))
        (ux1, uy1), (ux2, uy2) = outs
    e1 = g1.ray(ux1, uy1)
    e2 = g2.ray(ux2, uy2)
    dist1 = _nadir_angle(d1, g1.nadir) - _nadir_angle(e1, g1.nadir)
    dist2 = _nadir_angle(d2, g2.nadir) - _nadir_angle(e2, g2.nadir)

    good = sub_reason == ""
    sel = np.flatnonzero(good)
    e1, e2 = e1[sel], e2[sel]
    model = options.model

    def angles(point):
        lon, lat, h = geodesy.ecef_to_geodetic(point)
        z1 = zenith_angles(point, lon, lat, h, g1, options.zenith)
        z2 = zenith_angles(point, lon, lat, h, g2, options.zenith)
        h_msl = h - und
        lam1 = np.asarray(model.angle(z1, g1.height_msl_m, h_msl), float)
        lam2 = np.asarray(model.angle(z2, g2.height_msl_m, h_msl), float)
        return z1, z2, lam1, lam2, h

    def curvature(direction, g, h):
        if not options.earth_curvature:
            return 0.0
        r_equiv = g.f * np.tan(_nadir_angle(direction, g.nadir))
        return curvature_angle_rad(r_equiv, g.photo.h_m - h, g.f, options.earth_radius_m)

    if options.method == "rigorous":
        point = intersect_rays(g1.centre, e1, g2.centre, e2)["point"]
        moving = np.ones(sel.size, bool)
        it = 0
        while True:
            it += 1
            z1, z2, lam1, lam2, h = angles(point)
            c1 = turn_toward(e1, g1.nadir, lam1 - curvature(e1, g1, h))
            c2 = turn_toward(e2, g2.nadir, lam2 - curvature(e2, g2, h))
            after = intersect_rays(g1.centre, c1, g2.centre, c2)
            step = np.linalg.norm(after["point"] - point, axis=1)
            point = after["point"]
            moving = step >= options.tolerance_m
            if not np.any(moving) or it >= options.max_iterations:
                break
        result["iterations"] = it
        sub_sel_reason = sub_reason[sel]
        _reject(sub_sel_reason, moving,
                f"refraction iteration did not converge to {options.tolerance_m:g} m in "
                f"{options.max_iterations} iterations")
        _reject(sub_sel_reason, ~((after["t1"] > 0) & (after["t2"] > 0)),
                "corrected rays meet behind a projection centre")
        sub_reason[sel] = sub_sel_reason
        miss_after = after["miss"]
        after_pts = point
    else:
        after_pts, miss_after, (z1, z2, lam1, lam2) = _genov(
            g1, g2, before[sel], e1, e2, dist1[sel], dist2[sel], angles, curvature)
        result["iterations"] = 1

    # assemble
    lon_b, lat_b, _ = geodesy.ecef_to_geodetic(before[sel])
    basis = geodesy.enu_basis(lon_b, lat_b)
    d_enu = np.einsum("nji,nj->ni", basis, after_pts - before[sel])
    full = idx[sel]
    result["before"][idx] = before
    result["after"][full] = after_pts
    result["d_enu"][full] = d_enu
    result["miss_before"][idx] = miss_before
    result["miss_after"][full] = miss_after
    result["dist1"][idx] = dist1
    result["dist2"][idx] = dist2
    result["zenith1"][full] = z1
    result["zenith2"][full] = z2
    result["refr1"][full] = lam1
    result["refr2"][full] = lam2
    reason[idx] = sub_reason
    ok = reason == ""
    result["ok"] = ok
    for key in ("before", "after", "d_enu"):
        result[key][~ok] = np.nan
    return result


def _genov(g1, g2, before, e1, e2, dist1, dist2, angles, curvature):
    """Genov's linearization (§5) in the normal-case frame of the pair, rotated to ENU.

    The model frame: origin at the left centre, X along the horizontal projection of
    the base at the reference point (the ellipsoid point below the midpoint of the
    centres), Y = Up × X, Z down.  The image coordinates of §5 are those of the rays in
    a vertical photo of focal length f in that frame; B/P = H/f with H the mean height
    of the cameras above the point.  Angles: refraction + distortion − curvature.
    """
    mid = 0.5 * (g1.centre + g2.centre)
    lon0, lat0, _ = geodesy.ecef_to_geodetic(mid)
    basis = geodesy.enu_basis(lon0, lat0)
    up = basis[:, 2]
    base = g2.centre - g1.centre
    bx = base - (base @ up) * up
    ex = bx / np.linalg.norm(bx)
    ey = np.cross(up, ex)
    f = g1.f

    def model_xy(direction):
        depth = -(direction @ up)
        return f * (direction @ ex) / depth, f * (direction @ ey) / depth

    x1, y1 = model_xy(e1)
    x2, y2 = model_xy(e2)
    z1, z2, lam1, lam2, h = angles(before)
    tot1 = lam1 + dist1 - curvature(e1, g1, h)
    tot2 = lam2 + dist2 - curvature(e2, g2, h)
    l1x, l1y = components(tot1, x1, y1)
    l2x, l2y = components(tot2, x2, y2)
    height = 0.5 * (g1.photo.h_m + g2.photo.h_m) - h
    scale = height / (f * 1e-3)
    dx, dy, dz = genov_corrections(x1, y1, x2, y2, l1x, l1y, l2x, l2y, f, scale)
    after = before + dx[:, None] * ex + dy[:, None] * ey - dz[:, None] * up
    # the miss distance is not changed by the linearization: report the straight rays'
    miss = intersect_rays(g1.centre, e1, g2.centre, e2)["miss"]
    return after, miss, (z1, z2, lam1, lam2)

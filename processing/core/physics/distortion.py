"""Lens distortion models (method.md §3) and the distortion angle (seed eq. 17).

All image coordinates are in millimetres relative to the principal point, in the
image frame of method.md §1.  "Ideal" means the central-projection position,
"distorted" the position where the lens actually images the point (= the measured
position, once the principal point is subtracted).  Every model offers

- ``distort(x_mm, y_mm) -> (xd, yd)``: ideal -> distorted;
- ``distort_checked(x_mm, y_mm) -> (xd, yd, converged)``: the same with the flag
  (only the ``photogrammetric`` model needs an iteration in this direction);
- ``undistort(xd_mm, yd_mm) -> (x, y, converged)``: distorted -> ideal;
- ``radial_dr_mm(r_mm)``: the radial part only, Δr = distorted − ideal radius at the
  ideal radius r (positive outward), the quantity of calibration certificates;
- ``outside_table(r_mm)``: bool mask, True where a ``radial_table`` is extrapolated
  (always False for the analytic models).

Whichever direction is not a closed formula is solved by Newton's method with the
analytic Jacobian, on the not-yet-converged points only, until the step is below
``TOLERANCE`` (1e-10) of the normalized coordinate (|Δ|/f), at most ``MAX_ITER``
iterations.  Points that do not converge, or whose solution lies beyond the fold of
the mapping (Jacobian determinant <= 0, i.e. where the lens model is not
invertible), get ``converged = False``; nothing is raised.  ``distort`` puts NaN on
such points and issues a ``RuntimeWarning``; ``undistort`` and ``distort_checked``
return NaN coordinates there.

Spec errors raise :class:`DistortionSpecError` whose message starts with the JSON
path given as ``where``, e.g. ``cameras.RMK30.distortion.dr_um: 5 values, radius_mm
has 6``.
"""
import math
import warnings

import numpy as np

from ..formats.json_values import json_type, number_error

TOLERANCE = 1e-10
MAX_ITER = 50

MODELS = ("none", "radial_table", "brown", "photogrammetric", "metashape", "tsai",
          "brownconrady")
# keys that may accompany any model and are ignored
_FREE_KEYS = ("model", "comment", "note", "source")


class DistortionSpecError(ValueError):
    """A distortion specification is invalid; the message names its JSON path."""


def distortion_angle_rad(f_mm, r_mm, dr_mm):
    """Radial distortion as an angle at the projection centre (rad), method.md §3,
    seed eq. 17 as it must read: λ = f·Δr / (f² + r²), the first-order change of the
    nadir angle atan(r/f) when the radius changes by Δr.  All lengths in mm; the
    sign follows Δr (positive = outward = away from nadir)."""
    f = np.asarray(f_mm, dtype=float)
    r = np.asarray(r_mm, dtype=float)
    dr = np.asarray(dr_mm, dtype=float)
    return f * dr / (f * f + r * r)


# --------------------------------------------------------------------------- spec


def _number(value, path):
    error = number_error(value)
    if error:
        raise DistortionSpecError(f"{path}: {error}")
    return float(value)


def _number_list(spec, key, where):
    path = f"{where}.{key}"
    if key not in spec:
        raise DistortionSpecError(f"{path}: missing")
    values = spec[key]
    if isinstance(values, (str, bytes)) or not hasattr(values, "__len__"):
        raise DistortionSpecError(f"{path}: must be an array of numbers, not "
                                  f"{json_type(values)}")
    return np.array([_number(v, f"{path}[{i}]") for i, v in enumerate(values)],
                    dtype=float)


def _check_keys(spec, allowed, where, model):
    for key in spec:
        if key not in allowed and key not in _FREE_KEYS:
            raise DistortionSpecError(
                f"{where}.{key}: unknown key for model '{model}' "
                f"(expected {', '.join(allowed) or 'no coefficients'})")


def _coefficients(spec, names, where, model, optional=None):
    optional = optional or {}
    _check_keys(spec, tuple(names) + tuple(optional), where, model)
    out = {}
    for name, default in optional.items():
        out[name] = _number(spec.get(name, default), f"{where}.{name}")
    for name in names:
        if name not in spec:
            raise DistortionSpecError(
                f"{where}.{name}: missing (model '{model}' needs {', '.join(names)})")
        out[name] = _number(spec[name], f"{where}.{name}")
    return out


def make_distortion(spec, focal_length_mm, where="distortion"):
    """Build a distortion model from its camera-file spec (method.md §3).

    ``spec``: None or ``{"model": "none"}``;
    ``{"model": "radial_table", "radius_mm": [...], "dr_um": [...]}``;
    ``{"model": "brown", "k1", "k2", "k3", "p1", "p2"}`` (OpenCV, normalized by f);
    ``{"model": "photogrammetric", "K1", "K2", "K3", "P1", "P2"}`` (Australis, mm);
    ``{"model": "metashape", "k1"–"k4", "p1", "p2", "b1", "b2", "pixel_size_mm"}``
    (Agisoft Metashape, :class:`MetashapeDistortion`);
    ``{"model": "tsai", "k1", "k2", "k3", "p1", "p2"[, "fu_over_fv"]}`` (Ames Stereo
    Pipeline TSAI, :class:`TsaiDistortion`);
    ``{"model": "brownconrady", "xp", "yp", "k1", "k2", "k3", "p1", "p2", "phi",
    "unit_mm"[, "fu_over_fv"]}`` (Ames Stereo Pipeline BrownConrady,
    :class:`BrownConradyDistortion`).
    All coefficients of a model are required; unknown keys are errors (except
    ``comment``, ``note``, ``source``).  ``focal_length_mm``: the calibrated focal
    length (mm).  ``where``: JSON path used in error messages.
    """
    f = _number(focal_length_mm, f"{where}: focal length")
    if not f > 0:
        raise DistortionSpecError(f"{where}: focal length must be positive, got {f!r}")
    if spec is None:
        return NoDistortion(f)
    if not isinstance(spec, dict):
        raise DistortionSpecError(
            f"{where}: expected an object with a 'model', got {type(spec).__name__}")
    if "model" not in spec:
        raise DistortionSpecError(f"{where}.model: missing (one of {', '.join(MODELS)})")
    model = spec["model"]
    if model not in MODELS:
        raise DistortionSpecError(
            f"{where}.model: unknown model {model!r} (one of {', '.join(MODELS)})")
    if model == "none":
        _check_keys(spec, (), where, model)
        return NoDistortion(f)
    if model == "brown":
        c = _coefficients(spec, ("k1", "k2", "k3", "p1", "p2"), where, model)
        return BrownDistortion(f, **c)
    if model == "photogrammetric":
        c = _coefficients(spec, ("K1", "K2", "K3", "P1", "P2"), where, model)
        return PhotogrammetricDistortion(f, **c)
    if model in _PROGRAM_MODELS:
        cls, names, optional = _PROGRAM_MODELS[model]
        c = _coefficients(spec, names, where, model, optional)
        for key in ("pixel_size_mm", "unit_mm", "fu_over_fv"):
            if key in c and not c[key] > 0:
                raise DistortionSpecError(f"{where}.{key}: must be > 0, got {c[key]!r}")
        return cls(f, **c)
    # radial_table
    _check_keys(spec, ("radius_mm", "dr_um"), where, model)
    radius = _number_list(spec, "radius_mm", where)
    dr_um = _number_list(spec, "dr_um", where)
    if len(dr_um) != len(radius):
        raise DistortionSpecError(
            f"{where}.dr_um: {len(dr_um)} values, radius_mm has {len(radius)}")
    if len(radius) < 2:
        raise DistortionSpecError(
            f"{where}.radius_mm: at least 2 entries needed, got {len(radius)}")
    if radius[0] < 0:
        raise DistortionSpecError(
            f"{where}.radius_mm[0]: radii must not be negative, got {radius[0]!r}")
    for i in range(1, len(radius)):
        if not radius[i] > radius[i - 1]:
            raise DistortionSpecError(
                f"{where}.radius_mm[{i}]: radii must increase strictly "
                f"({radius[i]!r} after {radius[i - 1]!r})")
    if radius[0] == 0 and dr_um[0] != 0:
        raise DistortionSpecError(
            f"{where}.dr_um[0]: the distortion at radius 0 must be 0, got {dr_um[0]!r}")
    return RadialTableDistortion(f, radius, dr_um / 1000.0)


# ------------------------------------------------------------------------ models


def _xy(x, y):
    x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
    return x.astype(float, copy=True), y.astype(float, copy=True)


def _newton2(forward, tx, ty, x0, y0, tol, max_iter):
    """Solve forward(x, y) = (tx, ty) by Newton's method, vectorized.

    ``forward(x, y) -> (fx, fy, j11, j12, j21, j22)`` (values and Jacobian).
    Iterates only the active subset; a point converges when its step is below
    ``tol`` (same units as x) and the Jacobian determinant there is positive.
    Returns (x, y, converged); x, y are NaN where not converged.  Non-finite
    points never converge.
    """
    with np.errstate(all="ignore"):
        x, y, converged = _newton2_loop(forward, tx.ravel(), ty.ravel(),
                                        x0.ravel().copy(), y0.ravel().copy(),
                                        tol, max_iter)
    x = np.where(converged, x, np.nan)
    y = np.where(converged, y, np.nan)
    return x.reshape(x0.shape), y.reshape(x0.shape), converged.reshape(x0.shape)


def _newton2_loop(forward, tx, ty, x, y, tol, max_iter):
    converged = np.zeros(x.shape, dtype=bool)
    active = np.flatnonzero(np.isfinite(x) & np.isfinite(y)
                            & np.isfinite(tx) & np.isfinite(ty))
    for _ in range(max_iter):
        if active.size == 0:
            break
        xa, ya = x[active], y[active]
        fx, fy, j11, j12, j21, j22 = forward(xa, ya)
        rx, ry = fx - tx[active], fy - ty[active]
        det = j11 * j22 - j12 * j21
        good = np.isfinite(det) & (det > 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            dx = np.where(good, (j22 * rx - j12 * ry) / det, rx)
            dy = np.where(good, (j11 * ry - j21 * rx) / det, ry)
        xa, ya = xa - dx, ya - dy
        x[active], y[active] = xa, ya
        done = good & (np.maximum(np.abs(dx), np.abs(dy)) < tol)
        finite = np.isfinite(xa) & np.isfinite(ya)
        if done.any():
            # accept only where the mapping is orientation-preserving at the root
            _, _, k11, k12, k21, k22 = forward(xa[done], ya[done])
            ok = (k11 * k22 - k12 * k21) > 0
            idx = active[done]
            converged[idx[ok]] = True
        active = active[~done & finite]
    return x, y, converged


class _Model:
    name = ""

    def __init__(self, focal_length_mm):
        self.focal_length_mm = float(focal_length_mm)

    def outside_table(self, r_mm):
        """True where a table would be extrapolated; analytic models: all False."""
        return np.zeros(np.shape(r_mm), dtype=bool)

    def distort_checked(self, x_mm, y_mm):
        raise NotImplementedError

    def distort(self, x_mm, y_mm):
        """Ideal -> distorted image coordinates (mm, relative to the principal
        point).  Points the model cannot map (iterative models only) are NaN, with a
        RuntimeWarning; use ``distort_checked`` for the flag."""
        xd, yd, ok = self.distort_checked(x_mm, y_mm)
        if not np.all(ok):
            warnings.warn(f"{self.name} distortion: {np.size(ok) - np.count_nonzero(ok)}"
                          " point(s) did not converge; set to NaN", RuntimeWarning,
                          stacklevel=2)
            xd = np.where(ok, xd, np.nan)
            yd = np.where(ok, yd, np.nan)
        return xd, yd

    def __repr__(self):
        return f"<{type(self).__name__} f={self.focal_length_mm} mm>"


class NoDistortion(_Model):
    """No distortion: the identity."""
    name = "none"

    def distort_checked(self, x_mm, y_mm):
        x, y = _xy(x_mm, y_mm)
        return x, y, np.ones(x.shape, dtype=bool)

    def undistort(self, xd_mm, yd_mm):
        return self.distort_checked(xd_mm, yd_mm)

    def radial_dr_mm(self, r_mm):
        return np.zeros(np.shape(r_mm), dtype=float)


class _ForwardNormalized(_Model):
    """A model whose ideal -> distorted mapping is a closed formula on coordinates
    normalized by f, ``_forward_n(u, v) -> (ud, vd, Jacobian)``; ``undistort``
    inverts it by Newton's method to |Δu| < 1e-10 (= 1e-10 of f)."""

    def distort_checked(self, x_mm, y_mm):
        x, y = _xy(x_mm, y_mm)
        f = self.focal_length_mm
        ud, vd = self._forward_n(x / f, y / f)[:2]
        return ud * f, vd * f, np.isfinite(ud) & np.isfinite(vd)

    def undistort(self, xd_mm, yd_mm, max_iter=MAX_ITER):
        """Distorted -> ideal (mm), Newton to |Δ|/f < 1e-10; (x, y, converged)."""
        xd, yd = _xy(xd_mm, yd_mm)
        f = self.focal_length_mm
        ud, vd = xd / f, yd / f
        u, v, ok = _newton2(self._forward_n, ud, vd, ud, vd, TOLERANCE, max_iter)
        return u * f, v * f, ok


def _poison_fold(bad, j11, j12, j21, j22):
    """Beyond the radial fold the point is on a wrong branch: make the Jacobian's
    determinant negative there so that Newton's method reports non-convergence."""
    if np.any(bad):
        j11 = np.where(bad, -np.abs(j11) - 1.0, j11)
        j12 = np.where(bad, 0.0, j12)
        j21 = np.where(bad, 0.0, j21)
        j22 = np.where(bad, np.abs(j22) + 1.0, j22)
    return j11, j12, j21, j22


class BrownDistortion(_ForwardNormalized):
    """OpenCV's model (k1, k2, k3, p1, p2) on coordinates normalized by f, exactly
    as ``cv2.projectPoints``: with u = x/f, v = y/f, r² = u² + v²,

        u_d = u(1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 u v + p2 (r² + 2u²)
        v_d = v(1 + k1 r² + k2 r⁴ + k3 r⁶) + p1 (r² + 2v²) + 2 p2 u v

    and x_d = f·u_d (mm).  ``distort`` is this closed formula; ``undistort`` solves
    it by Newton's method to |Δu| < 1e-10 (unlike cv2.undistortPoints' default of a
    fixed 5-step fixed-point iteration).  A solution must have a positive radial
    factor and Jacobian determinant (the branch that contains the centre).
    OpenCV's image y axis points down; the formula is symmetric in that respect
    (a y flip changes only the sign of p1), so coefficients from an OpenCV
    calibration in pixels apply to y-down coordinates: flip y before use if needed.
    """
    name = "brown"

    def __init__(self, focal_length_mm, k1, k2, k3, p1, p2):
        super().__init__(focal_length_mm)
        self.k1, self.k2, self.k3, self.p1, self.p2 = (
            float(k1), float(k2), float(k3), float(p1), float(p2))

    def _forward_n(self, u, v):
        k1, k2, k3, p1, p2 = self.k1, self.k2, self.k3, self.p1, self.p2
        r2 = u * u + v * v
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dradial = 2 * k1 + r2 * (4 * k2 + 6 * k3 * r2)  # d(radial)/du = dradial * u
        ud = u * radial + 2 * p1 * u * v + p2 * (r2 + 2 * u * u)
        vd = v * radial + p1 * (r2 + 2 * v * v) + 2 * p2 * u * v
        j11 = radial + dradial * u * u + 2 * p1 * v + 6 * p2 * u
        j12 = dradial * u * v + 2 * p1 * u + 2 * p2 * v
        j21 = dradial * u * v + 2 * p1 * u + 2 * p2 * v
        j22 = radial + dradial * v * v + 6 * p1 * v + 2 * p2 * u
        j11, j12, j21, j22 = _poison_fold(radial <= 0, j11, j12, j21, j22)
        return ud, vd, j11, j12, j21, j22

    def radial_dr_mm(self, r_mm):
        """Δr = r_d − r at the ideal radius r (mm): r(k1 ρ² + k2 ρ⁴ + k3 ρ⁶), ρ = r/f."""
        r = np.asarray(r_mm, dtype=float)
        rho2 = (r / self.focal_length_mm) ** 2
        return r * rho2 * (self.k1 + rho2 * (self.k2 + rho2 * self.k3))


class _BackwardClosed(_Model):
    """A model whose distorted -> ideal mapping is a closed formula,
    ``_undistort_map(xd, yd) -> (x, y, Jacobian)`` (mm); ``distort`` inverts it by
    Newton's method to 1e-10 of f from the start ``_start(x, y)``."""

    def _start(self, x, y):
        return x, y

    def undistort(self, xd_mm, yd_mm):
        """Distorted -> ideal (mm), closed formula; (x, y, converged)."""
        xd, yd = _xy(xd_mm, yd_mm)
        x, y = self._undistort_map(xd, yd)[:2]
        return x, y, np.isfinite(x) & np.isfinite(y)

    def distort_checked(self, x_mm, y_mm, max_iter=MAX_ITER):
        """Ideal -> distorted (mm), Newton to |Δ|/f < 1e-10; (xd, yd, converged)."""
        x, y = _xy(x_mm, y_mm)
        return _newton2(self._undistort_map, x, y, *self._start(x, y),
                        TOLERANCE * self.focal_length_mm, max_iter)


class PhotogrammetricDistortion(_BackwardClosed):
    """Australis/Photometrix model (Fraser 1997), coordinates and r in mm.

    Convention (as in Australis): the terms are the *correction added to the
    measured (distorted) coordinate* to obtain the ideal one, evaluated at the
    measured coordinate.  With (x_d, y_d) distorted, r² = x_d² + y_d²:

        Δx = x_d(K1 r² + K2 r⁴ + K3 r⁶) + P1 (r² + 2x_d²) + 2 P2 x_d y_d
        Δy = y_d(K1 r² + K2 r⁴ + K3 r⁶) + 2 P1 x_d y_d + P2 (r² + 2y_d²)
        x = x_d + Δx,  y = y_d + Δy

    So ``undistort`` is this closed formula (always converged unless non-finite) and
    ``distort`` inverts it by Newton's method to |Δ|/f < 1e-10; the two are exact
    inverses to that tolerance.  Note P1 pairs with (r² + 2x²) here, the other way
    round from OpenCV's p1, and the radial distortion (distorted − ideal) is
    approximately −(K1 r³ + K2 r⁵ + K3 r⁷).  Australis' affinity terms b1, b2 are not
    supported.
    """
    name = "photogrammetric"

    def __init__(self, focal_length_mm, K1, K2, K3, P1, P2):
        super().__init__(focal_length_mm)
        self.K1, self.K2, self.K3, self.P1, self.P2 = (
            float(K1), float(K2), float(K3), float(P1), float(P2))

    def _correct(self, xd, yd):
        """(x, y, Jacobian) of the correction map distorted -> ideal (mm)."""
        K1, K2, K3, P1, P2 = self.K1, self.K2, self.K3, self.P1, self.P2
        r2 = xd * xd + yd * yd
        radial = r2 * (K1 + r2 * (K2 + r2 * K3))
        dradial = 2 * K1 + r2 * (4 * K2 + 6 * K3 * r2)
        x = xd + xd * radial + P1 * (r2 + 2 * xd * xd) + 2 * P2 * xd * yd
        y = yd + yd * radial + 2 * P1 * xd * yd + P2 * (r2 + 2 * yd * yd)
        j11 = 1 + radial + dradial * xd * xd + 6 * P1 * xd + 2 * P2 * yd
        j12 = dradial * xd * yd + 2 * P1 * yd + 2 * P2 * xd
        j21 = dradial * xd * yd + 2 * P1 * yd + 2 * P2 * xd
        j22 = 1 + radial + dradial * yd * yd + 2 * P1 * xd + 6 * P2 * yd
        j11, j12, j21, j22 = _poison_fold((1 + radial) <= 0, j11, j12, j21, j22)
        return x, y, j11, j12, j21, j22

    _undistort_map = _correct

    def radial_dr_mm(self, r_mm):
        """Δr = r_d − r at the ideal radius r (mm), from the radial terms alone
        (solved by Newton; NaN where the radial mapping cannot be inverted)."""
        r = np.asarray(r_mm, dtype=float)
        radial_only = PhotogrammetricDistortion(self.focal_length_mm, self.K1,
                                                self.K2, self.K3, 0.0, 0.0)
        rd, _, ok = radial_only.distort_checked(np.abs(r), np.zeros_like(r))
        return np.where(ok, rd - np.abs(r), np.nan) * np.where(r < 0, -1.0, 1.0)


class RadialTableDistortion(_Model):
    """Radial distortion tabulated against the ideal radius (calibration
    certificate): Δr(r) = distorted − ideal radius, positive outward.

    Interpolation is piecewise **linear** in r.  When the first radius is above 0,
    the point (0, 0) is implied (Δr(0) = 0 by symmetry) and r below the first
    radius interpolates toward it; this is not flagged.  Beyond the last radius the
    last segment is extrapolated linearly and ``outside_table(r)`` is True there:
    the caller must warn.  The mapping is purely radial: (x_d, y_d) = (x, y)·(r +
    Δr(r))/r.  ``undistort`` solves r + Δr(r) = r_d by Newton's method on the
    piecewise-linear function (exact once in the right segment), to |Δr|/f < 1e-10;
    points where 1 + dΔr/dr <= 0 (not invertible) are flagged not converged.  When
    1 + dΔr/dr > 0 on every segment (the mapping is one-to-one) that root is looked up
    directly in the inverse table through the distorted nodes r + Δr(r) instead.
    """
    name = "radial_table"

    def __init__(self, focal_length_mm, radius_mm, dr_mm):
        super().__init__(focal_length_mm)
        radius_mm = np.asarray(radius_mm, dtype=float)
        dr_mm = np.asarray(dr_mm, dtype=float)
        self.table_radius_mm = radius_mm.copy()
        self.table_dr_mm = dr_mm.copy()
        if radius_mm[0] > 0:
            radius_mm = np.concatenate([[0.0], radius_mm])
            dr_mm = np.concatenate([[0.0], dr_mm])
        self._r = radius_mm
        self._d = dr_mm
        self._slope = np.diff(dr_mm) / np.diff(radius_mm)
        self.max_radius_mm = float(radius_mm[-1])
        # where r + Δr(r) increases on every segment (every real lens) the inverse is
        # the piecewise-linear function through the distorted nodes: undistort looks
        # it up directly, the root Newton's method would converge to
        deriv = 1.0 + self._slope
        self._monotone = bool(np.all(deriv > 0))
        self._rd_nodes = radius_mm + dr_mm
        self._inv_deriv = 1.0 / deriv if self._monotone else None
        self._grid = self._segment_grid() if self._monotone else None

    def scale_grid(self):
        """The look-up :meth:`undistort` uses for finite r_d > 0 when the table is
        monotone, for compiled code to repeat: (1/cell (mm⁻¹), first segment per
        cell, the next distorted node per cell (mm), α, β per segment), the scale
        r/r_d = α_s + β_s/r_d in segment s = first[c] + (r_d ≥ next[c]), c =
        ⌊r_d/cell⌋ clipped to the cells; None when not monotone."""
        if self._grid is None:
            return None
        inv_cell, first, after, alpha, beta, _ = self._grid
        return float(inv_cell), first, after, alpha, beta

    def outside_table(self, r_mm):
        """True where r (ideal radius, mm) is beyond the last tabulated radius."""
        return np.abs(np.asarray(r_mm, dtype=float)) > self.max_radius_mm

    def _segment(self, r):
        i = np.searchsorted(self._r, r, side="right") - 1
        return np.clip(i, 0, len(self._slope) - 1)

    def _dr_and_slope(self, r):
        i = self._segment(r)
        slope = self._slope[i]
        return self._d[i] + slope * (r - self._r[i]), slope

    def radial_dr_mm(self, r_mm):
        """Δr (mm) at the ideal radius r (mm): linear interpolation, linear
        extrapolation beyond the table (see ``outside_table``)."""
        r = np.asarray(r_mm, dtype=float)
        a = np.abs(r)
        return self._dr_and_slope(a)[0] * np.where(r < 0, -1.0, 1.0)

    def distort_checked(self, x_mm, y_mm):
        x, y = _xy(x_mm, y_mm)
        r = np.hypot(x, y)
        dr = self._dr_and_slope(r)[0]
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = np.where(r > 0, (r + dr) / r, 1.0)
        xd, yd = x * scale, y * scale
        return xd, yd, np.isfinite(xd) & np.isfinite(yd)

    def undistort(self, xd_mm, yd_mm, max_iter=MAX_ITER):
        """Distorted -> ideal (mm); (x, y, converged)."""
        if self._grid is not None:
            xd = np.asarray(xd_mm, dtype=float)
            yd = np.asarray(yd_mm, dtype=float)
            if xd.shape == yd.shape and xd.ndim:
                rd = xd * xd                       # (np.hypot is not vectorized)
                rd += yd * yd
                np.sqrt(rd, out=rd)
                if rd.min() > 0 and rd.max() < np.inf:       # (False with NaN)
                    with np.errstate(all="ignore"):
                        scale = self._scale_grid(rd)
                    if scale.min() >= 0:                     # r >= 0: all converged
                        return xd * scale, yd * scale, np.ones(xd.shape, dtype=bool)
        xd, yd = _xy(xd_mm, yd_mm)
        rd = np.hypot(xd, yd).ravel()
        with np.errstate(all="ignore"):
            if self._monotone:
                r, converged = self._invert_r(rd)
            else:
                r, converged = self._solve_r(rd, max_iter)
        r = r.reshape(xd.shape)
        rd = rd.reshape(xd.shape)
        converged = converged.reshape(xd.shape) & (r >= 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = np.where(converged, np.where(rd > 0, r / rd, 1.0), np.nan)
        return xd * scale, yd * scale, converged

    def _segment_grid(self):
        """For the monotone inverse: r = α_s·r_d + β_s on segment s, so the scale
        r/r_d = α_s + β_s/r_d; and a uniform grid over r_d whose cells hold at most one
        interior distorted node, giving each cell's first segment and the node that
        may follow inside it (a look-up instead of a binary search)."""
        nodes = self._rd_nodes
        nseg = len(self._slope)
        alpha = self._inv_deriv
        beta = self._r[:-1] - nodes[:-1] * alpha
        interior = nodes[1:-1]                       # the nodes that switch segment
        if interior.size == 0:
            cell = 1.0
        else:
            gaps = np.diff(interior)
            cell = float(gaps.min()) if gaps.size else float(max(interior[0], 1.0))
            if not cell > 0:
                return None
        ncell = int(np.floor((interior[-1] if interior.size else 0.0) / cell)) + 2
        if not 0 < ncell <= 100000 or interior.size and interior[0] < 0:
            return None
        start = cell * np.arange(ncell)
        first = np.searchsorted(interior, start, side="right")     # segment at cell start
        after = np.append(interior, np.inf)[first]                 # next node (or none)
        return (1.0 / cell, first.astype(np.intp), after, alpha, beta, nseg)

    def _scale_grid(self, rd):
        """r/r_d of the monotone inverse on the grid, for 0 < r_d < inf."""
        inv_cell, first, after, alpha, beta, _ = self._grid
        c = (rd * inv_cell).astype(np.intp)
        seg = np.take(first, c, mode="clip")
        seg += rd >= np.take(after, c, mode="clip")
        scale = np.take(beta, seg)
        scale /= rd
        scale += np.take(alpha, seg)              # α + β / r_d
        return scale

    def _invert_r(self, rd):
        """Monotone table: r = r_i + (r_d − r_d,i)/(1 + slope_i) in the segment of the
        distorted nodes r_d,i = r_i + Δr_i holding r_d (the last segment extrapolated);
        exactly the root of r + Δr(r) = r_d, converged wherever r_d is finite."""
        i = np.searchsorted(self._rd_nodes, rd, side="right") - 1
        np.clip(i, 0, len(self._slope) - 1, out=i)
        r = self._r[i] + (rd - self._rd_nodes[i]) * self._inv_deriv[i]
        return r, np.isfinite(r)

    def _solve_r(self, rd, max_iter):
        r = rd.copy()
        converged = np.zeros(rd.shape, dtype=bool)
        tol = TOLERANCE * self.focal_length_mm
        active = np.flatnonzero(np.isfinite(rd))
        for _ in range(max_iter):
            if active.size == 0:
                break
            ra = r[active]
            dr, slope = self._dr_and_slope(ra)
            deriv = 1.0 + slope
            good = deriv > 0
            with np.errstate(divide="ignore", invalid="ignore"):
                step = np.where(good, (ra + dr - rd[active]) / deriv, np.nan)
            ra = ra - step
            r[active] = ra
            done = good & (np.abs(step) < tol)
            converged[active[done]] = True
            active = active[~done & np.isfinite(ra)]
        return r, converged


# ------------------------------------------------- models named for their programs
#
# Their coefficients are kept exactly as the program writes them, in the program's
# pixel frame: x right along the image rows, y DOWN the columns.  The plugin's image
# frame (method.md §1) has y up, so each model flips y on the way in and out: for
# (x, y) in mm relative to the principal point, the program sees (x, −y).


class MetashapeDistortion(_ForwardNormalized):
    """Agisoft Metashape's frame-camera model (Metashape Professional user manual,
    appendix "Camera models"), on the normalized camera coordinates of Metashape's
    frame (x right, y down): with a = x/f, b = −y/f, r² = a² + b²,

        a' = a(1 + k1 r² + k2 r⁴ + k3 r⁶ + k4 r⁸) + p1(r² + 2a²) + 2 p2 a b
        b' = b(1 + k1 r² + k2 r⁴ + k3 r⁶ + k4 r⁸) + p2(r² + 2b²) + 2 p1 a b
        u − (w/2 + cx) = a'(F + b1) + b' b2,   v − (h/2 + cy) = b' F   (pixels)

    with F = f / pixel_size_mm the focal length in pixels and b1, b2 (affinity and
    skew) in pixels, as Metashape writes them.  In mm, relative to the principal
    point, in the plugin's frame: x_d = f(a'(1 + b1/F) + b' b2/F), y_d = −f b'.
    ``distort`` is this closed formula; ``undistort`` solves it by Newton's method
    to 1e-10 of f (points beyond the radial fold do not converge).
    """
    name = "metashape"

    def __init__(self, focal_length_mm, k1, k2, k3, k4, p1, p2, b1, b2, pixel_size_mm):
        super().__init__(focal_length_mm)
        self.k1, self.k2, self.k3, self.k4 = float(k1), float(k2), float(k3), float(k4)
        self.p1, self.p2, self.b1, self.b2 = float(p1), float(p2), float(b1), float(b2)
        self.pixel_size_mm = float(pixel_size_mm)
        f_px = self.focal_length_mm / self.pixel_size_mm
        self._beta1, self._beta2 = self.b1 / f_px, self.b2 / f_px

    def _forward_n(self, u, v):
        k1, k2, k3, k4, p1, p2 = self.k1, self.k2, self.k3, self.k4, self.p1, self.p2
        a, b = u, -v                                   # Metashape's frame: y down
        r2 = a * a + b * b
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * (k3 + r2 * k4)))
        dradial = 2 * k1 + r2 * (4 * k2 + r2 * (6 * k3 + 8 * k4 * r2))
        xs = a * radial + p1 * (r2 + 2 * a * a) + 2 * p2 * a * b
        ys = b * radial + p2 * (r2 + 2 * b * b) + 2 * p1 * a * b
        xa = radial + dradial * a * a + 6 * p1 * a + 2 * p2 * b     # ∂x'/∂a
        xb = dradial * a * b + 2 * p1 * b + 2 * p2 * a              # ∂x'/∂b
        ya = dradial * a * b + 2 * p2 * a + 2 * p1 * b              # ∂y'/∂a
        yb = radial + dradial * b * b + 6 * p2 * b + 2 * p1 * a     # ∂y'/∂b
        s1, s2 = 1.0 + self._beta1, self._beta2
        ud = xs * s1 + ys * s2
        vd = -ys
        # chain rule through a = u, b = −v and the affinity
        j11, j12 = s1 * xa + s2 * ya, -(s1 * xb + s2 * yb)
        j21, j22 = -ya, yb
        j11, j12, j21, j22 = _poison_fold(radial <= 0, j11, j12, j21, j22)
        return ud, vd, j11, j12, j21, j22

    def radial_dr_mm(self, r_mm):
        """Δr (mm) at the ideal radius r: r(k1ρ² + k2ρ⁴ + k3ρ⁶ + k4ρ⁸), ρ = r/f
        (the radial terms alone; the affinity b1, b2 is not radial)."""
        r = np.asarray(r_mm, dtype=float)
        rho2 = (r / self.focal_length_mm) ** 2
        return r * rho2 * (self.k1 + rho2 * (self.k2 + rho2 * (self.k3 + rho2 * self.k4)))


class TsaiDistortion(_ForwardNormalized):
    """Ames Stereo Pipeline's ``TSAI`` lens distortion (Vision Workbench
    ``TsaiLensDistortion``, the OpenCV radial-tangential model): on the normalized
    coordinates of ASP's camera frame (x right, y down), x = (u − cu)/fu,
    y = (v − cv)/fv, r² = x² + y²,

        x_d = x(1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 x y + p2(r² + 2x²)
        y_d = y(1 + k1 r² + k2 r⁴ + k3 r⁶) + p1(r² + 2y²) + 2 p2 x y

    and u_d = cu + fu·x_d, v_d = cv + fv·y_d.  The camera file's focal length is
    fv (in mm); ``fu_over_fv`` = fu/fv scales x on the way out (1 for square
    pixels).  ``undistort`` is Newton's method to 1e-10 of f.
    """
    name = "tsai"

    def __init__(self, focal_length_mm, k1, k2, k3, p1, p2, fu_over_fv=1.0):
        super().__init__(focal_length_mm)
        self.k1, self.k2, self.k3 = float(k1), float(k2), float(k3)
        self.p1, self.p2 = float(p1), float(p2)
        self.fu_over_fv = float(fu_over_fv)

    def _forward_n(self, u, v):
        k1, k2, k3, p1, p2 = self.k1, self.k2, self.k3, self.p1, self.p2
        alpha = self.fu_over_fv
        x, y = u, -v                  # (u − cu)/fu = X/Z: the same ray as u = x/fv
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dradial = 2 * k1 + r2 * (4 * k2 + 6 * k3 * r2)
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        xx = radial + dradial * x * x + 2 * p1 * y + 6 * p2 * x
        xy = dradial * x * y + 2 * p1 * x + 2 * p2 * y
        yx = dradial * x * y + 2 * p1 * x + 2 * p2 * y
        yy = radial + dradial * y * y + 6 * p1 * y + 2 * p2 * x
        # out: (alpha·x_d, −y_d); in: x = u, y = −v
        j11, j12, j21, j22 = alpha * xx, -alpha * xy, -yx, yy
        j11, j12, j21, j22 = _poison_fold(radial <= 0, j11, j12, j21, j22)
        return alpha * xd, -yd, j11, j12, j21, j22

    def radial_dr_mm(self, r_mm):
        """Δr (mm) at the ideal radius r: r(k1ρ² + k2ρ⁴ + k3ρ⁶), ρ = r/f (radial
        terms, square pixels)."""
        r = np.asarray(r_mm, dtype=float)
        rho2 = (r / self.focal_length_mm) ** 2
        return r * rho2 * (self.k1 + rho2 * (self.k2 + rho2 * self.k3))


class BrownConradyDistortion(_BackwardClosed):
    """Ames Stereo Pipeline's ``BrownConrady`` model (Vision Workbench
    ``BrownConradyDistortion::undistorted_coordinates``): in ASP's physical units
    (``unit_mm`` mm each), relative to the principal point (cu, cv), ASP's frame
    (x right, y down), from the DISTORTED point (x_d, y_d):

        x = x_d − xp,  y = y_d − yp,  r² = x² + y²
        x_u = x(1 + K1 r² + K2 r⁴ + K3 r⁶) − (P1 r² + P2 r⁴) sin φ
        y_u = y(1 + K1 r² + K2 r⁴ + K3 r⁶) + (P1 r² + P2 r⁴) cos φ

    (xp, yp are not added back: the undistorted point is relative to (cu, cv)).  The
    ideal point of the pinhole is (fu·X/Z, fv·Y/Z); the camera file's f is fv, so
    x_u = fu_over_fv · x_ideal.  ``undistort`` is this closed formula; ``distort``
    inverts it by Newton's method to 1e-10 of f.
    """
    name = "brownconrady"

    def __init__(self, focal_length_mm, xp, yp, k1, k2, k3, p1, p2, phi, unit_mm,
                 fu_over_fv=1.0):
        super().__init__(focal_length_mm)
        self.xp, self.yp = float(xp), float(yp)
        self.k1, self.k2, self.k3 = float(k1), float(k2), float(k3)
        self.p1, self.p2, self.phi = float(p1), float(p2), float(phi)
        self.unit_mm = float(unit_mm)
        self.fu_over_fv = float(fu_over_fv)

    def _undistort_map(self, xd_mm, yd_mm):
        """(x, y) ideal (mm, plugin frame) and the Jacobian ∂(x, y)/∂(x_d, y_d)."""
        s, alpha = self.unit_mm, self.fu_over_fv
        k1, k2, k3, p1, p2 = self.k1, self.k2, self.k3, self.p1, self.p2
        sp, cp = math.sin(self.phi), math.cos(self.phi)
        dx = xd_mm / s - self.xp
        dy = -yd_mm / s - self.yp
        r2 = dx * dx + dy * dy
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dradial = 2 * k1 + r2 * (4 * k2 + 6 * k3 * r2)
        tang = r2 * (p1 + p2 * r2)
        dtang = 2 * p1 + 4 * p2 * r2                # ∂tang/∂dx = dtang·dx
        xu = dx * radial - tang * sp
        yu = dy * radial + tang * cp
        axx = radial + dradial * dx * dx - dtang * dx * sp
        axy = dradial * dx * dy - dtang * dy * sp
        ayx = dradial * dx * dy + dtang * dx * cp
        ayy = radial + dradial * dy * dy + dtang * dy * cp
        # x = s·xu/alpha, y = −s·yu; dx = xd/s − xp, dy = −yd/s − yp
        j11, j12 = axx / alpha, -axy / alpha
        j21, j22 = -ayx, ayy
        j11, j12, j21, j22 = _poison_fold(radial <= 0, j11, j12, j21, j22)
        return s * xu / alpha, -s * yu, j11, j12, j21, j22

    def _start(self, x, y):
        return x * self.fu_over_fv + self.xp * self.unit_mm, y - self.yp * self.unit_mm

    def radial_dr_mm(self, r_mm):
        """Δr = r_d − r at the ideal radius r (mm) from the radial terms alone
        (Newton; NaN where the radial mapping cannot be inverted)."""
        r = np.asarray(r_mm, dtype=float)
        radial_only = BrownConradyDistortion(self.focal_length_mm, 0.0, 0.0, self.k1,
                                             self.k2, self.k3, 0.0, 0.0, 0.0, self.unit_mm)
        rd, _, ok = radial_only.distort_checked(np.abs(r), np.zeros_like(r))
        return np.where(ok, rd - np.abs(r), np.nan) * np.where(r < 0, -1.0, 1.0)


#: model name -> (class, required coefficient names, optional ones with defaults)
_PROGRAM_MODELS = {
    "metashape": (MetashapeDistortion,
                  ("k1", "k2", "k3", "k4", "p1", "p2", "b1", "b2", "pixel_size_mm"), None),
    "tsai": (TsaiDistortion, ("k1", "k2", "k3", "p1", "p2"), {"fu_over_fv": 1.0}),
    "brownconrady": (BrownConradyDistortion,
                     ("xp", "yp", "k1", "k2", "k3", "p1", "p2", "phi", "unit_mm"),
                     {"fu_over_fv": 1.0}),
}

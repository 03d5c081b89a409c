"""Space intersection of two rays (method.md §4).

Frames: any Cartesian frame in metres (the model frame of the standard points, or
ECEF for real pairs); the caller keeps both rays in the same frame.  All functions
broadcast over leading axes; vectors are the last axis (length 3).
"""
import numpy as np


def seed_intersection(ray1, ray2, base):
    """Genov's eqs. 4–6: N = (Bz·X2' − Bx·Z2') / (Z1'·X2' − X1'·Z2'), point = N·ray1.

    ``ray1``, ``ray2``: object vectors X' = R·v of the left and right photo (any length
    unit; the result takes the unit of ``base``); ``base``: B = right − left centre.
    The point is relative to the left projection centre.  Only the X–Z plane enters
    N, as in the paper: the y-parallax is ignored.
    """
    ray1, ray2, base = (np.asarray(a, float) for a in (ray1, ray2, base))
    x1, z1 = ray1[..., 0], ray1[..., 2]
    x2, z2 = ray2[..., 0], ray2[..., 2]
    n = (base[..., 2] * x2 - base[..., 0] * z2) / (z1 * x2 - x1 * z2)
    return n[..., None] * ray1


def intersect_rays(c1, d1, c2, d2):
    """Least-squares intersection of two rays: midpoint of their common perpendicular.

    ``c1``, ``c2``: ray origins (projection centres), ``d1``, ``d2``: directions (need
    not be unit), all in one Cartesian frame (m).  Returns a dict of arrays:

    - ``point`` (..., 3): the midpoint, m;
    - ``miss`` (...): length of the common perpendicular (m), the intersection
      residual (object-space y-parallax);
    - ``t1``, ``t2``: ray parameters in units of |d| (negative: behind the camera);
    - ``sin_angle``: sine of the angle between the rays (≈ 0: nearly parallel, the
      intersection is ill-conditioned).
    Work is done relative to ``c1`` so that ECEF magnitudes do not cost precision.
    """
    c1, d1, c2, d2 = (np.asarray(a, float) for a in (c1, d1, c2, d2))
    w = c1 - c2
    a = np.einsum("...i,...i", d1, d1)
    b = np.einsum("...i,...i", d1, d2)
    c = np.einsum("...i,...i", d2, d2)
    d = np.einsum("...i,...i", d1, w)
    e = np.einsum("...i,...i", d2, w)
    den = a * c - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (b * e - c * d) / den
        t2 = (a * e - b * d) / den
        sin_angle = np.sqrt(np.maximum(den, 0.0) / (a * c))
    p1 = t1[..., None] * d1            # relative to c1
    p2 = (c2 - c1) + t2[..., None] * d2
    point = c1 + 0.5 * (p1 + p2)
    miss = np.linalg.norm(p1 - p2, axis=-1)
    return {"point": point, "miss": miss, "t1": t1, "t2": t2, "sin_angle": sin_angle}

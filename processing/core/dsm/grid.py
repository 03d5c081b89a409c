"""A raster's grid: cell index ↔ CRS coordinates ↔ WGS84 ECEF (method.md §1, §9).

Cell indices are fractional (column ``i``, row ``j``) with the centre of cell
(col, row) at integer (i, j) = (col, row): pixel-is-area, GDAL's geotransform gives
the corner of cell (0, 0) at (gt[0], gt[3]), so the centre of (i, j) is
x = gt0 + (i + ½)·gt1 + (j + ½)·gt2, y = gt3 + (i + ½)·gt4 + (j + ½)·gt5.

Heights are the raster's values (m).  Ellipsoidal height = value + N (the geoid
undulation, as in correctpoints); for a 3D CRS the height is transformed by PROJ
too.  Any CRS GDAL/PROJ knows, projected or geographic (geodesy.CrsTransform).
Picklable and thread-safe (the transform is rebuilt from the CRS text in each
process and thread).

Fast path (:class:`_Interp2`): when the CRS is horizontal only (its heights pass
through PROJ unchanged), the map cell index (i, j) → (lon, lat) is smooth (a map
projection over a few km): it is computed by PROJ at nodes every NODE_CELLS cells
and interpolated (bicubic Lagrange), and so is its inverse on a regular lon/lat
grid over the extent.  Both are checked against PROJ at the centre of every box of
nodes (where the interpolation errs most) and used only when they agree within
TOLERANCE_M; points outside their nodes go through PROJ.
"""
import threading

import numpy as np

from . import kernels
from ..geometry import geodesy

__all__ = ["RasterGrid"]


class RasterGrid:
    """The grid of a raster: ``geotransform`` (GDAL's six numbers), ``width``,
    ``height`` (cells), ``crs`` (any text osr accepts: WKT, EPSG:n) and the geoid
    undulation N (m) that makes its heights ellipsoidal."""

    def __init__(self, geotransform, width, height, crs, geoid_undulation_m=0.0):
        self.geotransform = tuple(float(v) for v in geotransform)
        self.width = int(width)
        self.height = int(height)
        self.crs = str(crs)
        self.geoid_undulation_m = float(geoid_undulation_m)
        g = self.geotransform
        det = g[1] * g[5] - g[2] * g[4]
        if not det or not np.isfinite(det):
            raise ValueError("the raster's geotransform cannot be inverted")
        self._inv = (g[5] / det, -g[2] / det, -g[4] / det, g[1] / det)
        self._local = threading.local()
        self._fast = None                 # (forward, inverse) _Interp2, False: none
        self.transform                    # fail early on an unknown CRS

    def __getstate__(self):
        state = dict(self.__dict__)
        del state["_local"]               # osr objects do not pickle
        state["_fast"] = None             # rebuilt where used
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._local = threading.local()

    @property
    def transform(self):
        """The CRS transform of the calling thread (an OGR coordinate transformation
        must not be shared between threads)."""
        tr = getattr(self._local, "transform", None)
        if tr is None:
            tr = self._local.transform = geodesy.CrsTransform(self.crs)
        return tr

    @property
    def is_geographic(self):
        return self.transform.is_geographic

    def xy(self, i, j):
        """CRS coordinates of the fractional cell index (i, j)."""
        g = self.geotransform
        u = np.asarray(i, float) + 0.5
        v = np.asarray(j, float) + 0.5
        return g[0] + u * g[1] + v * g[2], g[3] + u * g[4] + v * g[5]

    def ij(self, x, y):
        """Fractional cell index (i, j) of CRS coordinates (x, y)."""
        g = self.geotransform
        a, b, c, d = self._inv
        dx = np.asarray(x, float) - g[0]
        dy = np.asarray(y, float) - g[3]
        return a * dx + b * dy - 0.5, c * dx + d * dy - 0.5

    def to_ecef(self, i, j, h):
        """WGS84 ECEF (N, 3) (m) of cells (i, j) at raster heights ``h`` (m)."""
        i, j, h = np.broadcast_arrays(*(np.asarray(a, float) for a in (i, j, h)))
        fast = self._fast_maps()
        if fast:
            (lon, lat), ok = fast[0](i.ravel(), j.ravel())
            lon, lat = lon.reshape(i.shape), lat.reshape(i.shape)
            h3 = h.copy()
            if not ok.all():
                bad = ~ok.reshape(i.shape)
                x, y = self.xy(i[bad], j[bad])
                lon[bad], lat[bad], h3[bad] = self.transform.to_geodetic(x, y, h[bad])
        else:
            x, y = self.xy(i, j)
            lon, lat, h3 = self.transform.to_geodetic(x, y, h)
        return geodesy.geodetic_to_ecef(lon, lat, h3 + self.geoid_undulation_m)

    def from_ecef(self, ecef):
        """(i, j, h) of ECEF points (N, 3): fractional cell index and raster height."""
        lon, lat, h = geodesy.ecef_to_geodetic(np.asarray(ecef, float).reshape(-1, 3))
        fast = self._fast_maps()
        if fast:
            (i, j), ok = fast[1](lon, lat)
            z = h.copy()
            if not ok.all():
                bad = ~ok
                x, y, z[bad] = self.transform.from_geodetic(lon[bad], lat[bad], h[bad])
                i[bad], j[bad] = self.ij(x, y)
        else:
            x, y, z = self.transform.from_geodetic(lon, lat, h)
            i, j = self.ij(x, y)
        return i, j, z - self.geoid_undulation_m

    def prepare(self):
        """Build the fast maps now (else at first use; thread-safe): run.py does it
        in a thread while the height pass reads the input."""
        self._fast_maps()

    def _fast_maps(self):
        fast = self._fast
        if fast is None:
            with _BUILD_LOCK:
                if self._fast is None:
                    self._fast = _build_fast(self)
                fast = self._fast
        return fast

    def enu_per_cell(self, i, j):
        """ENU metres of a unit step of the cell index at cells (i, j) (arrays (N,))
        on the ellipsoid (raster height −N): (N, 2, 2) [[∂E/∂i, ∂E/∂j], [∂N/∂i,
        ∂N/∂j]] by central differences (±½ cell) of :meth:`to_ecef` projected on the
        ENU axes at the cell, and the radii of curvature (N,) in the prime vertical
        and the meridian (m): a step at ellipsoidal height h is (1 + h/radius) times
        longer, east and north."""
        i, j = (np.asarray(a, float).ravel() for a in (i, j))
        n = i.size
        offsets = np.array([(0.0, 0.0), (0.5, 0.0), (-0.5, 0.0), (0.0, 0.5), (0.0, -0.5)])
        p = self.to_ecef((i[None] + offsets[:, :1]).ravel(), (j[None] + offsets[:, 1:]).ravel(),
                         np.full(5 * n, -self.geoid_undulation_m)).reshape(5, n, 3)
        steps = p[1:]
        lon, lat, _ = geodesy.ecef_to_geodetic(p[0])
        basis = geodesy.enu_basis(lon, lat)                      # (N, 3, 3) columns E, N, U
        d_i = np.einsum("nkc,nk->nc", basis, steps[0] - steps[1])[:, :2]
        d_j = np.einsum("nkc,nk->nc", basis, steps[2] - steps[3])[:, :2]
        s2 = np.sin(np.radians(lat)) ** 2
        w = np.sqrt(1.0 - geodesy.WGS84_E2 * s2)
        radii = (geodesy.WGS84_A / w, geodesy.WGS84_A * (1.0 - geodesy.WGS84_E2) / w ** 3)
        return np.stack([d_i, d_j], axis=-1), radii

    def metres_per_cell_proj(self):
        """:meth:`metres_per_cell` through PROJ (no fast path)."""
        ci, cj = 0.5 * (self.width - 1), 0.5 * (self.height - 1)
        x, y = self.xy(np.array([ci, ci + 1.0, ci]), np.array([cj, cj, cj + 1.0]))
        lon, lat, h = self.transform.to_geodetic(x, y, np.zeros(3))
        p = geodesy.geodetic_to_ecef(lon, lat, h)
        return float(np.linalg.norm(p[1] - p[0])), float(np.linalg.norm(p[2] - p[0]))

    def metres_per_cell(self):
        """(along i, along j) ground length (m) of one cell step at the grid's centre."""
        ci, cj = 0.5 * (self.width - 1), 0.5 * (self.height - 1)
        p = self.to_ecef(np.array([ci, ci + 1.0, ci]), np.array([cj, cj, cj + 1.0]),
                         np.zeros(3))
        return float(np.linalg.norm(p[1] - p[0])), float(np.linalg.norm(p[2] - p[0]))


#: the fast path's nodes are this many cells apart
NODE_CELLS = 32
#: ... and it is used when it agrees with PROJ to this (m) at every box centre
TOLERANCE_M = 1e-6
_BUILD_LOCK = threading.Lock()


def _lagrange4(t):
    """Cubic Lagrange weights (4, N) on nodes 0..3 at t (N,)."""
    return np.stack([-(t - 1) * (t - 2) * (t - 3) / 6, t * (t - 2) * (t - 3) / 2,
                     -t * (t - 1) * (t - 3) / 2, t * (t - 1) * (t - 2) / 6])


class _Interp2:
    """Bicubic Lagrange interpolation of fields (nf, n_v, n_u) given on the regular
    nodes u = u0 + a·du (a < n_u), v = v0 + b·dv (b < n_v)."""

    def __init__(self, u0, du, v0, dv, values):
        self.u0, self.du, self.v0, self.dv = u0, du, v0, dv
        self.values = values.reshape(values.shape[0], -1)
        self.nv, self.nu = values.shape[1:]

    def __call__(self, u, v):
        """(values (nf, N), ok (N,)): ok False (values meaningless) outside the nodes."""
        if kernels.enabled():                   # the same, compiled
            u = np.ascontiguousarray(np.ravel(u), float)
            v = np.ascontiguousarray(np.ravel(v), float)
            out = np.empty((self.values.shape[0], u.size))
            ok = np.empty(u.size, bool)
            kernels.interp2(self.values, float(self.u0), float(self.du), float(self.v0),
                            float(self.dv), int(self.nu), int(self.nv), u, v, out, ok)
            return out, ok
        tu = (np.asarray(u, float) - self.u0) / self.du
        tv = (np.asarray(v, float) - self.v0) / self.dv
        ok = (tu >= 0) & (tu <= self.nu - 1) & (tv >= 0) & (tv <= self.nv - 1)
        tu = np.where(ok, tu, 0.0)
        tv = np.where(ok, tv, 0.0)
        a0 = np.clip(np.floor(tu).astype(np.intp) - 1, 0, self.nu - 4)
        b0 = np.clip(np.floor(tv).astype(np.intp) - 1, 0, self.nv - 4)
        wu, wv = _lagrange4(tu - a0), _lagrange4(tv - b0)
        out = np.zeros((self.values.shape[0], tu.size))
        base = b0 * self.nu + a0
        for r in range(4):
            row = np.zeros_like(out)
            for c in range(4):
                row += np.take(self.values, base + (r * self.nu + c), axis=1) * wu[c]
            out += row * wv[r]
        return out, ok


def _build_fast(grid):
    """The fast maps (forward (i, j) → (lon, lat), inverse (lon, lat) → (i, j)) of a
    grid when its CRS is horizontal only and both pass their check; else False."""
    tr = grid.transform
    n_i = max(4, int(np.ceil((grid.width + 3) / NODE_CELLS)) + 1)
    n_j = max(4, int(np.ceil((grid.height + 3) / NODE_CELLS)) + 1)
    di = (grid.width + 3.0) / (n_i - 1)
    dj = (grid.height + 3.0) / (n_j - 1)
    i0, j0 = -2.0, -2.0                   # nodes over [-2, width + 1] × [-2, height + 1]
    jj, ii = np.meshgrid(j0 + dj * np.arange(n_j), i0 + di * np.arange(n_i), indexing="ij")
    x, y = grid.xy(ii, jj)
    with np.errstate(all="ignore"):
        lon, lat, z0 = tr.to_geodetic(x, y, np.zeros_like(x))
        _, _, z1 = tr.to_geodetic(x, y, np.full_like(x, 1000.0))
        if not (np.all(np.isfinite(lon)) and np.all(np.isfinite(lat))
                and np.array_equal(z0, np.zeros_like(x)) and np.array_equal(z1, np.full_like(x, 1000.0))):
            return False
        if float(np.ptp(lon)) > 90.0 or float(np.max(np.abs(lat))) > 85.0:
            return False                  # antimeridian, poles: PROJ only
        fwd = _Interp2(i0, di, j0, dj, np.stack([lon, lat]))
        # the check of the forward map at the box centres
        ci, cj = np.meshgrid(i0 + di * (np.arange(n_i - 1) + 0.5),
                             j0 + dj * (np.arange(n_j - 1) + 0.5))
        ci, cj = ci.ravel(), cj.ravel()
        cx, cy = grid.xy(ci, cj)
        elon, elat, _ = tr.to_geodetic(cx, cy, np.zeros_like(cx))
        (alon, alat), _ = fwd(ci, cj)
        m_deg = 111320.0
        err = np.hypot((alon - elon) * m_deg * np.cos(np.radians(elat)), (alat - elat) * m_deg)
        if not np.all(err <= TOLERANCE_M):
            return False
        # the inverse on a lon/lat grid over the same extent
        lo_l, hi_l = float(lon.min()), float(lon.max())
        lo_b, hi_b = float(lat.min()), float(lat.max())
        dl = (hi_l - lo_l) / (n_i - 1)
        db = (hi_b - lo_b) / (n_j - 1)
        bb, ll = np.meshgrid(lo_b + db * np.arange(n_j), lo_l + dl * np.arange(n_i),
                             indexing="ij")
        gx, gy, _ = tr.from_geodetic(ll, bb, np.zeros_like(ll))
        gi, gj = grid.ij(gx, gy)
        if not (np.all(np.isfinite(gi)) and np.all(np.isfinite(gj))):
            return False
        inv = _Interp2(lo_l, dl, lo_b, db, np.stack([gi, gj]))
        cb, cl = np.meshgrid(lo_b + db * (np.arange(n_j - 1) + 0.5),
                             lo_l + dl * (np.arange(n_i - 1) + 0.5), indexing="ij")
        cl, cb = cl.ravel(), cb.ravel()
        ex, ey, _ = tr.from_geodetic(cl, cb, np.zeros_like(cl))
        ei, ej = grid.ij(ex, ey)
        (ai, aj), _ = inv(cl, cb)
        mpc = max(grid.metres_per_cell_proj())
        err = np.maximum(np.abs(ai - ei), np.abs(aj - ej)) * mpc
        if not np.all(err <= TOLERANCE_M):
            return False
    return fwd, inv

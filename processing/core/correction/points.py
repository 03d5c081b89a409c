"""The points of a layer, corrected chunk by chunk: the QGIS-free middle of correctpoints.

The algorithm (algorithms/correct_points.py) reads a chunk of a point layer into
arrays (:class:`PointChunk`: coordinates in the layer CRS, photo ids, numeric
columns), :class:`PointCorrector` turns them into the corrected coordinates and the
added columns (:class:`ChunkResult`) through the block API (correction/block.py),
one pair at a time, and keeps the run's statistics and warnings; the algorithm
writes.  Frames: the layer CRS (through geodesy.CrsTransform) in and out, WGS84 ECEF
inside; heights: layer height + N = ellipsoidal (N = ``Options.geoid_undulation_m``).
"""
import dataclasses
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from ..constants import RHO_ARCSEC
from ..geometry import geodesy
from ..physics import refraction
from ..reporting import reasons as reasons_text
from ..reporting.stats import CorrectionStats
from . import genov
from .block import correct_block
from .pair import Pair

#: the columns correctpoints adds (units in the names; d_* in m in ENU)
ADDED_FIELDS = ("d_east", "d_north", "d_up", "refr1_arcsec", "refr2_arcsec",
                "dist1_arcsec", "dist2_arcsec", "zenith1_deg", "zenith2_deg",
                "miss_before_m", "miss_after_m")
#: added column <- (BlockResult field, factor)
_FROM_BLOCK = {"d_east": ("d_east", 1.0), "d_north": ("d_north", 1.0), "d_up": ("d_up", 1.0),
               "refr1_arcsec": ("refr1", RHO_ARCSEC), "refr2_arcsec": ("refr2", RHO_ARCSEC),
               "dist1_arcsec": ("dist1", RHO_ARCSEC), "dist2_arcsec": ("dist2", RHO_ARCSEC),
               "zenith1_deg": ("zenith1", 180.0 / np.pi),
               "zenith2_deg": ("zenith2", 180.0 / np.pi),
               "miss_before_m": ("miss_before", 1.0), "miss_after_m": ("miss_after", 1.0)}
#: points of each pair corrected twice more, once with refraction alone and once with
#: the lens distortion alone, for the report's exact split of d_up by cause
SPLIT_POINTS_PER_PAIR = 2000
#: the numeric columns a chunk may carry
COLUMNS = ("x1", "y1", "x2", "y2", "z", "check_x", "check_y", "check_z")


@dataclass
class PointJob:
    """What is fixed for a run: the camera set (cameras.CameraSet), the Options, the
    layer CRS (geodesy.CrsTransform), an optional DEM (dem.DemSampler, heights as
    stored + N), the input ``mode`` ("image": image coordinates re-intersected;
    "point": 3D points back-projected), the pair of every point when the layer names
    none (``default_pair``), whether check points are given, and the run's
    plausibility checks (``screen``: correction.plausibility.Screen, or None)."""
    cameras: object
    options: object
    transform: object
    mode: str
    sampler: object = None
    default_pair: Optional[tuple] = None
    check: bool = False
    screen: object = None


@dataclass
class PointChunk:
    """A chunk of input points as arrays (N,): ``x``, ``y``, ``z`` in the layer CRS
    (NaN: none; z from the geometry), ``left``, ``right`` photo ids (object arrays,
    None: NULL; ignored with a default pair), ``columns`` (a dict of COLUMNS -> float
    arrays, NaN for NULL or absent), ``reason`` (object array: '' or why the point
    cannot be used, e.g. a null geometry)."""
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    left: np.ndarray
    right: np.ndarray
    columns: dict
    reason: np.ndarray

    @property
    def size(self):
        return self.x.size


@dataclass
class ChunkResult:
    """The corrected chunk: ``ok`` (N,) bool, ``reason`` (object, '' where ok), the
    corrected coordinates ``x``, ``y``, ``z`` in the layer CRS and height system, and
    ``added`` (N, len(ADDED_FIELDS)) (NaN where rejected)."""
    ok: np.ndarray
    reason: np.ndarray
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    added: np.ndarray


@dataclass
class PointCorrector:
    """Corrects chunks (:meth:`correct`) and accumulates the run: ``stats``
    (reporting.stats.CorrectionStats), ``warnings`` (new ones also go to ``warn``),
    ``standard_points`` (Genov's table of each pair's normal-case geometry),
    ``split`` (d_up (m) of up to SPLIT_POINTS_PER_PAIR points of each pair corrected
    with both, with refraction alone and with the lens distortion alone: lists of
    arrays under "both", "refraction", "distortion")."""
    job: PointJob
    expected_points: int = 0
    warn: object = None
    stats: CorrectionStats = None
    warnings: list = field(default_factory=list)
    standard_points: dict = field(default_factory=dict)
    _warned: set = field(default_factory=set)
    split: dict = field(default_factory=lambda: {"both": [], "refraction": [],
                                                   "distortion": []})
    _split_n: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.stats is None:
            self.stats = CorrectionStats(expected_points=max(self.expected_points, 0))

    def correct(self, chunk):
        # NaN coordinates of rejected features must not spray numpy warnings
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            return self._correct(chunk)

    def _warning(self, msg):
        if msg not in self.warnings:
            self.warnings.append(msg)
            if self.warn is not None:
                self.warn(msg)

    def _heights(self, chunk, reason):
        """Ellipsoidal ECEF of the inputs and whether each has a height: geometry Z,
        then the Z column, then the DEM; + N."""
        job, n = self.job, chunk.size
        z = np.where(np.isfinite(chunk.z), chunk.z, chunk.columns["z"])
        # the layer's CRS may be 3D (height transformed too) or 2D (height passed on);
        # the DEM is sampled where a point has no height (at the point's height 0)
        lon3, lat3, h3 = job.transform.to_geodetic(chunk.x, chunk.y,
                                                   np.where(np.isfinite(z), z, 0.0))
        lon = lon3
        if job.sampler is not None:
            lon, lat, _ = job.transform.to_geodetic(chunk.x, chunk.y, np.zeros(n))
            missing = ~np.isfinite(z) & np.isfinite(lon)
            if np.any(missing):
                z[missing] = job.sampler.sample(lon[missing], lat[missing])
                lon3, lat3, h3 = job.transform.to_geodetic(chunk.x, chunk.y,
                                                           np.where(np.isfinite(z), z, 0.0))
        if job.mode == "point":
            reason[(reason == "") & ~np.isfinite(z)] = (
                "no Z: no geometry Z, no height field value and no DEM height here")
        reason[(reason == "") & ~np.isfinite(lon)] = "coordinates cannot be transformed to WGS84"
        und = job.options.geoid_undulation_m
        h_ell = np.where(np.isfinite(z), h3 + und, np.nan)
        have_z = np.isfinite(h_ell)
        return geodesy.geodetic_to_ecef(lon3, lat3, np.where(have_z, h_ell, 0.0)), have_z

    def _correct(self, chunk):
        job, n = self.job, chunk.size
        reason = chunk.reason.copy()
        ecef_in, have_z = self._heights(chunk, reason)
        added = np.full((n, len(ADDED_FIELDS)), np.nan)
        after = np.full((n, 3), np.nan)
        counted = np.zeros(n, bool)
        if job.default_pair is not None:
            codes, pairs = np.zeros(n, dtype=np.intp), [tuple(job.default_pair)]
        else:
            codes, pairs = _pair_codes(chunk.left, chunk.right)
        usable = reason == ""
        for code in np.unique(codes[usable]):
            sel = np.flatnonzero(usable & (codes == code))
            pair = pairs[code]
            bad = reasons_text.pair_problem(pair[0], pair[1], job.cameras.photos)
            if bad:
                reason[sel] = bad
                continue
            counted[sel] = True
            res = self._block(pair, chunk, sel, ecef_in)
            ok, why = self._screened(pair, res, np.where(have_z[sel][:, None], ecef_in[sel],
                                                         np.nan))
            okx = sel[ok]
            reason[sel] = why
            after[okx] = res.after[ok]
            self._split(pair, chunk, okx, res.d_up[ok], ecef_in)
            for j, name in enumerate(ADDED_FIELDS):
                src, k = _FROM_BLOCK[name]
                added[okx, j] = getattr(res, src)[ok] * k
            before = np.where(have_z[sel][:, None], ecef_in[sel], res.before)
            self._account(pair, chunk, sel, ok, res, before[ok], after[okx])
        # features rejected before they reached a pair's maths
        self.stats.add_rejected(None, int(np.count_nonzero(~counted)))
        # the corrected points back in the layer CRS and height system: heights go out
        # as they came in (ellipsoidal - N), in any CRS (a geocentric one too)
        ok_all = reason == ""
        lon_a, lat_a, h_a = geodesy.ecef_to_geodetic(np.where(ok_all[:, None], after, 0.0))
        ox, oy, oz = job.transform.from_geodetic(lon_a, lat_a,
                                                 h_a - job.options.geoid_undulation_m)
        return ChunkResult(ok_all, reason, ox, oy, oz, added)

    def _split(self, pair, chunk, okx, d_up, ecef_in):
        """The exact split of d_up by cause on a bounded sample: the same points
        corrected with refraction alone (no distortion) and with distortion alone
        (refraction model none).  The parts need not add up to the whole (the
        correction is not linear), which is why they are computed, not apportioned."""
        k = min(okx.size, SPLIT_POINTS_PER_PAIR - self._split_n.get(pair, 0))
        if k <= 0:
            return
        self._split_n[pair] = self._split_n.get(pair, 0) + k
        idx = okx[:k]
        options = self.job.options
        parts = {"refraction": dataclasses.replace(options, distortion=False),
                 "distortion": dataclasses.replace(options, model=refraction.get_model("none"))}
        cams = self.job.cameras
        pl, pr = cams.photos[pair[0]], cams.photos[pair[1]]
        block_pair = Pair(pl, pr, cams.camera_of(pl), cams.camera_of(pr))
        got = {}
        for name, opts in parts.items():
            if self.job.mode == "image":
                c = chunk.columns
                res = correct_block(block_pair, opts, image=(c["x1"][idx], c["y1"][idx],
                                                             c["x2"][idx], c["y2"][idx]))
            else:
                res = correct_block(block_pair, opts, points_ecef=ecef_in[idx])
            got[name] = np.where(res.ok, res.d_up, np.nan)
        self.split["both"].append(np.asarray(d_up[:k], float))
        for name in parts:
            self.split[name].append(got[name])

    def _screened(self, pair, res, layer_ecef):
        """(ok, reason) of a block's points after the run's plausibility checks
        (plausibility.Screen.pair; reasons '' where ok)."""
        ok = res.ok
        why = np.where(ok, "", res.reasons()).astype(object)
        screen = self.job.screen
        if screen is None:
            return ok, why
        cams = self.job.cameras
        pl, pr = cams.photos[pair[0]], cams.photos[pair[1]]
        view = {"ok": ok.copy(), "reason": why, "after": res.after, "before": res.before,
                "miss_before": res.miss_before}
        screen.pair(view, pl, pr, cams.camera_of(pl), layer_ecef, self.job.mode == "image")
        return view["ok"], np.where(view["ok"], "", view["reason"]).astype(object)

    def _block(self, pair, chunk, sel, ecef_in):
        cams = self.job.cameras
        pl, pr = cams.photos[pair[0]], cams.photos[pair[1]]
        block_pair = Pair(pl, pr, cams.camera_of(pl), cams.camera_of(pr))
        if self.job.mode == "image":
            c = chunk.columns
            res = correct_block(block_pair, self.job.options,
                                image=(c["x1"][sel], c["y1"][sel], c["x2"][sel], c["y2"][sel]))
        else:
            res = correct_block(block_pair, self.job.options, points_ecef=ecef_in[sel])
        self._pair_warnings(pair, block_pair, res)
        return res

    def _pair_warnings(self, pair, block_pair, res):
        """Once per pair: the model's validity warnings and Genov's standard points of
        the pair (at the corrected heights of its first points); the distortion
        table's extrapolation."""
        if pair not in self._warned:
            self._warned.add(pair)
            if np.any(res.ok):
                options = self.job.options
                und = options.geoid_undulation_m
                _, _, hg = geodesy.ecef_to_geodetic(res.after[res.ok])
                self.standard_points[pair] = genov.pair_standard_points(
                    block_pair.left, block_pair.right, block_pair.camera_left, hg, options)
                for photo, z in ((block_pair.left, res.zenith1),
                                 (block_pair.right, res.zenith2)):
                    for w in options.model.validity_warnings(photo.h_m - und, hg - und,
                                                             z[res.ok]):
                        self._warning(f"photo {photo.id}: {w}")
        if res.outside_table and ("table", pair) not in self._warned:
            self._warned.add(("table", pair))
            self._warning(f"pair {pair[0]}/{pair[1]}: {res.outside_table} image points lie "
                          "beyond the radial distortion table; Δr was extrapolated linearly")

    def _account(self, pair, chunk, sel, ok, res, before, after):
        """Statistics of a pair's points in this chunk (and the check points' errors)."""
        okx = sel[ok]
        err_b = err_a = None
        if self.job.check:
            cx, cy, cz = (chunk.columns[k][okx] for k in ("check_x", "check_y", "check_z"))
            has = np.isfinite(cx) & np.isfinite(cy) & np.isfinite(cz)
            if np.any(has):
                clon, clat, ch = self.job.transform.to_geodetic(cx[has], cy[has], cz[has])
                check = geodesy.geodetic_to_ecef(clon, clat,
                                                 ch + self.job.options.geoid_undulation_m)
                err_b = np.linalg.norm(before[has] - check, axis=1)
                err_a = np.linalg.norm(after[has] - check, axis=1)
        alon, alat, _ = geodesy.ecef_to_geodetic(after) if okx.size else (
            np.zeros(0), np.zeros(0), None)
        d_enu = np.column_stack([res.d_east[ok], res.d_north[ok], res.d_up[ok]])
        angles = tuple(np.column_stack([a[ok], b[ok]]) * RHO_ARCSEC
                       for a, b in ((res.refr1, res.refr2), (res.dist1, res.dist2)))
        self.stats.add(pair, sel.size, d_enu, res.miss_before[ok], res.miss_after[ok],
                       alon, alat, err_b, err_a, angles=angles)


def _pair_codes(left, right):
    """(codes, pairs): codes[i] indexes ``pairs``, the distinct (left, right) photo id
    tuples in order of appearance (an id may be None).  No separator character joins
    the ids, so any id text is safe (a NUL in an id once merged two pairs)."""
    pairs = list(zip(left, right))
    distinct = list(dict.fromkeys(pairs))             # first appearance order
    index = {pair: k for k, pair in enumerate(distinct)}
    # dict lookups at C level: no Python loop over the points
    codes = np.fromiter(map(index.__getitem__, pairs), dtype=np.intp, count=len(pairs))
    return codes, distinct

"""Appending point features in bulk to an empty GeoPackage table (plain ``sqlite3``).

The write-side twin of correctpoints' Arrow reader: QGIS (through GDAL) creates the
destination with its schema, CRS, layer name and R-tree and writes no feature; this
module then fills it through SQLite directly, a chunk of rows with one
``executemany``, instead of one OGR feature a time (~12 µs a feature).

:class:`PointAppender` opens the file, reads the one feature table's layout from the
GeoPackage tables (``gpkg_contents``, ``gpkg_geometry_columns``, the
``gpkg_extensions`` R-tree row, ``PRAGMA table_info``), saves and drops every trigger
on the table (the R-tree triggers call ``ST_IsEmpty``/``ST_MinX``..., SQL functions
that GDAL registers and plain SQLite lacks; the feature-count triggers would cost a
statement a row), and inside one transaction inserts per chunk the rows with their
GeoPackage geometry blobs (:func:`point_blobs`). :meth:`finish` builds the R-tree
(packed bottom-up by rtree_pack, ~1.5 s for a million points against ~10 s entry by
entry; entry by entry when the R-tree is not the empty one GDAL makes or
``pack_rtree=False``), writes what GDAL writes when it closes the file (the extent and
``last_change`` in ``gpkg_contents``, ``gpkg_ogr_contents.feature_count``), recreates
the triggers from their saved SQL and commits; :meth:`abort` rolls everything back.
The connection's settings (``synchronous=OFF``, an in-memory rollback journal, a
bigger page cache) are per connection: nothing non-standard stays in the file.

Geometry blob (GeoPackage 1.2 §2.1.3, as GDAL writes a point): ``"GP"``, version 0,
flags 0x01 (little-endian, no envelope, not empty), srs_id (int32 LE), then ISO WKB
little-endian: type 1 (Point) or 1001 (Point Z), x, y[, z] as float64.

No qgis import.
"""
import sqlite3
import time
from collections import deque

import numpy as np

from . import rtree_pack

__all__ = ["PointAppender", "GpkgLayoutError", "point_blobs", "quote"]

#: R-tree extension name in gpkg_extensions
RTREE_EXTENSION = "gpkg_rtree_index"
#: gpkg_contents.last_change as GDAL writes it (UTC, milliseconds)
LAST_CHANGE_FORMAT = "%Y-%m-%dT%H:%M:%S"
#: SQLite page cache of the connection while appending (MB): rows are appended in
#: key order and the R-tree is packed, so nothing is read back; 128 MB was no faster
#: for a million points and cost 115 MB of peak memory
CACHE_MB = 16


def _consume(iterator):
    """Run an iterator to its end in C (the side effects are the point)."""
    deque(iterator, maxlen=0)


class GpkgLayoutError(ValueError):
    """The file is not the one-empty-point-table GeoPackage the appender fills."""


def quote(name):
    """An SQL identifier in double quotes (embedded quotes doubled)."""
    return '"' + str(name).replace('"', '""') + '"'


def point_blobs(x, y, z, srs_id):
    """GeoPackage geometry blobs (list of bytes) of points: x, y (and z, or None for 2D
    points) float64 arrays in the layer CRS; ``srs_id`` the gpkg_spatial_ref_sys id."""
    fields = [("magic", "S2"), ("version", "u1"), ("flags", "u1"), ("srs_id", "<i4"),
              ("order", "u1"), ("type", "<u4"), ("x", "<f8"), ("y", "<f8")]
    if z is not None:
        fields.append(("z", "<f8"))
    rec = np.zeros(len(x), dtype=fields)            # packed: no alignment padding
    rec["magic"] = b"GP"
    rec["flags"] = 1
    rec["srs_id"] = srs_id
    rec["order"] = 1
    rec["type"] = 1 if z is None else 1001
    rec["x"], rec["y"] = x, y
    if z is not None:
        rec["z"] = z
    # a void view keeps trailing zero bytes (an "S" view would strip them)
    return rec.view(f"V{rec.dtype.itemsize}").tolist()


class PointAppender:
    """Bulk append to the single feature table of a GeoPackage (module docstring).

    ``path``: the .gpkg (its table empty); ``names``: the attribute names of every row
    given to :meth:`append`, in order; ``fid_name``: the one of them (or None) whose
    values are the feature ids (the table's primary key, as GDAL maps an input "fid"
    field); otherwise ids follow the table's last one. Raises GpkgLayoutError when the
    table's columns are not exactly ``names`` (case-insensitively for the fid) plus
    the primary key and the geometry, when it has rows or no R-tree.
    """

    def __init__(self, path, names, fid_name=None, pack_rtree=True):
        self.path = path
        self.pack_rtree = pack_rtree
        self._entries = []          # (ids, x, y) of every chunk, for the packed R-tree
        self.count = 0
        self.rtree_packed = False   # True once finish() packed the R-tree
        self.extent = [np.inf, np.inf, -np.inf, -np.inf]    # min x, min y, max x, max y
        self._triggers = []
        self.con = sqlite3.connect(path, isolation_level=None)
        try:
            self._layout(list(names), fid_name)
            for pragma in ("synchronous=OFF", "journal_mode=MEMORY",
                           f"cache_size=-{CACHE_MB * 1024}"):
                self.con.execute(f"PRAGMA {pragma}")
            self.con.execute("BEGIN IMMEDIATE")
            self._drop_triggers()
        except BaseException:
            self.con.close()
            raise

    # ------------------------------------------------------------------ layout
    def _layout(self, names, fid_name):
        con = self.con
        tables = con.execute("SELECT table_name FROM gpkg_contents "
                             "WHERE data_type = 'features'").fetchall()
        if len(tables) != 1:
            raise GpkgLayoutError(f"{self.path}: {len(tables)} feature tables, not one")
        self.table = tables[0][0]
        row = con.execute("SELECT column_name, geometry_type_name, srs_id, z, m FROM "
                          "gpkg_geometry_columns WHERE table_name = ?", (self.table,)).fetchone()
        if row is None or row[1].upper() != "POINT" or row[4] != 0:
            raise GpkgLayoutError(f"{self.path}: table {self.table} is no POINT layer")
        self.geom, _, self.srs_id, z_flag, _ = row
        self.has_z = z_flag == 1
        info = con.execute(f"PRAGMA table_info({quote(self.table)})").fetchall()
        pks = [r[1] for r in info if r[5]]
        if len(pks) != 1:
            raise GpkgLayoutError(f"{self.path}: table {self.table} has no single primary key")
        self.fid = pks[0]
        columns = [r[1] for r in info if r[1] not in (self.fid, self.geom)]
        given = [n for n in names if n != fid_name]
        if columns != given:
            raise GpkgLayoutError(f"{self.path}: columns {columns} are not the fields {given}")
        if fid_name is not None and fid_name.lower() != self.fid.lower():
            raise GpkgLayoutError(f"{self.path}: the fid field {fid_name} is not the "
                                  f"primary key {self.fid}")
        if con.execute(f"SELECT EXISTS (SELECT 1 FROM {quote(self.table)})").fetchone()[0]:
            raise GpkgLayoutError(f"{self.path}: table {self.table} is not empty")
        self.rtree = f"rtree_{self.table}_{self.geom}"
        rtree = self._has_table("gpkg_extensions") and con.execute(
            "SELECT 1 FROM gpkg_extensions WHERE lower(table_name) = lower(?) AND "
            "lower(column_name) = lower(?) AND extension_name = ?",
            (self.table, self.geom, RTREE_EXTENSION)).fetchone()
        if not rtree or not self._has_table(self.rtree):
            raise GpkgLayoutError(f"{self.path}: table {self.table} has no R-tree")
        self.next_fid = 1           # the table is empty: AUTOINCREMENT goes on from seq
        if self._has_table("sqlite_sequence"):
            seq = con.execute("SELECT seq FROM sqlite_sequence WHERE name = ?",
                              (self.table,)).fetchone()
            if seq is not None:
                self.next_fid = seq[0] + 1
        self.fid_index = None if fid_name is None else names.index(fid_name)
        cols = [self.fid if n == fid_name else n for n in names] + [self.geom]
        if fid_name is None:
            cols.append(self.fid)
        self._insert = (f"INSERT INTO {quote(self.table)} ({', '.join(map(quote, cols))}) "
                        f"VALUES ({', '.join('?' * len(cols))})")
        self._insert_rtree = f"INSERT INTO {quote(self.rtree)} VALUES (?, ?, ?, ?, ?)"

    def _has_table(self, name):
        return self.con.execute("SELECT 1 FROM sqlite_master WHERE name = ?",
                                (name,)).fetchone() is not None

    def _drop_triggers(self):
        self._triggers = self.con.execute(
            "SELECT name, sql FROM sqlite_master WHERE type = 'trigger' AND "
            "lower(tbl_name) = lower(?) ORDER BY rowid", (self.table,)).fetchall()
        for name, _ in self._triggers:
            self.con.execute(f"DROP TRIGGER {quote(name)}")

    # ------------------------------------------------------------------ writing
    def append(self, rows, x, y, z=None):
        """Insert features: ``rows`` lists of attribute values in ``names`` order (plain
        Python values: int, float, str, None; each list is extended in place by the
        geometry blob and the id, so no row is copied), x, y (z) float64 arrays of
        their points in the layer CRS (z ignored for a 2D table). Returns their
        feature ids."""
        n = len(rows)
        if not n:
            return []
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        blobs = point_blobs(x, y, np.asarray(z, dtype=float) if self.has_z else None,
                            self.srs_id)
        _consume(map(list.append, rows, blobs))
        if self.fid_index is None:
            fids = list(range(self.next_fid, self.next_fid + n))
            _consume(map(list.append, rows, fids))
        else:
            fids = [r[self.fid_index] for r in rows]
            if not all(type(f) is int for f in fids):
                raise ValueError(f"{self.path}: a feature id that is no integer")
        self.con.executemany(self._insert, rows)
        if self.pack_rtree:
            self._entries.append((np.asarray(fids, dtype=np.int64), x.copy(), y.copy()))
        else:
            self._insert_entries(fids, x, y)
        self.next_fid = max(self.next_fid, max(fids) + 1)
        self.count += n
        e = self.extent
        self.extent = [min(e[0], x.min()), min(e[1], y.min()),
                       max(e[2], x.max()), max(e[3], y.max())]
        return fids

    def _insert_entries(self, fids, x, y):
        xs, ys = np.asarray(x).tolist(), np.asarray(y).tolist()
        self.con.executemany(self._insert_rtree, zip(np.asarray(fids).tolist(), xs, xs, ys, ys))

    def _build_rtree(self):
        """The R-tree of everything appended: packed (rtree_pack) when it is the empty
        2D R-tree GDAL makes, else entry by entry through SQLite."""
        if not self._entries:
            return
        ids, x, y = (np.concatenate(parts) for parts in zip(*self._entries))
        self._entries = []
        try:
            rtree_pack.pack_points(self.con, self.rtree, ids, x, y)
            self.rtree_packed = True
        except rtree_pack.PackError:
            self._insert_entries(ids, x, y)

    # ------------------------------------------------------------------ the end
    def finish(self):
        """R-tree, extent, feature count and triggers back, commit, close."""
        con = self.con
        self._build_rtree()
        total = con.execute(f"SELECT count(*) FROM {quote(self.table)}").fetchone()[0]
        if self.count:
            old = con.execute("SELECT min_x, min_y, max_x, max_y FROM gpkg_contents "
                              "WHERE table_name = ?", (self.table,)).fetchone()
            ext = [float(v) for v in self.extent]
            if None not in old:
                ext = [min(ext[0], old[0]), min(ext[1], old[1]),
                       max(ext[2], old[2]), max(ext[3], old[3])]
            now = time.time()
            stamp = time.strftime(LAST_CHANGE_FORMAT, time.gmtime(now)) + \
                f".{int(now * 1000) % 1000:03d}Z"
            # GDAL writes the extent as SQL text (sqlite3_mprintf "%.18g") that SQLite
            # parses back, not always to the same double: the same round trip here
            real = "CAST(printf('%.18g', ?) AS REAL)"
            con.execute(f"UPDATE gpkg_contents SET min_x = {real}, min_y = {real}, "
                        f"max_x = {real}, max_y = {real}, last_change = ? "
                        "WHERE table_name = ?", (*ext, stamp, self.table))
        con.execute("UPDATE gpkg_ogr_contents SET feature_count = ? WHERE "
                    "lower(table_name) = lower(?)", (total, self.table))
        for _, sql in self._triggers:
            con.execute(sql)
        self._triggers = []
        con.execute("COMMIT")
        con.close()
        self.con = None

    def abort(self):
        """Roll back everything appended (the triggers come back with it), close."""
        if self.con is None:
            return
        try:
            if self.con.in_transaction:
                self.con.execute("ROLLBACK")
        finally:
            self.con.close()
            self.con = None

"""Bulk loading an empty SQLite R-tree with points: sort-tile-recursive packing written
straight into the R-tree's shadow tables.

SQLite inserts R-tree entries one by one (choose a leaf, split, adjust the parents:
~10 µs an entry for a million points). An R-tree of points known in advance can be
built bottom-up instead (Leutenegger, Lopez & Edgington, "STR: a simple and efficient
algorithm for R-tree packing", ICDE 1997): sort the entries by x, cut them into
⌈√P⌉ vertical slices (P = the number of nodes of the level), sort each slice by y
and cut it into nodes; repeat on the nodes' boxes up to a single root. Node sizes are
spread evenly (they differ by one at most), so every node is at least half full.

The storage is SQLite's own (ext/rtree/rtree.c, "rtree" virtual table of two
dimensions, 32-bit float coordinates):

- ``<name>_node(nodeno, data)``: each node a blob of the tree's node size (the root's
  blob length, node 1): 2 bytes depth of the tree (root only, big-endian), 2 bytes
  cell count, then cells of 24 bytes: the 64-bit id (the entry's rowid in a leaf, the
  child node number above) and min x, max x, min y, max y as big-endian float32;
- ``<name>_rowid(rowid, nodeno)``: every entry's leaf; ``<name>_parent(nodeno,
  parentnode)``: every node's parent but the root's.

Coordinates are rounded as SQLite rounds an inserted double (rtreeValueDown/Up: the
float32 nearest, moved outwards by a factor 1 ± 2⁻²³ when it lies inside), so the
stored boxes are the ones row-by-row inserts give. ``rtreecheck()`` checks the result.
No qgis import.
"""
import numpy as np

__all__ = ["pack_points", "PackError", "round_down", "round_up", "str_order"]

#: bytes of a 2D cell: 64-bit id + 4 float32
CELL_BYTES = 24
#: SQLite's bound on the cells of a node (RTREE_MAXCELLS)
MAX_CELLS = 51
#: nodes and rows written at a time (bounds the memory of the Python objects)
SLICE_NODES = 4096
SLICE_ROWS = 65536
#: rtree.c's RNDTOWARDS / RNDAWAY
_TOWARDS = 1.0 - 1.0 / 8388608.0
_AWAY = 1.0 + 1.0 / 8388608.0


class PackError(ValueError):
    """The R-tree is not an empty two-dimensional float R-tree."""


def round_down(d):
    """float32 not above ``d`` as rtree.c's rtreeValueDown (float64 array in, float32 out)."""
    d = np.asarray(d, dtype=np.float64)
    f = d.astype(np.float32)
    above = f.astype(np.float64) > d
    f[above] = (d[above] * np.where(d[above] < 0, _AWAY, _TOWARDS)).astype(np.float32)
    return f


def round_up(d):
    """float32 not below ``d`` as rtree.c's rtreeValueUp."""
    d = np.asarray(d, dtype=np.float64)
    f = d.astype(np.float32)
    below = f.astype(np.float64) < d
    f[below] = (d[below] * np.where(d[below] < 0, _TOWARDS, _AWAY)).astype(np.float32)
    return f


def _even_cuts(n, parts):
    """Start index of each of ``parts`` nearly equal runs of ``n`` items (and n)."""
    return (np.arange(parts + 1) * n) // parts


def str_order(cx, cy, capacity):
    """(order, node of each sorted item) packing items with centres cx, cy into
    ⌈n/capacity⌉ nodes by sort-tile-recursive tiling (one level)."""
    n = len(cx)
    nodes = -(-n // capacity)
    slices = int(np.ceil(np.sqrt(nodes)))
    by_x = np.argsort(cx, kind="stable")
    # slice s holds whole nodes: the nodes are spread evenly over the slices
    node_cuts = _even_cuts(nodes, slices)
    item_cuts = _even_cuts(n, nodes)
    slice_of_node = np.repeat(np.arange(slices), np.diff(node_cuts))
    slice_of_rank = np.repeat(slice_of_node, np.diff(item_cuts))
    order = by_x[np.lexsort((cy[by_x], slice_of_rank))]
    node = np.repeat(np.arange(nodes), np.diff(item_cuts))
    return order, node


def _blobs(node_size, node_of, ids, boxes, depth):
    """Node blobs (list of bytes) of cells sorted by node: ``node_of`` the node of each
    cell (0.., nondecreasing), ``ids`` int64, ``boxes`` float32 (n, 4)."""
    nodes = int(node_of[-1]) + 1
    counts = np.bincount(node_of, minlength=nodes)
    starts = np.concatenate(([0], np.cumsum(counts)[:-1]))
    cells = np.empty(len(ids), dtype=[("id", ">i8"), ("box", ">f4", 4)])
    cells["id"] = ids
    cells["box"] = boxes
    pos = np.arange(len(ids)) - starts[node_of]
    widest = int(counts.max())
    padded = np.zeros((nodes, widest), dtype=f"V{CELL_BYTES}")
    padded[node_of, pos] = cells.view(f"V{CELL_BYTES}")
    buf = np.zeros((nodes, node_size), dtype=np.uint8)
    buf[:, 4:4 + widest * CELL_BYTES] = padded.view(np.uint8).reshape(nodes, -1)
    header = np.zeros((nodes, 2), dtype=">u2")
    header[:, 0] = depth
    header[:, 1] = counts
    buf[:, :4] = header.view(np.uint8).reshape(nodes, 4)
    return [bytes(b) for b in buf]


def pack_points(con, name, ids, x, y):
    """Fill the empty R-tree ``name`` (its shadow tables, through the sqlite3
    connection ``con``, inside the caller's transaction) with the points (ids int, x, y
    float64 in the layer CRS). Raises PackError, touching nothing, when the R-tree is
    not an empty 2D float R-tree of the usual node size."""
    q = lambda s: '"' + s.replace('"', '""') + '"'   # noqa: E731
    node_t, rowid_t, parent_t = (q(f"{name}_{s}") for s in ("node", "rowid", "parent"))
    columns = [r[1] for r in con.execute(f"PRAGMA table_info({q(name)})")]
    if len(columns) != 5:
        raise PackError(f"{name}: not a 2D R-tree without auxiliary columns ({columns})")
    nodes = con.execute(f"SELECT nodeno, length(data) FROM {node_t}").fetchall()
    if len(nodes) != 1 or nodes[0][0] != 1 or con.execute(
            f"SELECT (SELECT count(*) FROM {rowid_t}) + (SELECT count(*) FROM {parent_t})"
    ).fetchone()[0]:
        raise PackError(f"{name}: not empty")
    node_size = nodes[0][1]
    capacity = min(MAX_CELLS, (node_size - 4) // CELL_BYTES)
    if capacity < 4:
        raise PackError(f"{name}: node size {node_size}")
    ids = np.asarray(ids, dtype=np.int64)
    n = len(ids)
    if n == 0:
        return
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    box = np.column_stack([round_down(x), round_up(x), round_down(y), round_up(y)])
    levels = []                           # (node_of, ids, boxes) per level, leaves first
    cx, cy, child_ids, child_box = x, y, ids, box
    while True:
        if len(child_ids) <= capacity:
            levels.append((np.zeros(len(child_ids), dtype=np.int64), child_ids, child_box))
            break
        order, node_of = str_order(cx, cy, capacity)
        sorted_box = child_box[order]
        levels.append((node_of, child_ids[order], sorted_box))
        count = int(node_of[-1]) + 1
        starts = np.concatenate(([0], np.flatnonzero(np.diff(node_of)) + 1))
        child_box = np.column_stack([np.minimum.reduceat(sorted_box[:, 0], starts),
                                     np.maximum.reduceat(sorted_box[:, 1], starts),
                                     np.minimum.reduceat(sorted_box[:, 2], starts),
                                     np.maximum.reduceat(sorted_box[:, 3], starts)])
        cx = 0.5 * (child_box[:, 0].astype(float) + child_box[:, 1])
        cy = 0.5 * (child_box[:, 2].astype(float) + child_box[:, 3])
        child_ids = np.arange(count, dtype=np.int64)    # renumbered below
    depth = len(levels) - 1
    # node numbers: the root 1, then level by level from the top
    first, numbers = 2, []
    for level in range(len(levels) - 1, -1, -1):
        count = int(levels[level][0][-1]) + 1
        if level == len(levels) - 1:
            numbers.append(np.array([1], dtype=np.int64))
        else:
            numbers.append(np.arange(first, first + count, dtype=np.int64))
            first += count
    numbers = numbers[::-1]                           # numbers[level][node index]
    con.execute(f"DELETE FROM {node_t}")
    for level, (node_of, cell_ids, boxes) in enumerate(levels):
        if level:
            cell_ids = numbers[level - 1][cell_ids]   # children: their node numbers
            by_child = np.argsort(cell_ids, kind="stable")
            _insert_rows(con, f"INSERT INTO {parent_t} (nodeno, parentnode) VALUES (?, ?)",
                         cell_ids[by_child], numbers[level][node_of][by_child])
        count = int(node_of[-1]) + 1
        # a few thousand nodes at a time: the blobs of a million points are ~25 MB
        cuts = np.searchsorted(node_of, np.arange(0, count + SLICE_NODES, SLICE_NODES))
        for a, b in zip(cuts[:-1].tolist(), cuts[1:].tolist()):
            if a == b:
                continue
            k0 = int(node_of[a])
            blobs = _blobs(node_size, node_of[a:b] - k0, cell_ids[a:b], boxes[a:b],
                           depth if level == depth else 0)
            con.executemany(f"INSERT INTO {node_t} (nodeno, data) VALUES (?, ?)",
                            zip(numbers[level][k0:k0 + len(blobs)].tolist(), blobs))
    leaves_of, leaf_ids = levels[0][0], levels[0][1]
    by_id = np.argsort(leaf_ids, kind="stable")     # appended in key order: no B-tree churn
    _insert_rows(con, f"INSERT INTO {rowid_t} (rowid, nodeno) VALUES (?, ?)",
                 leaf_ids[by_id], numbers[0][leaves_of[by_id]])


def _insert_rows(con, sql, *columns, rows=SLICE_ROWS):
    """executemany of numpy columns, ``rows`` at a time (no million-item lists)."""
    for a in range(0, len(columns[0]), rows):
        con.executemany(sql, zip(*(c[a:a + rows].tolist() for c in columns)))

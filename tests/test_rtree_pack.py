"""core.formats.rtree_pack: the packed R-tree against SQLite's own, entry by entry.

Oracles: SQLite itself (the same points inserted row by row into a second R-tree:
the stored boxes must be identical, SQLite's ``rtreecheck`` must pass, range queries
must answer the same) and a brute-force numpy test of the stored boxes. No QGIS.
"""
import sqlite3

import numpy as np
import pytest

from stereo_refraction.processing.core.formats import rtree_pack

QUERY = "SELECT id FROM r WHERE maxx >= ? AND minx <= ? AND maxy >= ? AND miny <= ? ORDER BY id"


def points(kind, n, seed):
    rng = np.random.default_rng(seed)
    if kind == "utm":
        x, y = rng.uniform(2e5, 8e5, n), rng.uniform(5.6e6, 5.9e6, n)
    elif kind == "lonlat-negative":
        x, y = rng.uniform(-180, 180, n), rng.uniform(-90, 90, n)
    elif kind == "one-place":
        x, y = np.full(n, 13.4), np.full(n, 52.5)
    elif kind == "a-line":
        x, y = np.linspace(-5e5, 5e5, n), np.full(n, -3.3)
    else:                                           # a grid with repeats (ties)
        k = int(np.ceil(np.sqrt(n)))
        x, y = (np.arange(n) % k) * 25.0 + 3.3e5, (np.arange(n) // k) * 25.0 + 5.8e6
    return x, y


def two_trees(ids, x, y):
    packed, inserted = sqlite3.connect(":memory:"), sqlite3.connect(":memory:")
    for con in (packed, inserted):
        con.execute("CREATE VIRTUAL TABLE r USING rtree(id, minx, maxx, miny, maxy)")
    with packed:
        rtree_pack.pack_points(packed, "r", ids, x, y)
    with inserted:
        inserted.executemany("INSERT INTO r VALUES (?, ?, ?, ?, ?)",
                             zip(ids.tolist(), x.tolist(), x.tolist(), y.tolist(), y.tolist()))
    return packed, inserted


@pytest.mark.parametrize("kind", ["utm", "lonlat-negative", "one-place", "a-line", "grid"])
@pytest.mark.parametrize("n", [1, 50, 51, 52, 2601, 2602, 9000])
def test_packed_tree_is_sqlites_tree_in_content_and_answers(kind, n):
    x, y = points(kind, n, seed=n)
    ids = np.random.default_rng(1).permutation(np.arange(1, 3 * n + 1))[:n] * 7
    packed, inserted = two_trees(ids, x, y)
    assert packed.execute("SELECT rtreecheck('r')").fetchone() == ("ok",)
    rows = packed.execute("SELECT * FROM r ORDER BY id").fetchall()
    assert rows == inserted.execute("SELECT * FROM r ORDER BY id").fetchall()
    box = np.array([r[1:] for r in rows])
    rid = np.array([r[0] for r in rows])
    rng = np.random.default_rng(n + 1)
    lo, hi = np.array([x.min(), y.min()]), np.array([x.max(), y.max()])
    for _ in range(8):
        a, b = np.sort(rng.uniform(lo - 1, hi + 1, (2, 2)), axis=0)
        args = (a[0], b[0], a[1], b[1])
        got = [r[0] for r in packed.execute(QUERY, args)]
        brute = rid[(box[:, 1] >= a[0]) & (box[:, 0] <= b[0]) & (box[:, 3] >= a[1])
                    & (box[:, 2] <= b[1])]
        assert got == sorted(brute.tolist())
        assert got == [r[0] for r in inserted.execute(QUERY, args)]
    depth = int.from_bytes(packed.execute("SELECT data FROM r_node WHERE nodeno = 1")
                           .fetchone()[0][:2], "big")
    assert depth == (0 if n <= 51 else 1 if n <= 51 * 51 else 2)


def test_sqlite_goes_on_editing_a_packed_tree():
    x, y = points("utm", 5000, seed=2)
    ids = np.arange(1, 5001)
    packed, inserted = two_trees(ids, x, y)
    rng = np.random.default_rng(3)
    for con in (packed, inserted):
        with con:
            con.executemany("DELETE FROM r WHERE id = ?", [(int(i),) for i in
                                                           rng.choice(ids, 1500, False)])
            con.executemany("INSERT INTO r VALUES (?, ?, ?, ?, ?)",
                            [(int(6000 + k), v, v, -v, -v) for k, v in
                             enumerate(rng.uniform(-1e6, 1e6, 800))])
            con.execute("UPDATE r SET minx = 1, maxx = 2 WHERE id = 7")
        rng = np.random.default_rng(3)
    assert packed.execute("SELECT rtreecheck('r')").fetchone() == ("ok",)
    assert packed.execute("SELECT * FROM r ORDER BY id").fetchall() == \
        inserted.execute("SELECT * FROM r ORDER BY id").fetchall()


def test_rounding_is_sqlites():
    """rtree.c stores a min rounded down and a max rounded up to float32."""
    rng = np.random.default_rng(4)
    d = np.concatenate([rng.normal(size=300) * 10.0 ** rng.integers(-8, 9, 300),
                        [0.0, -0.0, 1.0, -1.0, 0.1, -0.1, 16777217.0, -16777217.0,
                         5.8e6 + 1 / 3, -179.99999999]])
    con = sqlite3.connect(":memory:")
    con.execute("CREATE VIRTUAL TABLE r USING rtree(id, lo, hi)")
    con.executemany("INSERT INTO r VALUES (?, ?, ?)", [(i, v, v) for i, v in enumerate(d)])
    stored = np.array(con.execute("SELECT lo, hi FROM r ORDER BY id").fetchall())
    assert np.array_equal(rtree_pack.round_down(d).astype(float), stored[:, 0])
    assert np.array_equal(rtree_pack.round_up(d).astype(float), stored[:, 1])
    assert np.all(stored[:, 0] <= d) and np.all(stored[:, 1] >= d)


@pytest.mark.parametrize("case", ["not-empty", "three-dimensions"])
def test_what_it_does_not_pack_is_refused_untouched(case):
    con = sqlite3.connect(":memory:")
    if case == "three-dimensions":
        con.execute("CREATE VIRTUAL TABLE r USING rtree(id, a, b, c, d, e, f)")
    else:
        con.execute("CREATE VIRTUAL TABLE r USING rtree(id, minx, maxx, miny, maxy)")
        con.execute("INSERT INTO r VALUES (1, 0, 0, 0, 0)")
    before = con.execute("SELECT * FROM r_node").fetchall()
    with pytest.raises(rtree_pack.PackError):
        rtree_pack.pack_points(con, "r", np.array([5]), np.array([1.0]), np.array([2.0]))
    assert con.execute("SELECT * FROM r_node").fetchall() == before


def test_str_order_tiles_evenly():
    rng = np.random.default_rng(6)
    x, y = rng.uniform(size=1000), rng.uniform(size=1000)
    order, node = rtree_pack.str_order(x, y, 51)
    assert sorted(order.tolist()) == list(range(1000))
    counts = np.bincount(node)
    assert len(counts) == 20 and counts.max() - counts.min() <= 1
    # nodes are compact: each node's x extent is a fraction of the slice count
    spans = [np.ptp(x[order][node == k]) for k in range(20)]
    assert max(spans) < 0.5

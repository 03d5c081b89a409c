"""Photo ids from attribute values and the pair codes of the points, pinned against a
value-by-value reference written here (the fast paths map distinct values through
dicts at C level)."""
import numpy as np
import pytest


def _reference_id(v):
    from qgis.PyQt.QtCore import QVariant

    if v is None or (isinstance(v, QVariant) and v.isNull()):
        return None
    if isinstance(v, float) and float(v).is_integer():
        return str(int(v))
    return str(v) if str(v).strip() else None


def _null():
    from qgis.PyQt.QtCore import QVariant

    return QVariant()


@pytest.mark.parametrize("values", [
    ["L", "R", "L", "R"],
    [12, 13, 12.0, "12", 13.0],                  # 12, 12.0 and "12" name one photo
    [None, "", "  ", "A", None],
    ["NULL", "null", None],                      # the text NULL is a name
    [True, 1, False, 0, "1"],                    # bool and int never share a key
    [float("nan"), 1.5, "1.5"],
    ["Ü-7", "ü-7", "Ü-7"],
    "null-variant",
])
def test_photo_ids_match_the_value_by_value_conversion(qgis_app, values):
    from stereo_refraction.processing.algorithms.points import photo_ids

    if values == "null-variant":
        values = [_null(), "A", _null(), 3]
    got = photo_ids(values)
    assert got.dtype == object and got.shape == (len(values),)
    assert list(got) == [_reference_id(v) for v in values]


def test_photo_ids_of_many_points_with_few_names(qgis_app):
    from stereo_refraction.processing.algorithms.points import photo_ids

    rng = np.random.default_rng(3)
    pool = ["p1", "p2", 7, 8.0, None, ""]
    values = [pool[k] for k in rng.integers(0, len(pool), 50000)]
    assert list(photo_ids(values)) == [_reference_id(v) for v in values]


def test_pair_codes_number_the_pairs_in_order_of_appearance():
    from stereo_refraction.processing.core.correction.points import _pair_codes

    rng = np.random.default_rng(5)
    ids = ["a", "b", "c", None, "a\x00b"]
    left = [ids[k] for k in rng.integers(0, len(ids), 20000)]
    right = [ids[k] for k in rng.integers(0, len(ids), 20000)]
    codes, pairs = _pair_codes(left, right)
    order = []
    for pair in zip(left, right):                # the reference: first appearance
        if pair not in order:
            order.append(pair)
    assert pairs == order
    assert codes.dtype == np.intp
    assert [pairs[c] for c in codes] == list(zip(left, right))
    empty_codes, empty_pairs = _pair_codes([], [])
    assert empty_codes.size == 0 and empty_pairs == []

"""An outline that only touches itself at a point (a slit tip) is told apart from one that crosses
or covers itself, whatever round-off does at the touching point."""

from __future__ import annotations

import shapely
from shapely.geometry import Polygon

from pipeline.fabrication.outlines import outline_overlaps_itself


def _verdict(ring) -> bool:
    poly = Polygon(ring)
    assert not poly.is_valid
    fixed = shapely.make_valid(poly)
    repaired = shapely.unary_union([g for g in getattr(fixed, "geoms", [fixed])
                                    if g.geom_type in ("Polygon", "MultiPolygon")])
    return outline_overlaps_itself(poly, repaired)


def test_two_squares_touching_at_a_corner_only_touch():
    # one ring through both squares, passing the shared corner (1, 1) twice
    ring = [(0, 0), (1, 0), (1, 1), (2, 1), (2, 2), (1, 2), (1, 1), (0, 1)]
    assert not _verdict(ring)


def test_a_touch_that_round_off_turned_into_a_tiny_crossing_still_only_touches():
    e = 1e-14
    ring = [(0, 0), (1, 0), (1, 1), (2, 1), (2, 2), (1, 2), (1 + e, 1 - e), (0, 1)]  # crosses both edges at (1, 1)
    assert not _verdict(ring)


def test_a_bow_tie_crosses_itself():
    assert _verdict([(0, 0), (2, 2), (2, 0), (0, 2)])


def test_a_lobe_folded_over_the_piece_covers_it_twice():
    # a square with a flap that turns back over its own interior (same orientation: area counted twice)
    ring = [(0, 0), (4, 0), (4, 4), (0, 4), (0, 1), (3, 1), (3, 3), (1, 3), (1, 0.5), (0, 0.5)]
    assert _verdict(ring)

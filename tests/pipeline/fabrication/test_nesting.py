"""nesting: presets, bottom-left placer and shelf fallback give valid layouts; validate catches overlaps,
margin violations and gaps; oversize parts raise."""

import numpy as np
import pytest
from shapely.geometry import Point, Polygon, box

from pipeline.fabrication import nesting


def parts(n=25, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for r in rng.uniform(8, 35, n):   # concave crescents and L shapes
        out.append(Point(0, 0).buffer(r).difference(Point(0.5 * r, 0).buffer(0.6 * r)))
        out.append(Polygon([(0, 0), (2 * r, 0), (2 * r, 0.4 * r), (0.4 * r, 0.4 * r), (0.4 * r, 1.5 * r), (0, 1.5 * r)]))
    return out[:n]


def test_presets_in_mm():
    assert nesting.SHEET_PRESETS_MM["A4"] == (210.0, 297.0)
    assert nesting.SHEET_PRESETS_MM["Letter"] == pytest.approx((215.9, 279.4))
    assert nesting.SHEET_PRESETS_MM["mat12x24"] == pytest.approx((304.8, 609.6))


@pytest.mark.parametrize("rotation", [False, True])
def test_bottom_left_layout_is_valid_and_uses_several_sheets(rotation):
    P = parts(40)
    pl = nesting.nest(P, 210, 297, 10, 2, rotation=rotation)
    assert nesting.validate(P, pl, 210, 297, 10, 2) == []
    assert max(p.sheet for p in pl) >= 1
    if not rotation:
        assert all(p.angle == 0 for p in pl)


def test_bottom_left_beats_shelf_on_concave_parts():
    P = parts()
    bl = nesting.nest(P, 210, 297, 10, 2)
    sh = nesting.shelf(P, 210, 297, 10, 2)
    assert nesting.validate(P, sh, 210, 297, 10, 2) == []
    assert max(p.sheet for p in bl) <= max(p.sheet for p in sh)


def test_validate_reports_overlap_gap_and_margin():
    P = [box(0, 0, 50, 50), box(0, 0, 50, 50)]
    same = [nesting.Placement(0, 0, 0.0, 20, 20), nesting.Placement(1, 0, 0.0, 60, 20)]
    assert any("closer than the gap" in m for m in nesting.validate(P, same, 210, 297, 10, 20))
    over = [nesting.Placement(0, 0, 0.0, 20, 20), nesting.Placement(1, 0, 0.0, 40, 40)]
    assert nesting.validate(P, over, 210, 297, 10, 2)
    out = [nesting.Placement(0, 0, 0.0, 5, 20), nesting.Placement(1, 1, 0.0, 20, 20)]
    assert any("margins" in m for m in nesting.validate(P, out, 210, 297, 10, 2))
    other_sheet = [nesting.Placement(0, 0, 0.0, 20, 20), nesting.Placement(1, 1, 0.0, 20, 20)]
    assert nesting.validate(P, other_sheet, 210, 297, 10, 2) == []


def test_oversize_part_raises_and_rotation_rescues_a_long_part():
    with pytest.raises(nesting.OversizePart):
        nesting.nest([box(0, 0, 300, 300)], 210, 297, 10, 2)
    long = box(0, 0, 260, 30)   # fits A4 only turned upright
    with pytest.raises(nesting.OversizePart):
        nesting.nest([long], 210, 297, 10, 2, rotation=False)
    pl = nesting.nest([long], 210, 297, 10, 2)
    assert nesting.validate([long], pl, 210, 297, 10, 2) == []


def test_placement_apply_matches_shapely():
    P = [Polygon([(0, 0), (30, 0), (0, 10)])]
    pl = nesting.nest(P, 100, 100, 5, 1, rotations=8)
    got = pl[0].apply(np.asarray(P[0].exterior.coords))
    assert Polygon(got).symmetric_difference(nesting.placed(P, pl)[0]).area < 1e-9


def test_fit_ratio_turns_a_long_part_to_fit_and_oversize_parts_get_own_sheets():
    long = box(0, 0, 250, 20)                          # fits A4 (190 × 277 usable) only turned upright
    assert nesting.fit_ratio(long, (190, 277), rotation=False, steps=4) == pytest.approx(190 / 250)
    assert nesting.fit_ratio(long, (190, 277), rotation=True, steps=4) == pytest.approx(277 / 250)
    assert nesting.rotation_angles(long, rotation=False) == [0.0]
    assert len(nesting.rotation_angles(long, rotation=True, steps=8)) == 8
    big = box(0, 0, 400, 30)
    too_big = nesting.oversize_parts([long, big], 210, 297, 10, 2)
    assert list(too_big) == [1] and too_big[1] == pytest.approx((400, 30))
    place, sizes, fallback = nesting.sheet_layout([long, big], too_big, 210, 297, 10, 2)
    assert fallback == 0 and sizes[0] == (210, 297) and sizes[1] == pytest.approx((420, 50))
    assert place[0].sheet == 0 and place[1].sheet == 1


def test_oversize_parts_tries_the_turns_the_oversize_split_tests():
    """A 290 × 12 mm strip turned by 5° fits A4's usable 190 × 277 mm at one of 8 turns (the split's
    test, ``fit_ratio`` with ``rotations`` steps) but at none of 4: with ``rotations=8`` it is not oversize."""
    from shapely import affinity

    strip = affinity.rotate(box(0, 0, 290, 12), 5, origin=(0, 0))
    assert nesting.fit_ratio(strip, (190, 277), rotation=True, steps=8) >= 1.0
    assert nesting.fit_ratio(strip, (190, 277), rotation=True, steps=4) < 1.0
    assert list(nesting.oversize_parts([strip], 210, 297, 10, 3, rotations=4)) == [0]
    assert nesting.oversize_parts([strip], 210, 297, 10, 3, rotations=8) == {}


def _sheet_use(P, place, n, W=210, H=297):
    return [sum(P[p].area for p in place if place[p].sheet == s) / (W * H) for s in range(n)]


@pytest.mark.parametrize("free", [False, True])
def test_sparrow_nester_is_valid_deterministic_and_at_least_as_dense(free):
    """Forty concave parts on A4: the spyrrow nester's layout validates, is the same twice (fixed seed,
    evaluation budget), needs no more sheets than the bottom-left placer, and its first sheet holds at
    least as much. With the placer's turns only (free=False) it holds more: 48 % against 46 %; with free
    rotation sparrow's pages of these parts (half of them rectilinear L shapes, which the fixed quarter
    turns suit) hold less than the placer's 46 %, so the placer's sheets are kept."""
    from pipeline.fabrication.sparrow import SparrowBudget

    P = parts(40)
    budget = SparrowBudget(evaluations=500_000)
    kw = dict(method="spyrrow", budget=budget, free_rotation=free)
    place, sizes, info = nesting.nested_layout(P, {}, 210, 297, 10, 2, True, 4, **kw)
    assert info["nester"] == "spyrrow" and info["fallback"] == 0 and info["solves"] >= 1 and info["capped"] == 0
    layout = [place[i] for i in range(len(P))]
    assert nesting.validate(P, layout, 210, 297, 10, 2) == []
    again, _, _ = nesting.nested_layout(P, {}, 210, 297, 10, 2, True, 4, **kw)
    assert again == place
    bl, bl_sizes, bl_info = nesting.nested_layout(P, {}, 210, 297, 10, 2, True, 4, method="bottom_left")
    assert bl_info["nester"] == "bottom_left" and len(sizes) <= len(bl_sizes)
    ours, theirs = _sheet_use(P, place, len(sizes)), _sheet_use(P, bl, len(bl_sizes))
    assert ours[0] >= theirs[0] - 1e-12
    if not free:
        assert info["sparrow_sheets"] >= 1 and ours[0] > 0.47


def test_growing_the_page_puts_straddling_parts_back_on_the_sheet():
    """The forty parts with the placer's turns: cutting the first strip at the sheet's end leaves parts
    out that the sheet can hold.  Four more sparrow runs put some back: the first sheet holds more
    (49.4 % against 48.3 %), the layout still validates and is the same twice, and every run is
    counted."""
    from pipeline.fabrication.sparrow import SparrowBudget

    P = parts(40)
    kw = dict(method="spyrrow", budget=SparrowBudget(evaluations=500_000), free_rotation=False)
    plain, plain_sizes, plain_info = nesting.nested_layout(P, {}, 210, 297, 10, 2, True, 4, **kw)
    grown, sizes, info = nesting.nested_layout(P, {}, 210, 297, 10, 2, True, 4, grow_solves=4, **kw)
    assert plain_info["solves"] == 1 and info["solves"] == 1 + 4 and info["capped"] == 0
    assert nesting.validate(P, [grown[i] for i in range(len(P))], 210, 297, 10, 2) == []
    assert _sheet_use(P, grown, len(sizes))[0] > _sheet_use(P, plain, len(plain_sizes))[0] + 0.005
    again, _, _ = nesting.nested_layout(P, {}, 210, 297, 10, 2, True, 4, grow_solves=4, **kw)
    assert again == grown


def test_a_failing_sparrow_run_leaves_the_page_as_it_was(monkeypatch):
    """When sparrow cannot pack a candidate (it raises), grown_page keeps the page it had and counts no
    run; the nester does not fall back to the bottom-left placer for that."""
    from pipeline.fabrication import sparrow

    def fails(*args, **kwargs):
        raise RuntimeError("no layout")

    monkeypatch.setattr(sparrow, "strip_pack", fails)
    P = parts(6)
    page = [nesting.Placement(0, 0, 0.0, 10.0, 10.0)]
    got, runs = nesting.grown_page(P, page, list(range(6)), 0, 210, 297, 10, 2, {i: None for i in range(6)},
                                   sparrow.SparrowBudget(), 3)
    assert got == page and runs == []


def test_strip_pack_free_rotation_turns_a_part_any_way():
    """A 100 × 4 mm bar in a strip 20 mm high: allowed only 45° it cannot fit (sparrow fails), turned by
    any angle it lies along the strip (width its length plus the separation sparrow keeps at both ends,
    the bar inside the strip)."""
    from pipeline.fabrication.sparrow import SparrowBudget, strip_pack

    bar = [box(0, 0, 100, 4)]
    budget = SparrowBudget(evaluations=50_000, seconds=10)
    with pytest.raises((RuntimeError, ValueError)):
        strip_pack(bar, [0], 20.0, 1.0, {0: [np.pi / 4]}, budget)
    res = strip_pack(bar, [0], 20.0, 1.0, {0: None}, budget)
    ang, tx, ty = res.poses[0]
    g = nesting.affinity.translate(nesting.rotated(bar[0], ang), tx, ty)
    assert 100 - 1e-6 <= res.width <= 100 + 2 * 1.001 + 0.1
    assert box(-1e-6, -1e-6, res.width + 1e-6, 20 + 1e-6).covers(g)


def test_spyrrow_missing_falls_back_to_bottom_left(monkeypatch):
    from pipeline.fabrication import sparrow

    monkeypatch.setattr(sparrow, "available", lambda: False)
    P = parts(10)
    place, sizes, info = nesting.nested_layout(P, {}, 210, 297, 10, 2, method="spyrrow")
    assert info["nester"] == "bottom_left" and info["fallback"] == 1 and "spyrrow" in info["reason"]
    assert nesting.validate(P, [place[i] for i in range(len(P))], 210, 297, 10, 2) == []


def test_fill_sheet_matches_the_first_sheet_of_nest():
    P = parts(40)
    full = nesting.nest(P, 210, 297, 10, 2, rotations=4)
    order = sorted(range(len(P)), key=lambda i: (-P[i].area, i))
    first = nesting.fill_sheet(P, order, 0, 210, 297, 10, 2, rotations=4)
    assert sorted(first, key=lambda p: p.part) == [p for p in full if p.sheet == 0]

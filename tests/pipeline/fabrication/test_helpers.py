"""strokefont, tabs, pieces helpers, drawing dashes, SVG/DXF writers on a hand-made sheet."""

import numpy as np
import pytest
from shapely.geometry import Polygon, box

from pipeline.fabrication.drawing import SheetDrawing, dashed
from pipeline.fabrication.pieces import split_runs
from pipeline.fabrication.strokefont import text_size, text_strokes
from pipeline.fabrication.tabs import clean_union, place_tab, tab_polygon


def test_stroke_text_is_centred_open_polylines_of_the_right_height():
    strokes = text_strokes("12a", 5.0, center=(10, 20))
    pts = np.vstack(strokes)
    assert np.allclose(0.5 * (pts.min(0) + pts.max(0)), [10, 20])
    assert np.ptp(pts[:, 1]) == pytest.approx(5.0, rel=0.3)
    w, h = text_size("12a", 5.0)
    assert np.ptp(pts[:, 0]) == pytest.approx(w, rel=1e-9)
    turned = np.vstack(text_strokes("12a", 5.0, center=(0, 0), angle=np.pi / 2))
    assert np.ptp(turned[:, 1]) == pytest.approx(w, rel=1e-9)


def test_tab_is_outside_on_the_right_and_tapered():
    pts = np.array([[0.0, 0.0], [10.0, 0.0]])   # piece above: on the left of this direction
    piece = box(0, 0, 10, 10)
    tab = tab_polygon(pts, 2.0, 45)
    assert tab.is_valid and tab.bounds[1] == pytest.approx(-2.0)
    assert tab.intersection(piece).area == 0
    assert tab.area == pytest.approx((10 + 6) / 2 * 2)
    short = tab_polygon(np.array([[0.0, 0.0], [3.0, 0.0]]), 5.0, 45)   # height ≤ chord / 3
    assert short.bounds[1] == pytest.approx(-1.0)


def test_tab_shrinks_or_gives_up_when_blocked():
    pts = np.array([[0.0, 0.0], [10.0, 0.0]])
    owner = box(0, 0, 10, 10).union(box(0, -20, 10, -1.5))    # something 1.5 mm below the edge
    tab = place_tab(pts, owner, 2.0, 45)
    assert tab is not None and tab.bounds[1] >= -1.5 + 1e-9
    blocked = box(0, 0, 10, 10).union(box(0, -20, 10, -0.01))
    assert place_tab(pts, blocked, 2.0, 45, shrink=(1.0, 0.6)) is None


def test_clean_union_closes_round_off_slivers():
    a = box(0, 0, 10, 10)
    tab = Polygon([(0, -1e-9), (10, -1e-9), (8, -2), (2, -2)])   # base a hair below the outline
    out = clean_union([a, tab], 1e-4)
    assert len(out) == 1 and out[0].area == pytest.approx(100 + 16, rel=1e-6)
    assert len(out[0].interiors) == 0
    assert Polygon(out[0].exterior).hausdorff_distance(a.union(tab)) <= 1e-3


def test_split_runs_douglas_peucker():
    zig = np.array([[0, 0], [1, 0.1], [2, 0], [3, 0.1], [4, 0], [4, 5]], dtype=float)
    assert split_runs(zig, 0.5) == [(0, 4), (4, 5)]
    assert len(split_runs(zig, 0.01)) == 5


def test_dashes_are_short_and_cover_the_line():
    line = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    parts = dashed(line, 3.0, 1.5)   # dashes start at 0, 4.5, 9, 13.5, 18
    lens = [np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)) for p in parts]
    assert max(lens) <= 3 + 1e-12 and sum(lens) == pytest.approx(14.0)
    assert any(len(p) == 3 for p in parts)    # a dash follows the corner


def test_writers_on_a_hand_made_sheet(tmp_path):
    from ezdxf import recover

    from pipeline.fabrication.dxf import write_dxf
    from pipeline.fabrication.svg import write_svg

    d = SheetDrawing(100, 50, cut=[np.array([[10, 10], [30, 10], [30, 30]], float)],
                     mountain=[np.array([[10, 10], [30, 30]], float)], valley=[np.array([[40, 10], [45, 20]], float)],
                     label=text_strokes("7", 3, (20, 15)))
    write_dxf(d, tmp_path / "a.dxf")
    doc, aud = recover.readfile(str(tmp_path / "a.dxf"))
    assert not aud.has_errors and doc.header["$INSUNITS"] == 4
    cut = [e for e in doc.modelspace() if e.dxf.layer == "CUT"]
    assert len(cut) == 1 and cut[0].closed and cut[0].dxf.color == 1
    assert [e.dxf.linetype for e in doc.modelspace() if e.dxf.layer == "SCORE_VALLEY"] == ["DASHED"]
    write_svg(d, tmp_path / "a.svg")
    text = (tmp_path / "a.svg").read_text()
    assert 'width="100.000mm"' in text and "<polygon" in text and 'stroke-dasharray' in text


def test_run_letters_and_readable_text_angles():
    from pipeline.fabrication.labels import letters, readable_angle

    assert [letters(m) for m in (0, 1, 25, 26, 27, 701, 702)] == ["a", "b", "z", "aa", "ab", "zz", "aaa"]
    for a in np.linspace(-3 * np.pi, 3 * np.pi, 37):
        r = readable_angle(a)
        assert -np.pi / 2 - 1e-12 <= r <= np.pi / 2 + 1e-12
        assert np.isclose(np.sin(2 * r), np.sin(2 * a)) and np.isclose(np.cos(2 * r), np.cos(2 * a))

"""drawing, svg, dxf: plotter conventions — CUT last and inner contours before the contour holding
them (in the SheetDrawing, the SVG and the DXF), closed CUT polygons, registration marks in the corners
(filled, on their own layer), joined-seam scores split by fold direction."""

import xml.etree.ElementTree as ET

import numpy as np
from ezdxf import recover
from shapely.geometry import Polygon, box

from pipeline.fabrication.drawing import (LAYERS, SheetDrawing, cut_order, joined_seam_scores,
                                          registration_marks)
from pipeline.fabrication.dxf import write_dxf
from pipeline.fabrication.pieces import Piece
from pipeline.fabrication.svg import write_svg


def square(x0, y0, s):
    return np.array([[x0, y0], [x0 + s, y0], [x0 + s, y0 + s], [x0, y0 + s]], dtype=float)


def nested_contours():
    """An outer piece with a hole, a small piece inside that hole, and a piece beside: outer first."""
    return [square(20, 20, 100), square(40, 40, 60)[::-1], square(60, 60, 10), square(130, 20, 30)]


def test_cut_order_puts_inner_contours_first():
    c = nested_contours()
    order = cut_order(c)
    assert order == [2, 1, 0, 3]             # inside the hole (depth 2), the hole (1), then the outlines
    pos = {i: k for k, i in enumerate(order)}
    polys = [Polygon(x) for x in c]
    for i in range(len(c)):
        for j in range(len(c)):
            if i != j and polys[j].contains(polys[i]):
                assert pos[i] < pos[j]
    assert cut_order(c[:1]) == [0] and cut_order([]) == []


def _svg_cut_polygons(path):
    root = ET.parse(path).getroot()
    groups = [g for g in root if g.tag.endswith("g")]
    cut = next(g for g in groups if g.get("id") == "CUT")
    H = float(root.get("viewBox").split()[3])
    polys = [np.array([[float(v) for v in p.split(",")] for p in e.get("points").split()]) for e in cut]
    return groups, cut, [Polygon(np.column_stack([P[:, 0], H - P[:, 1]])) for P in polys]


def test_svg_and_dxf_cut_last_inner_first_closed(tmp_path):
    c = nested_contours()
    d = SheetDrawing(210, 297, cut=[c[i] for i in cut_order(c)], mountain=[np.array([[30.0, 30], [50, 30]])],
                     label=[np.array([[25.0, 25], [27, 27]])], marks=registration_marks(210, 297, 4, 5))
    write_svg(d, tmp_path / "s.svg")
    groups, cut, polys = _svg_cut_polygons(tmp_path / "s.svg")
    assert groups[-1].get("id") == "CUT"                                   # cut after everything drawn
    assert all(e.tag.endswith("polygon") for e in cut)                    # closed paths
    for i, p in enumerate(polys):                                  # no contour cut before one it holds
        assert not any(p.contains(q) for q in polys[i + 1:])
    assert polys[0].equals(Polygon(c[2])) and polys[-2].equals(Polygon(c[0]))
    write_dxf(d, tmp_path / "s.dxf")
    doc, auditor = recover.readfile(str(tmp_path / "s.dxf"))
    assert not auditor.has_errors
    ents = [e for e in doc.modelspace() if e.dxftype() == "LWPOLYLINE"]
    layers = [e.dxf.layer for e in ents]
    first_cut = layers.index("CUT")
    assert set(layers[first_cut:]) == {"CUT"}                              # CUT entities last
    cut_polys = [Polygon([p[:2] for p in e.get_points("xy")]) for e in ents if e.dxf.layer == "CUT"]
    assert all(e.closed for e in ents if e.dxf.layer == "CUT")
    for i, p in enumerate(cut_polys):
        assert not any(p.contains(q) for q in cut_polys[i + 1:])
    hatches = [e for e in doc.modelspace() if e.dxftype() == "HATCH"]
    assert len(hatches) == 3 and {h.dxf.layer for h in hatches} == {"REGISTRATION"}   # printed solid


def test_registration_marks_sit_in_the_corners_inside_the_margin(tmp_path):
    W, H, inset, size, margin = 210.0, 297.0, 4.0, 5.0, 10.0
    marks = [Polygon(m) for m in registration_marks(W, H, inset, size)]
    assert len(marks) == 3 and all(m.is_valid and m.exterior.is_ccw for m in marks)
    sq, top_right, bottom_left = marks
    assert sq.equals(box(inset, H - inset - size, inset + size, H - inset))
    assert top_right.bounds == (W - inset - 20, H - inset - 20, W - inset, H - inset)
    assert bottom_left.bounds == (inset, inset, inset + 20, inset + 20)
    usable = box(margin, margin, W - margin, H - margin)
    assert all(m.intersection(usable).area == 0 for m in marks)           # never under a piece
    d = SheetDrawing(W, H, marks=registration_marks(W, H, inset, size))
    write_svg(d, tmp_path / "m.svg")
    root = ET.parse(tmp_path / "m.svg").getroot()
    g = next(g for g in root if g.get("id") == "REGISTRATION")
    assert len(g) == 3 and g.get("fill") == LAYERS["REGISTRATION"][1] and g.get("stroke") == "none"


def test_joined_seam_scores_follow_the_fold_direction():
    outline = np.array([[0, 0], [1, 0], [2, 0], [3, 0], [4, 0], [4, 1], [0, 1]], dtype=float)
    pc = Piece(index=0, outline=outline, rows=np.arange(7),
               edge_dihedral=np.array([0.3, 0.2, 0.0, -0.4, 0, 0, 0]))
    out = joined_seam_scores(pc, [0, 1, 2, 3], np.radians(0.05))
    assert [(len(p), np.sign(a)) for p, a in out] == [(3, 1.0), (2, -1.0)]   # edges 0-1 mountain, 3 valley
    assert np.allclose(out[0][0], outline[:3]) and np.allclose(out[1][0], outline[3:5])

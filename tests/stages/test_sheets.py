"""sheets stage: DXF read-back (units, layers, colours, closed outlines, areas, no crossings, margins),
fidelity to the flattened pieces, glued lengths measured in the DXF, edge IDs, tab options, kerf,
nesting onto several sheets, oversize pieces, R12 fallback, SVG/PDF/PNG, determinism, and a
third-party converter when one is installed."""

import json
import shutil
import subprocess
import xml.etree.ElementTree as ET
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import shapely
import shapely.ops
from shapely.geometry import MultiLineString, Polygon

from pipeline.artifacts import MeshArtifact, load_artifact
from pipeline.engine import StageContext
from pipeline.errors import ConfigError
from tests.pipeline.geometry.test_bff import apply_cut, capped_prism, cut_cylinder

from ezdxf import recover
from stages import flatten, sheets


def _flat(V, F, src, **cfg):
    cut = MeshArtifact(V=V, F=F, vertex_fields={"source_vertex": np.asarray(src, dtype=np.int64)})
    return flatten.run({"cut": cut}, flatten.Config(**cfg), StageContext(workdir=Path("/nonexistent"), quiet=True))


@pytest.fixture(scope="module")
def prism():
    return _flat(*apply_cut(*capped_prism()))


@pytest.fixture(scope="module")
def cylinder():
    return _flat(*cut_cylinder())


@pytest.fixture(scope="module")
def many():
    """Six disjoint cut cylinders and prisms of different sizes: six pieces in one flatten artifact."""
    Vs, Fs, n = [], [], 0
    shapes = [cut_cylinder(r=0.5 + 0.1 * i, h=1.0 + 0.2 * i) for i in range(3)] + \
             [apply_cut(*capped_prism(nsides=5 + i, r=0.6 + 0.1 * i)) for i in range(3)]
    for i, (V, F, src) in enumerate(shapes):
        Vs.append(V + [4.0 * i, 0, 0])
        Fs.append(F + n)
        n += len(V)
    src, m = [], 0
    for (V, F, s) in shapes:
        src.append(np.asarray(s) + m)
        m += int(np.asarray(s).max()) + 1
    return _flat(np.vstack(Vs), np.vstack(Fs), np.concatenate(src))


def run(art, tmp_path, **cfg):
    out = tmp_path / "files"
    out.mkdir(parents=True, exist_ok=True)
    res = sheets.run({"flatten": art}, sheets.Config(**cfg), StageContext(workdir=out, quiet=True))
    return res, out, json.loads((out / "sheets.json").read_text())


def read_dxf(path):
    doc, auditor = recover.readfile(str(path))
    assert not auditor.has_errors, [str(e) for e in auditor.errors]
    return doc


def entities(doc, layer):
    return [e for e in doc.modelspace() if e.dxf.layer == layer]


def points(e):
    if e.dxftype() == "LWPOLYLINE":
        return np.array([p[:2] for p in e.get_points("xy")])
    return np.array([tuple(v.dxf.location)[:2] for v in e.vertices])


def cut_polygons(doc):
    return [Polygon(points(e)) for e in entities(doc, "CUT")]


def placed_outline(art, js, p, k):
    """The flattened piece p's loop, scaled and placed as sheets.json says."""
    uv = art.vertex_fields["uv"] * k
    be, off = art.arrays["boundary_edges"], art.arrays["loop_offsets"]
    loop = uv[be[off[p]:off[p + 1], 0]]
    loop = loop - loop.min(axis=0)
    pl = js["pieces"][p]
    c, s = np.cos(pl["angle_rad"]), np.sin(pl["angle_rad"])
    return loop @ np.array([[c, s], [-s, c]]) + pl["offset_mm"]


# ----------------------------------------------------------------------------- DXF contract


def test_dxf_header_layers_colours_and_closed_outlines(prism, tmp_path):
    res, out, js = run(prism, tmp_path, scale={"fit": 60})
    files = sorted((out / "sheets").glob("sheet-*.dxf"))
    assert len(files) == res.metrics["sheets"] == 1
    doc = read_dxf(files[0])
    assert doc.dxfversion == "AC1015"  # R2000
    assert doc.header["$INSUNITS"] == 4 and doc.header["$MEASUREMENT"] == 1
    colours = {"CUT": 1, "SCORE_MOUNTAIN": 5, "SCORE_VALLEY": 5, "TAB_FOLD": 5, "LABEL": 3}
    for name, aci in colours.items():
        assert doc.layers.get(name).dxf.color == aci
    assert doc.layers.get("SCORE_MOUNTAIN").dxf.linetype != doc.layers.get("SCORE_VALLEY").dxf.linetype
    assert doc.layers.get("SHEET").dxf.plot == 0
    types = Counter(e.dxftype() for e in doc.modelspace())
    assert set(types) == {"LWPOLYLINE"}, types   # no SPLINE, no TEXT: everything is polylines
    for e in doc.modelspace():
        assert e.dxf.layer in colours or e.dxf.layer == "SHEET"
        if e.dxf.layer in colours:
            assert e.dxf.color == colours[e.dxf.layer]      # colour on the entity too (lasers map by colour)
    cuts = entities(doc, "CUT")
    assert cuts and all(e.closed for e in cuts)
    assert entities(doc, "SCORE_MOUNTAIN") and entities(doc, "TAB_FOLD") and entities(doc, "LABEL")
    sheet = entities(doc, "SHEET")
    assert len(sheet) == 1 and sheet[0].closed
    assert np.allclose(np.ptp(points(sheet[0]), axis=0), [210, 297])


def test_cut_area_is_pieces_plus_tabs_inside_margins_without_crossings(prism, tmp_path):
    res, out, js = run(prism, tmp_path, scale={"fit": 60}, margin=12.0)
    doc = read_dxf(out / "sheets" / "sheet-01.dxf")
    polys = cut_polygons(doc)
    assert all(p.is_valid for p in polys)       # every contour simple: no tab overlaps its piece
    for i in range(len(polys)):                 # no two CUT contours intersect
        for j in range(i + 1, len(polys)):
            assert not polys[i].exterior.intersects(polys[j].exterior)
    k = res.metrics["mm_per_unit"]
    piece_area = sum(Polygon(placed_outline(prism, js, p, k)).area for p in range(int(res.metrics["pieces"])))
    tab_area = sum(p["tab_area_mm2"] for p in js["pieces"])
    assert res.metrics["tabs"] > 0 and tab_area > 0
    union = shapely.unary_union(polys).area
    assert abs(union - (piece_area + tab_area)) <= 1e-3 * (piece_area + tab_area)
    inner = shapely.box(12 - 1e-6, 12 - 1e-6, 210 - 12 + 1e-6, 297 - 12 + 1e-6)
    assert all(inner.covers(p) for p in polys)


def test_scale_fit_longest_axis_gives_real_size(prism, tmp_path):
    res, out, js = run(prism, tmp_path, scale={"fit": 60})
    assert res.metrics["mm_per_unit"] == pytest.approx(60 / np.ptp(prism.V, axis=0).max(), rel=1e-9)
    res2, _, _ = run(prism, tmp_path / "b", scale={"factor": 25.0})
    assert res2.metrics["mm_per_unit"] == 25.0


@pytest.mark.parametrize("shape", ["prism", "many"])
def test_outline_fidelity_without_tabs(request, tmp_path, shape):
    """Measured in the DXF: each CUT contour is its flattened piece at scale (Hausdorff ≤ 0.01 mm)."""
    art = request.getfixturevalue(shape)
    res, out, js = run(art, tmp_path, scale={"factor": 30.0}, tabs=False, sheet="A3")
    assert res.metrics["tabs"] == 0
    docs = {int(f.stem.split("-")[1]): read_dxf(f) for f in (out / "sheets").glob("sheet-*.dxf")}
    k = res.metrics["mm_per_unit"]
    for p in range(int(res.metrics["pieces"])):
        ref = Polygon(placed_outline(art, js, p, k))
        polys = cut_polygons(docs[js["pieces"][p]["sheet"]])
        got = min(polys, key=lambda g: g.symmetric_difference(ref).area)
        assert got.exterior.hausdorff_distance(ref.exterior) <= 0.01
    doc = docs[1]
    assert not entities(doc, "TAB_FOLD") and (not entities(doc, "SCORE_MOUNTAIN") or all(  # no tab joints:
        len(points(e)) == 2 for e in entities(doc, "SCORE_MOUNTAIN")))                  # only crease scores remain


def test_outline_fidelity_with_tabs(prism, tmp_path):
    """With tabs every outline point lies on the DXF's CUT or tab-joint lines and the piece is inside."""
    res, out, js = run(prism, tmp_path, scale={"fit": 60})
    doc = read_dxf(out / "sheets" / "sheet-01.dxf")
    lines = MultiLineString([np.vstack([points(e), points(e)[:1]]) if e.closed else points(e)
                             for e in entities(doc, "CUT") + entities(doc, "TAB_FOLD")])
    cut = shapely.unary_union(cut_polygons(doc))
    k = res.metrics["mm_per_unit"]
    for p in range(int(res.metrics["pieces"])):
        ref = placed_outline(prism, js, p, k)
        assert max(lines.distance(shapely.Point(q)) for q in ref) <= 0.01
        assert Polygon(ref).difference(cut).area <= 1e-6 * Polygon(ref).area


@pytest.mark.parametrize("shape", ["cylinder", "many"])
@pytest.mark.parametrize("tabs", [True, False])
def test_glued_lengths_agree_in_the_dxf(request, tmp_path, tabs, shape):
    art = request.getfixturevalue(shape)
    res, out, js = run(art, tmp_path, scale={"factor": 30.0}, tabs=tabs, sheet="A3")
    docs = {int(f.stem.split("-")[1]): read_dxf(f) for f in (out / "sheets").glob("sheet-*.dxf")}
    lines = {s: MultiLineString([np.vstack([points(e), points(e)[:1]]) if e.closed else points(e)
                                 for e in d.modelspace() if e.dxf.layer in ("CUT", "TAB_FOLD")])
             for s, d in docs.items()}
    assert js["seams"]
    for seam in js["seams"]:
        lengths = []
        for side in seam["sides"]:
            pts = [shapely.Point(q) for q in side["points"]]
            ml = lines[side["sheet"]]
            proj = np.array([shapely.ops.nearest_points(ml, q)[0].coords[0] for q in pts])
            assert np.max(np.linalg.norm(proj - np.array(side["points"]), axis=1)) <= 0.01
            lengths.append(np.sum(np.linalg.norm(np.diff(proj, axis=0), axis=1)))
        assert abs(lengths[0] - lengths[1]) <= 0.01, seam["id"]


def test_edge_ids_appear_exactly_twice(prism, tmp_path):
    res, out, js = run(prism, tmp_path, scale={"fit": 60})
    ids = Counter(lab["text"] for lab in js["labels"] if "seam" in lab)
    assert ids and set(ids.values()) == {2}
    assert len(ids) == len({s["seam"] for s in js["seams"] if not s["closed_slit"]})  # one ID per seam
    assert set(ids) == {str(s["seam"]) for s in js["seams"] if not s["closed_slit"]}
    pieces = Counter(lab["text"] for lab in js["labels"] if "seam" not in lab)
    assert set(pieces.values()) == {1} and len(pieces) == res.metrics["pieces"]
    doc = read_dxf(out / "sheets" / "sheet-01.dxf")
    assert all(not e.closed for e in entities(doc, "LABEL"))   # single strokes, never filled shapes
    assert not any(e.dxftype() in ("TEXT", "MTEXT") for e in doc.modelspace())


def test_tabs_touch_each_seam_on_one_side_only(prism, tmp_path):
    res, out, js = run(prism, tmp_path, scale={"fit": 60})
    assert res.metrics["tabs"] == sum(s["tab_side"] is not None for s in js["seams"])
    assert res.metrics["tabs_dropped"] == sum(s["tab_side"] is None and not s["closed_slit"] for s in js["seams"])


def test_kerf_offsets_outlines_outwards(prism, tmp_path):
    base, out0, _ = run(prism, tmp_path / "a", scale={"fit": 60}, tabs=False)
    kerf, out1, _ = run(prism, tmp_path / "b", scale={"fit": 60}, tabs=False, kerf=0.2, gap=3.0)
    a0 = cut_polygons(read_dxf(out0 / "sheets" / "sheet-01.dxf"))
    a1 = cut_polygons(read_dxf(out1 / "sheets" / "sheet-01.dxf"))
    A0, A1 = sum(p.area for p in a0), sum(p.area for p in a1)
    L0 = sum(p.exterior.length for p in a0)
    assert A1 - A0 == pytest.approx(0.1 * L0, rel=0.05)
    with pytest.raises(ValueError, match="kerf"):
        sheets.Config(kerf=0.5, gap=0.2)


@pytest.mark.parametrize("method, height", [("bottom_left", 120), ("spyrrow", 100)])
def test_several_sheets_are_valid_layouts(many, tmp_path, method, height):
    """Six pieces on small custom sheets: as many sheets as needed, each layout inside the margins with
    the gap between parts, measured in the DXF files (sparrow packs the six onto one 200 × 120 sheet,
    so it gets a lower one)."""
    res, out, js = run(many, tmp_path, scale={"factor": 16.0}, sheet="custom", sheet_width=200, sheet_height=height,
                       margin=5, gap=2, nesting={"method": method})
    assert res.metrics["pieces"] == 6 and res.metrics["sheets"] >= 2 and res.metrics["fallback_layout"] == 0
    assert js["nesting"]["nester"] == method
    assert res.metrics["sheets"] == len(list((out / "sheets").glob("sheet-*.dxf")))
    for f in (out / "sheets").glob("sheet-*.dxf"):
        polys = cut_polygons(read_dxf(f))
        inner = shapely.box(5 - 1e-6, 5 - 1e-6, 195 + 1e-6, height - 5 + 1e-6)
        assert all(inner.covers(p) for p in polys)
        for i in range(len(polys)):
            for j in range(i + 1, len(polys)):
                assert polys[i].distance(polys[j]) >= 2 - 1e-6


def test_oversize_piece_is_reported_or_gets_its_own_sheet(prism, tmp_path):
    with pytest.raises(ConfigError, match="does not fit"):
        run(prism, tmp_path / "a", scale={"fit": 400}, oversize="error")
    res, out, js = run(prism, tmp_path / "b", scale={"fit": 400}, oversize="own_sheet")
    assert res.metrics["oversize_pieces"] == 1
    w, h = js["sheet_sizes"][0]
    assert w > 210 and h > 297 - 1e-9 or w > 297


def test_oversize_shrink_scales_the_model_down_to_fit(prism, tmp_path):
    res, out, js = run(prism, tmp_path, scale={"fit": 400}, oversize="shrink")
    m = res.metrics
    assert m["oversize_pieces"] == 0 and m["sheets"] == 1 and 0.05 < m["scale_shrink"] < 1
    assert m["mm_per_unit"] == pytest.approx(js["mm_per_unit_requested"] * m["scale_shrink"])
    doc = read_dxf(out / "sheets" / "sheet-01.dxf")
    inner = shapely.box(10 - 1e-6, 10 - 1e-6, 200 + 1e-6, 287 + 1e-6)
    assert all(inner.covers(p) for p in cut_polygons(doc))


def test_r12_fallback_notes_units(prism, tmp_path):
    res, out, js = run(prism, tmp_path, scale={"fit": 60}, dxf_version="R12")
    doc = read_dxf(out / "sheets" / "sheet-01.dxf")
    assert doc.dxfversion == "AC1009"
    notes = [e for e in doc.modelspace() if e.dxf.layer == "NOTES"]
    assert notes and "millimetres" in notes[0].dxf.text
    cuts = entities(doc, "CUT")
    assert cuts and all(e.dxftype() == "POLYLINE" and e.is_closed and e.dxf.color == 1 for e in cuts)


def test_dashed_folds_are_physically_dashed(prism, tmp_path):
    res, out, js = run(prism, tmp_path, scale={"fit": 60}, dashed_folds=True, dash=3.0, dash_gap=2.0)
    doc = read_dxf(out / "sheets" / "sheet-01.dxf")
    scores = entities(doc, "SCORE_MOUNTAIN") + entities(doc, "SCORE_VALLEY")
    assert scores
    lengths = [np.sum(np.linalg.norm(np.diff(points(e), axis=0), axis=1)) for e in scores]
    assert max(lengths) <= 3.0 + 1e-9


def test_svg_pdf_png_and_json(prism, tmp_path):
    res, out, js = run(prism, tmp_path, scale={"fit": 60})
    svg = ET.parse(out / "sheets" / "sheet-01.svg").getroot()
    assert svg.get("width") == "210.000mm" and svg.get("height") == "297.000mm"
    groups = {g.get("id"): g for g in svg if g.tag.endswith("g")}
    assert groups["CUT"].get("stroke") == "#ff0000" and len(groups["CUT"]) == len(
        entities(read_dxf(out / "sheets" / "sheet-01.dxf"), "CUT"))
    pdf = (out / "sheets.pdf").read_bytes()
    import re
    pages = len(re.findall(rb"/Type\s*/Page(?![a-zA-Z])", pdf))
    assert pdf.startswith(b"%PDF") and pages == res.metrics["sheets"] + 1   # every sheet + assembly page
    box = [float(v) for v in re.search(rb"/MediaBox\s*\[([^\]]*)\]", pdf).group(1).split()]
    assert box[2:] == pytest.approx([210 / 25.4 * 72, 297 / 25.4 * 72], abs=0.5)   # real size: A4 in points
    assert (out / "sheets" / "sheet-01.png").stat().st_size > 1000
    assert {p["sheet"] for p in js["pieces"]} == {1} and js["units"] == "mm"
    sheets.preview(res, tmp_path / "preview.png")
    assert (tmp_path / "preview.png").stat().st_size > 1000


def test_deterministic_bytes(prism, tmp_path):
    _, a, _ = run(prism, tmp_path / "a", scale={"fit": 60})
    _, b, _ = run(prism, tmp_path / "b", scale={"fit": 60})
    for name in ["sheets/sheet-01.dxf", "sheets/sheet-01.svg", "sheets.json", "sheets.pdf"]:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


def test_artifact_round_trip(prism, tmp_path):
    res, _, _ = run(prism, tmp_path, scale={"fit": 60})
    res.save(tmp_path / "art")
    assert MeshArtifact.load(tmp_path / "art").equals(res)
    assert res.face_fields["sheet"].max() + 1 == res.metrics["sheets"]


def _pdf_streams(pdf: bytes) -> list[bytes]:
    import re
    import zlib

    out = []
    for m in re.finditer(rb"stream\r?\n(.*?)endstream", pdf, re.S):
        try:
            out.append(zlib.decompress(m.group(1)))
        except zlib.error:
            out.append(m.group(1))
    return out


def _pdf_line_tos(pdf: bytes) -> int:
    import re

    return sum(len(re.findall(rb"\sl\s", s)) for s in _pdf_streams(pdf))


def _librecad_pdf(dxf: Path, folder: Path) -> bytes:
    """LibreCAD's own DXF reader and printer at 1:1; it writes <stem>.pdf into the working directory."""
    import os

    folder.mkdir(parents=True, exist_ok=True)
    shutil.copy(dxf, folder / dxf.name)
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen")
    subprocess.run(["librecad", "dxf2pdf", "-s", "1", dxf.name], cwd=folder, env=env, check=True, timeout=180,
                   capture_output=True)
    return (folder / dxf.with_suffix(".pdf").name).read_bytes()


@pytest.mark.skipif(shutil.which("librecad") is None, reason="LibreCAD (Debian package librecad) not installed")
@pytest.mark.parametrize("version", ["R2000", "R12"])
def test_librecad_reads_and_prints_the_dxf(prism, tmp_path, version):
    """A program we did not write opens the DXF: LibreCAD's dxf2pdf prints it, and the page carries the
    drawing (far more content than the same sheet with nothing on it but its border)."""
    import re

    from pipeline.fabrication.drawing import SheetDrawing
    from pipeline.fabrication.dxf import write_dxf

    _, out, _ = run(prism, tmp_path, scale={"fit": 60}, dxf_version=version)
    pdf = _librecad_pdf(out / "sheets" / "sheet-01.dxf", tmp_path / "lc")
    write_dxf(SheetDrawing(210, 297), tmp_path / "empty.dxf", version)
    empty = _librecad_pdf(tmp_path / "empty.dxf", tmp_path / "lc0")
    assert pdf.startswith(b"%PDF")
    box = [float(v) for v in re.search(rb"/MediaBox\s*\[([^\]]*)\]", pdf).group(1).split()]
    assert box[2] > 500 and box[3] > 500          # a real paper page in points
    # LibreCAD strokes every polyline segment as its own line-to in the page stream: the printed page
    # must carry at least every CUT segment, in red, and far more than the empty sheet's border
    doc = read_dxf(out / "sheets" / "sheet-01.dxf")
    cut_segments = sum(len(points(e)) for e in entities(doc, "CUT"))
    drawn, drawn_empty = _pdf_line_tos(pdf), _pdf_line_tos(empty)
    assert drawn >= cut_segments > 0 and drawn > drawn_empty + cut_segments
    assert b"1 0 0 SCN" in b"".join(_pdf_streams(pdf))   # the CUT layer's red


@pytest.mark.skipif(shutil.which("inkscape") is None, reason="Inkscape (Debian package inkscape) not installed")
def test_inkscape_reads_the_svg_at_true_size_with_every_cut_path(prism, tmp_path):
    """Inkscape, a real SVG consumer, opens the sheet: it finds every CUT polygon, and the bounding box
    it computes for each (in px at 96 per inch) is ours in millimetres, widened by half the stroke."""
    _, out, _ = run(prism, tmp_path, scale={"fit": 60})
    svg = out / "sheets" / "sheet-01.svg"
    root = ET.parse(svg).getroot()
    cut = next(g for g in root.iter() if g.get("id") == "CUT")
    stroke = float(cut.get("stroke-width"))
    ours = []
    for poly in cut:
        P = np.array([[float(v) for v in pt.split(",")] for pt in poly.get("points").split()])
        ours.append((P[:, 0].min(), P[:, 1].min(), P[:, 0].max() - P[:, 0].min(), P[:, 1].max() - P[:, 1].min()))
    assert root.get("width").endswith("mm") and float(root.get("width")[:-2]) == float(root.get("viewBox").split()[2])
    query = subprocess.run(["inkscape", "--query-all", str(svg)], capture_output=True, text=True, timeout=180, check=True)
    rows = [line.split(",") for line in query.stdout.splitlines() if line.count(",") == 4]
    layers = set(sheets.LAYER_NAMES) | {"SHEET"}
    start = next(i for i, r in enumerate(rows) if r[0] == "CUT") + 1
    inside = []
    for r in rows[start:]:
        if r[0] in layers:
            break
        inside.append([float(v) * 25.4 / 96.0 for v in r[1:]])
    assert len(inside) == len(ours) > 0
    for (x, y, w, h), (ix, iy, iw, ih) in zip(ours, inside):
        assert abs(ix - (x - stroke / 2)) < 0.01 and abs(iw - (w + stroke)) < 0.01
        assert abs(iy - (y - stroke / 2)) < 0.01 and abs(ih - (h + stroke)) < 0.01


@pytest.mark.parametrize("name", ["sheets_plotter.yaml", "sheets_laser.yaml"])
def test_shipped_sheets_configs_validate(name):
    from pipeline.config import load_run_config
    from pipeline.engine import discover_stages

    models = {n: s.config_model for n, s in discover_stages().items()}
    root = Path(__file__).resolve().parents[2]
    cfg = load_run_config(root / "configs" / name, models)
    assert isinstance(cfg.stages["sheets"], sheets.Config)


def test_sheet_border_can_be_left_out(prism, tmp_path):
    _, out, _ = run(prism, tmp_path, scale={"fit": 60}, sheet_border=False)
    doc = read_dxf(out / "sheets" / "sheet-01.dxf")
    assert not entities(doc, "SHEET") and entities(doc, "CUT")


@pytest.fixture(scope="module")
def spot_run(bundled_run):
    """`devfab run` on the bundled example (the default config): the session's run folder."""
    return bundled_run


def test_bundled_example_sheets_can_be_cut(spot_run):
    """The default run's sheets: readable mm DXFs, disjoint closed contours inside the margins, every
    ID twice, glued runs of simple pieces equally long in the DXF, ≥ 50 % of every full sheet used."""
    files = spot_run / "sheets" / "files"
    js = json.loads((files / "sheets.json").read_text())
    m = js["margin"]
    lines = {}
    for s, (W, H) in enumerate(js["sheet_sizes"], start=1):
        doc = read_dxf(files / "sheets" / f"sheet-{s:02d}.dxf")
        assert doc.header["$INSUNITS"] == 4
        polys = cut_polygons(doc)
        assert polys and all(e.closed for e in entities(doc, "CUT")) and all(p.is_valid for p in polys)
        inner = shapely.box(m - 1e-6, m - 1e-6, W - m + 1e-6, H - m + 1e-6)
        assert all(inner.covers(p) for p in polys)
        tree = shapely.STRtree([p.exterior for p in polys])
        for i, p in enumerate(polys):
            assert all(j == i for j in tree.query(p.exterior, predicate="intersects"))
        lines[s] = MultiLineString([np.vstack([points(e), points(e)[:1]]) if e.closed else points(e)
                                    for e in doc.modelspace() if e.dxf.layer in ("CUT", "TAB_FOLD")])
    ids = Counter(lab["text"] for lab in js["labels"] if "seam" in lab)
    assert ids and set(ids.values()) == {2}
    # runs of pieces whose outline does not cross or cover itself; touching itself at a point (a slit
    # tip) is allowed: whether two copies of a tip vertex meet exactly or 1e-14 mm apart is round-off
    simple = {p["piece"] for p in js["pieces"] if not p["outline_overlaps"]}
    checked = 0
    for seam in js["seams"]:
        if seam["closed_slit"] or not all(side["piece"] in simple for side in seam["sides"]):
            continue
        lengths = []
        a, b = (np.array(side["points"]) for side in seam["sides"])
        joined = np.linalg.norm(a - b[::-1], axis=1) < 1e-3   # slit tip: both copies are one paper point
        for side, own in zip(seam["sides"], (joined, joined[::-1])):
            ml = lines[side["sheet"]]
            proj = np.array([shapely.ops.nearest_points(ml, shapely.Point(q))[0].coords[0] for q in side["points"]])
            off = np.linalg.norm(proj - np.array(side["points"]), axis=1)
            assert np.max(off[~own], initial=0.0) <= 0.01
            lengths.append(np.sum(np.linalg.norm(np.diff(proj, axis=0), axis=1)))
        assert abs(lengths[0] - lengths[1]) <= 0.01
        checked += 1
    assert checked > 0.5 * len(js["seams"])
    assert all(u >= 0.5 for u in js["utilisation_per_sheet"][:-1]), js["utilisation_per_sheet"]
    # scores only where the paper is folded, measured in the DXF files: the score lines are the creases
    # of the net (folds above crease_deg = 20°, from the flatten artifact), to within the stretch limit
    # (plane against 3-D lengths). Their share of the cut length was 0.32 with 36 pieces; with pieces
    # joined at creases up to 90° (folded there instead of glued) it is higher, the cut being shorter;
    # it was 1.9 when every 5° bend and the tab joints were scored.
    score = cut = 0.0
    for s in range(1, len(js["sheet_sizes"]) + 1):
        doc = read_dxf(files / "sheets" / f"sheet-{s:02d}.dxf")
        for e in doc.modelspace():
            if e.dxf.layer in ("CUT", "SCORE_MOUNTAIN", "SCORE_VALLEY"):
                P = np.vstack([points(e), points(e)[:1]]) if e.closed else points(e)
                length = np.sum(np.linalg.norm(np.diff(P, axis=0), axis=1))
                cut, score = (cut + length, score) if e.dxf.layer == "CUT" else (cut, score + length)
    net = load_artifact(spot_run / "flatten" / "artifact")
    folds, angle = net.arrays["fold_edges"], net.arrays["fold_angle"]
    crease = np.abs(angle) > np.deg2rad(20.0)
    mm = json.loads((spot_run / "manifest.json").read_text())["stages"]["sheets"]["metrics"]["mm_per_unit"]
    crease_mm = mm * np.linalg.norm(net.V[folds[crease, 0]] - net.V[folds[crease, 1]], axis=1).sum()
    assert 0 < score and abs(score - crease_mm) <= 0.05 * crease_mm, (score, crease_mm)
    assert score < 0.5 * cut, (score, cut)
    assert (spot_run / "sheets" / "preview.png").exists() and (files / "sheets.pdf").exists()


# ----------------------------------------------------------------------------- scores only at creases


def _placed(art, js, k, p, q):
    """Points ``q`` (uv, model units) of piece ``p`` scaled and placed as sheets.json says."""
    uv = art.vertex_fields["uv"] * k
    be, off = art.arrays["boundary_edges"], art.arrays["loop_offsets"]
    origin = uv[be[off[p]:off[p + 1], 0]].min(axis=0)
    pl = js["pieces"][p]
    c, s = np.cos(pl["angle_rad"]), np.sin(pl["angle_rad"])
    return (np.asarray(q) * k - origin) @ np.array([[c, s], [-s, c]]) + pl["offset_mm"]


def _interior_edge_dihedrals(V, F):
    """Independent of the pipeline: (edges (e,2), |dihedral| rad, signed) of edges with two faces."""
    he = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    face = np.tile(np.arange(len(F)), 3)
    N = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    first = {(a, b): f for (a, b), f in zip(map(tuple, he), face)}
    E, ang, sgn = [], [], []
    for (a, b), f in first.items():
        g = first.get((b, a))
        if g is None or a > b:
            continue
        t = V[b] - V[a]
        t /= np.linalg.norm(t)
        E.append((a, b))
        s = np.arctan2(t @ np.cross(N[f], N[g]), N[f] @ N[g])
        ang.append(abs(s))
        sgn.append(s)
    return np.array(E), np.array(ang), np.array(sgn)


def _layer_lines(doc, layers):
    ls = [points(e) for e in doc.modelspace() if e.dxf.layer in layers]
    return MultiLineString(ls) if ls else None, sum(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)) for p in ls)


def test_folded_box_scores_every_crease_and_nothing_else(tmp_path):
    """A box with subdivided faces, cut into a net: every 90° edge left inside a piece is scored
    (mountain: the box is convex), the flat edges inside the faces are not, the tab joints are on
    TAB_FOLD, and the score length in the DXF is exactly the crease length."""
    box = _flat(*apply_cut(*capped_prism(nsides=4, r=1.0, h=1.4, nz=4, rings=3)))
    res, out, js = run(box, tmp_path, scale={"fit": 60})
    assert res.metrics["sheets"] == 1 and res.metrics["closed_slits"] == 0
    doc = read_dxf(out / "sheets" / "sheet-01.dxf")
    k = res.metrics["mm_per_unit"]
    E, ang, sgn = _interior_edge_dihedrals(np.asarray(box.V), np.asarray(box.F))
    crease = ang > np.radians(20)
    assert crease.sum() >= 12 and np.allclose(ang[crease], np.pi / 2, atol=1e-6) and (sgn[crease] > 0).all()
    assert (ang[~crease] < 1e-6).all()                      # the rest is flat: nothing to score there
    mountain, m_len = _layer_lines(doc, ("SCORE_MOUNTAIN",))
    valley, v_len = _layer_lines(doc, ("SCORE_VALLEY",))
    assert valley is None
    piece_of = np.zeros(len(box.V), dtype=int)
    piece_of[np.asarray(box.F).ravel()] = np.repeat(box.face_fields["piece"], 3)
    uv = box.vertex_fields["uv"]
    expected = 0.0
    for a, b in E[crease]:
        seg = _placed(box, js, k, piece_of[a], uv[[a, b]])
        expected += np.linalg.norm(seg[1] - seg[0])
        for q in (seg[0], seg[1], seg.mean(axis=0)):
            assert mountain.distance(shapely.Point(q)) < 1e-6
    assert m_len == pytest.approx(expected, rel=1e-9)       # nothing else is scored
    assert res.metrics["score_length_mm"] == pytest.approx(expected, rel=1e-9)
    _, tab_len = _layer_lines(doc, ("TAB_FOLD",))
    assert res.metrics["tabs"] > 0 and tab_len > 0
    assert tab_len == pytest.approx(res.metrics["tab_fold_length_mm"], rel=1e-9)


def _cylinder_patch(k=17, rows=6, radius=1.0, height=1.5):
    """Half a cylinder (π of arc in k−1 steps of 11.25°) as a cut mesh with its ruling field (the axis)."""
    from tests.ruled_meshes import ruled_grid

    t = np.linspace(0, np.pi, k)
    A = np.stack([radius * np.cos(t), radius * np.sin(t), np.zeros(k)], 1)
    V, F = ruled_grid(A, A + [0, 0, height], rows)
    ruling = np.tile([0.0, 0.0, 1.0], (len(V), 1))
    ruling[::3] *= -1                                       # a line field: the sign carries no meaning
    cut = MeshArtifact(V=V, F=F, vertex_fields={"source_vertex": np.arange(len(V)), "ruling": ruling})
    return flatten.run({"cut": cut}, flatten.Config(), StageContext(workdir=Path("/nonexistent"), quiet=True))


def test_smooth_cylinder_patch_gets_no_score_lines_and_guides_follow_the_rulings(tmp_path):
    """A developable cylinder patch bends 11.25° at every generator: smooth bending, so no score line at
    all; with bend_guides the guides (layer BEND_GUIDE, not plotted) run along the generators' images."""
    art = _cylinder_patch()
    assert np.abs(art.arrays["fold_angle"]).max() == pytest.approx(np.pi / 16, rel=1e-6)
    res, out, js = run(art, tmp_path, scale={"fit": 80})
    doc = read_dxf(out / "sheets" / "sheet-01.dxf")
    assert res.metrics["score_length_mm"] == 0 and res.metrics["tabs"] == 0
    assert not entities(doc, "SCORE_MOUNTAIN") and not entities(doc, "SCORE_VALLEY") and not entities(doc, "TAB_FOLD")
    assert not entities(doc, "BEND_GUIDE") and res.metrics["bend_guides"] == 0    # guides are off by default
    res2, out2, js2 = run(art, tmp_path / "g", scale={"fit": 80}, bend_guides=True, bend_guide_spacing=10.0)
    doc2 = read_dxf(out2 / "sheets" / "sheet-01.dxf")
    guides = entities(doc2, "BEND_GUIDE")
    assert len(guides) == res2.metrics["bend_guides"] >= 10 and doc2.layers.get("BEND_GUIDE").dxf.plot == 0
    assert res2.metrics["score_length_mm"] == 0
    # the generators' direction on the sheet: a vertical mesh edge (along the axis), placed
    V, uv, F = np.asarray(art.V), art.vertex_fields["uv"], np.asarray(art.F)
    a, b = next((a, b) for a, b in zip(F[:, 0], F[:, 2]) if abs(V[b, 2] - V[a, 2]) > 0 and
                np.allclose(V[a, :2], V[b, :2]))
    k = res2.metrics["mm_per_unit"]
    g = _placed(art, js2, k, 0, uv[[a, b]])
    axis = (g[1] - g[0]) / np.linalg.norm(g[1] - g[0])
    cut = shapely.unary_union(cut_polygons(doc2))
    for e in guides:
        P = points(e)
        d = (P[1] - P[0]) / np.linalg.norm(P[1] - P[0])
        assert abs(d[0] * axis[1] - d[1] * axis[0]) < 1e-6          # parallel to the rulings
        assert cut.contains(shapely.LineString(P))                   # inside the piece


def test_old_score_tolerance_key_still_sets_the_crease_angle():
    assert sheets.Config(score_tolerance_deg=5.0).crease_deg == 5.0
    assert sheets.Config().crease_deg == 20.0


# ----------------------------------------------------------------------------- nesting and tabs


def _placed_outlines(art, js, cfg):
    """Rebuild each piece's polygon and tab polygons with the stage's settings and place them as
    sheets.json says: [(sheet, piece polygon, [tab polygons])]."""
    from shapely import affinity

    from pipeline.fabrication.outlines import OutlineSettings, piece_outlines
    from pipeline.fabrication.pieces import extract_pieces

    pieces, seams = extract_pieces(art, js["mm_per_unit"], cfg.crease_deg)
    o = piece_outlines(pieces, seams, OutlineSettings(tabs=cfg.tabs, tab_height=cfg.tab_height,
                                                      tab_taper_deg=cfg.tab_taper_deg,
                                                      tab_flatness=cfg.tab_flatness, kerf=cfg.kerf))
    out = []
    for p, rec in enumerate(js["pieces"]):
        def put(g):
            g = affinity.rotate(g, rec["angle_rad"], origin=(0, 0), use_radians=True)
            return affinity.translate(g, *rec["offset_mm"])
        out.append((rec["sheet"], put(o.polys[p]), [put(t) for t in o.tabs[p]]))
    return out


@pytest.mark.parametrize("shape", ["many", "prism"])
def test_tabs_never_overlap_a_piece_or_another_tab(request, tmp_path, shape):
    """On the placed layout (shapely): no tab overlaps its own piece or another tab of it, and every
    piece with its tabs keeps the gap to every other piece and its tabs on the same sheet."""
    art = request.getfixturevalue(shape)
    cfg = dict(scale={"factor": 16.0}, sheet="custom", sheet_width=200, sheet_height=120, margin=5, gap=2) \
        if shape == "many" else dict(scale={"fit": 60})
    res, out, js = run(art, tmp_path, **cfg)
    placed = _placed_outlines(art, js, sheets.Config(**cfg))
    assert sum(len(t) for _, _, t in placed) == res.metrics["tabs"] > 0
    eps = 1e-6
    for sheet, poly, tabs in placed:
        for i, t in enumerate(tabs):
            assert t.intersection(poly).area < eps * t.area            # outside its piece (shares the run)
            for u in tabs[i + 1:]:
                assert t.intersection(u).area < eps * t.area           # tabs may touch at a corner only
    for a in range(len(placed)):
        for b in range(a + 1, len(placed)):
            if placed[a][0] != placed[b][0]:
                continue
            ga = shapely.unary_union([placed[a][1]] + placed[a][2])
            gb = shapely.unary_union([placed[b][1]] + placed[b][2])
            assert ga.distance(gb) >= js["gap"] - 1e-6


def test_sparrow_packs_the_six_pieces_onto_fewer_sheets(many, tmp_path):
    """Nesting density on a fixed set of pieces: the six pieces on 200 × 120 mm sheets need two sheets
    with the bottom-left placer (40 % + 9 %) and one with the default spyrrow nester (49 %)."""
    cfg = dict(scale={"factor": 16.0}, sheet="custom", sheet_width=200, sheet_height=120, margin=5, gap=2)
    bl, _, js_bl = run(many, tmp_path / "bl", nesting={"method": "bottom_left"}, **cfg)
    sp, out, js = run(many, tmp_path / "sp", **cfg)
    assert js["nesting"]["nester"] == "spyrrow" and sp.metrics["fallback_layout"] == 0
    assert bl.metrics["sheets"] == 2 and sp.metrics["sheets"] == 1 and sp.metrics["utilisation"] > 0.45
    assert sp.metrics["nesting_time_capped"] == 0
    again, out2, _ = run(many, tmp_path / "sp2", **cfg)
    assert (out / "sheets" / "sheet-01.dxf").read_bytes() == (out2 / "sheets" / "sheet-01.dxf").read_bytes()


def test_registration_marks_option(prism, tmp_path):
    res, out, js = run(prism, tmp_path, scale={"fit": 60}, registration_marks=True)
    doc = read_dxf(out / "sheets" / "sheet-01.dxf")
    marks = [Polygon(points(e)) for e in entities(doc, "REGISTRATION") if e.dxftype() == "LWPOLYLINE"]
    assert len(marks) == 3 and all(e.closed for e in entities(doc, "REGISTRATION") if e.dxftype() == "LWPOLYLINE")
    corners = sorted((round(m.centroid.x > 105), round(m.centroid.y > 148)) for m in marks)
    assert corners == [(0, 0), (0, 1), (1, 1)]                     # bottom left, top left, top right
    cut = shapely.unary_union(cut_polygons(doc))
    assert all(m.distance(cut) > 0 for m in marks)
    svg = ET.parse(out / "sheets" / "sheet-01.svg").getroot()
    assert len(next(g for g in svg if g.get("id") == "REGISTRATION")) == 3
    with pytest.raises(ValueError, match="registration marks need margin"):
        sheets.Config(registration_marks=True, margin=6.0)

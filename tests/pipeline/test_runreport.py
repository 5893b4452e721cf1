"""Run report (pipeline.reports.run): index.html from a real, small run of every stage.

One module-scoped run of the whole chain on a coarse bundled spot (a few seconds), then: the page
leads with the headline numbers (the manifest's values) and the result pictures; every <img src> and
<a href> points at an existing file; the figures come from the stages' figures() (a fake registry
stage's picture is shown, one that raises gives a note), are cached by stage key and deterministic;
stages missing from the manifest are left out; and the page renders in headless Chromium with all
images loaded (skipped only when Chromium is not installed).
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlparse

import pytest

from pipeline.config import bundled_path, load_run_config
from pipeline.config import StageConfig
from pipeline.engine import Runner, Stage, discover_stages
from pipeline.reports.run import write_run_report

CHROMIUM = Path("/usr/bin/chromium")
FIGURES = ("report/develop/energy.png", "report/flatten/pieces.png",  # what develop's, flatten's and milling's
           "report/milling/surfaces_back.png", "report/milling/millable_share.png")  # figures() draw

SMALL_CONFIG = """\
name: small
coarsen: {target_faces: 400, remesh_iterations: 4}
develop:
  rounds:
    - {energy: cov, optimizer: lbfgs, max_iterations: 25}
    - {energy: cov, optimizer: lbfgs, max_iterations: 15, defect_weight: 1000, defect_cutoff: 0.05}
cut: {epsilon: 0.01}
strips: {max_strip_twist_deg: 90}   # this barely flowed mesh has one patch only if twisted strips count
sheets: {scale: {fit: 150}, sheet: A3}
"""


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    """A real run of every available stage on a coarse spot."""
    root = tmp_path_factory.mktemp("runreport")
    cfg_path = root / "small.yaml"
    cfg_path.write_text(f"input: {bundled_path('spot.obj')}\n" + SMALL_CONFIG)
    registry = discover_stages()
    cfg = load_run_config(cfg_path, {k: s.config_model for k, s in registry.items()})
    manifest = Runner(cfg, root / "out", registry=registry, quiet=True).run()
    return Path(manifest["run_dir"])


class _Links(HTMLParser):
    def __init__(self):
        super().__init__()
        self.img, self.href, self.ids = [], [], set()

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if "id" in a:
            self.ids.add(a["id"])
        if tag == "img":
            self.img.append(a.get("src"))
        if tag == "a" and "href" in a:
            self.href.append(a["href"])


def _links(page: Path) -> _Links:
    parser = _Links()
    parser.feed(page.read_text(encoding="utf-8"))
    return parser


def _cards(text: str) -> list[dict]:
    """The headline cards of a page, in order: source, exact value, number and unit shown."""
    pattern = (r'<div class="card [^"]*" data-source="(?P<source>[^"]+)" data-value="(?P<value>[^"]*)"[^>]*>'
               r'<div class="label">(?P<label>[^<]*)</div><div class="value">(?P<number>[^<]*)'
               r'<span class="unit">(?P<unit>[^<]*)</span>')
    return [m.groupdict() for m in re.finditer(pattern, text)]


def _section(text: str, ident: str) -> str:
    start = text.index(f'<section id="{ident}"')
    return text[start:text.index("</section>", start)]


def _fake_stage(name: str, figures) -> Stage:
    """A registry stage with nothing but ``figures`` (no schema, never run)."""
    return Stage(name=name, description="test stage", inputs=("input",), config_model=StageConfig,
                 run=lambda inputs, config, context: None, figures=figures)


def test_headline_numbers_lead_with_the_manifest_values(run_dir):
    text = write_run_report(run_dir).read_text(encoding="utf-8")
    stages = json.loads((run_dir / "manifest.json").read_text())["stages"]
    cards = _cards(text)
    assert [c["source"] for c in cards] == ["sheets.pieces", "sheets.sheets", "sheets.utilisation", "develop.daf",
                                            "develop.hausdorff_over_diag", "milling.deviation_max_mm",
                                            "milling.twist_max_deg", "run"]
    value = {}
    for c in cards[:-1]:
        stage, metric = c["source"].split(".")
        assert float(c["value"]) == stages[stage]["metrics"][metric], c
        value[metric] = stages[stage]["metrics"][metric]
    shown = {c["source"].split(".")[-1]: (c["number"], c["unit"]) for c in cards}
    assert shown["pieces"] == (str(int(value["pieces"])), "") and shown["sheets"] == (str(int(value["sheets"])), "")
    assert shown["utilisation"] == (f"{100 * value['utilisation']:.1f}", "%")
    assert shown["daf"] == (f"{100 * value['daf']:.1f}", "%")
    assert shown["hausdorff_over_diag"] == (f"{100 * value['hausdorff_over_diag']:.2f}", "%")
    assert shown["deviation_max_mm"] == (f"{value['deviation_max_mm']:.2f}", "mm")
    assert shown["twist_max_deg"] == (f"{value['twist_max_deg']:.1f}", "°")
    total = round(sum(r["seconds"] for r in stages.values()), 3)
    assert float(cards[-1]["value"]) == total and cards[-1]["label"] == "time"
    # the numbers, then the assembled model, the sheets and the milling surfaces, then the stage figures;
    # the run summary, config, versions and per-stage tables follow
    marks = ['id="headline"', "sheets/files/assembly.png", "sheets/files/sheets/sheet-01.png", "milling/preview.png",
             'id="figures"', 'id="summary"', "Configuration (resolved)", "<h3>Versions</h3>", 'id="stage-table"',
             'id="stage-coarsen"', 'id="files"']
    at = [text.index(m) for m in marks]
    assert at == sorted(at), [m for m, _ in sorted(zip(marks, at), key=lambda x: x[1])]
    result = _section(text, "result")
    assert "sheets/files/assembly.png" in result and "milling/preview.png" in result
    assert set(FIGURES) <= set(map(unquote, _links(run_dir / "index.html").img))


def test_figures_come_from_the_stages(run_dir, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(run_dir, run)
    (run / "report" / "energy.png").write_bytes(b"a figure of an older report layout")
    manifest = json.loads((run / "manifest.json").read_text())
    for name in ("fake", "broken"):
        shutil.copytree(run / "coarsen" / "artifact", run / name / "artifact")
        manifest["stages"][name] = {**manifest["stages"]["coarsen"], "key": f"{name}-1", "artifacts": [],
                                    "preview": None}

    def write(registry) -> str:
        (run / "manifest.json").write_text(json.dumps(manifest))
        return write_run_report(run, registry).read_text(encoding="utf-8")

    calls = []

    def draw(artifact, folder):
        from pipeline.reports.html import new_figure, save_figure

        calls.append(folder)
        fig = new_figure((3.0, 2.0))
        fig.add_subplot(111).plot(artifact.V[:, 0])
        save_figure(fig, folder / "x.png")
        return [("Fake: x of every vertex", "x.png")]

    def boom(artifact, folder):
        raise RuntimeError("no picture today")

    registry = {**discover_stages(), "fake": _fake_stage("fake", draw), "broken": _fake_stage("broken", boom)}
    text = write(registry)
    figures = _section(text, "figures")
    assert "report/fake/x.png" in figures and "Fake: x of every vertex" in figures
    assert "could not draw: RuntimeError: no picture today" in figures
    assert all(f in figures for f in FIGURES)
    assert (run / "report/fake/x.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not (run / "report/broken").exists() and not (run / "report/energy.png").exists()
    for src in _links(run / "index.html").img:
        assert (run / unquote(src)).is_file(), src
    assert len(calls) == 1 and calls[0] == run / "report" / "fake"
    write(registry)  # same key: the figure is reused, not drawn again
    assert len(calls) == 1
    manifest["stages"]["fake"]["key"] = "fake-2"  # the stage's key changed: drawn again
    write(registry)
    assert len(calls) == 2
    # figures() that names a file it did not write gives a note too
    registry["fake"] = _fake_stage("fake", lambda artifact, folder: [("ghost", "ghost.png")])
    manifest["stages"]["fake"]["key"] = "fake-3"
    text = write(registry)
    assert "ghost.png" in _section(text, "figures") and "was not written" in text
    assert "report/fake/ghost.png" not in text
    # a stage gone from the manifest takes its figures with it
    del manifest["stages"]["fake"], manifest["stages"]["broken"]
    text = write(registry)
    assert not (run / "report/fake").exists() and "could not draw" not in text
    assert sorted(p.relative_to(run).as_posix() for p in (run / "report").rglob("*.png")) == sorted(FIGURES)


def test_every_image_and_link_target_exists(run_dir):
    page = write_run_report(run_dir)
    assert page == run_dir / "index.html"
    links = _links(page)
    manifest = json.loads((run_dir / "manifest.json").read_text())
    assert links.img and links.href
    for src in links.img:
        assert src and not urlparse(src).scheme, f"image {src!r} is not a relative path"
        assert (run_dir / unquote(src)).is_file(), src
    for href in links.href:
        if href.startswith("#"):
            assert href[1:] in links.ids, f"anchor {href} has no target"
            continue
        assert not urlparse(href).scheme, f"link {href!r} leaves the run folder"
        assert (run_dir / unquote(href)).is_file(), href
    # every stage preview, both stage figures, the sheet thumbnails and every output file are there
    imgs, hrefs = set(map(unquote, links.img)), set(map(unquote, links.href))
    for name, rec in manifest["stages"].items():
        assert rec["preview"] in imgs, name
        assert set(rec["artifacts"]) <= hrefs, name
    assert set(FIGURES) <= imgs
    sheet_pngs = [p for p in manifest["stages"]["sheets"]["artifacts"] if re.search(r"files/sheets/.*\.png$", p)]
    assert sheet_pngs and set(sheet_pngs) <= imgs
    for ext in (".dxf", ".svg", ".pdf", ".step", ".iges", ".csv"):
        assert any(h.endswith(ext) for h in hrefs), ext
    text = page.read_text(encoding="utf-8")
    for name, rec in manifest["stages"].items():
        assert rec["key"] in text and f'id="stage-{name}"' in text
    assert "http://" not in text and "https://" not in text  # nothing fetched from the network
    assert manifest["versions"]["numpy"] in text and "target_faces: 400" in text


def test_report_is_deterministic_and_atomic(run_dir, tmp_path):
    write_run_report(run_dir)
    files = ["index.html", *FIGURES]
    first = {f: (run_dir / f).read_bytes() for f in files}
    write_run_report(run_dir)
    assert {f: (run_dir / f).read_bytes() for f in files} == first
    assert not [p for p in run_dir.rglob("*.tmp")], "temporary files left behind"
    assert first["report/develop/energy.png"][:8] == b"\x89PNG\r\n\x1a\n"
    # drawn afresh (no stamps), the figures have the same bytes
    fresh = tmp_path / "fresh"
    shutil.copytree(run_dir, fresh)
    shutil.rmtree(fresh / "report")
    write_run_report(fresh)
    assert {f: (fresh / f).read_bytes() for f in FIGURES} == {f: first[f] for f in FIGURES}


def test_absent_stages_are_omitted(run_dir, tmp_path):
    partial = tmp_path / "partial"
    shutil.copytree(run_dir, partial)
    manifest = json.loads((partial / "manifest.json").read_text())
    keep = {"coarsen", "develop"}
    manifest["stages"] = {k: v for k, v in manifest["stages"].items() if k in keep}
    (partial / "manifest.json").write_text(json.dumps(manifest))
    text = write_run_report(partial).read_text(encoding="utf-8")
    assert 'id="stage-develop"' in text and 'id="stage-flatten"' not in text and 'id="stage-sheets"' not in text
    assert (partial / "report/develop/energy.png").is_file() and not (partial / "report/flatten").exists()
    assert "sheet-01.png" not in text
    for src in _links(partial / "index.html").img:
        assert (partial / unquote(src)).is_file()
    # the headline has what the run has (develop's numbers and the time), nothing else
    assert [c["source"] for c in _cards(text)] == ["develop.daf", "develop.hausdorff_over_diag", "run"]
    # without a sheets or milling stage, the result picture is the last stage's preview
    result = _section(text, "result")
    assert "develop/preview.png" in result and "assembly.png" not in result


def test_missing_manifest_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="manifest.json"):
        write_run_report(tmp_path)


@pytest.mark.skipif(not CHROMIUM.exists(), reason="Debian's chromium is not installed")
def test_page_renders_in_headless_chromium(run_dir, tmp_path):
    page = write_run_report(run_dir)
    flags = [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             f"--user-data-dir={tmp_path / 'profile'}", "--window-size=1280,2000"]
    url = page.resolve().as_uri()
    dom = subprocess.run(flags + ["--virtual-time-budget=5000", "--dump-dom", url], capture_output=True, text=True,
                         timeout=40)
    assert dom.returncode == 0, dom.stderr[-2000:]
    body = re.search(r"<body[^>]*>", dom.stdout)
    assert body, dom.stdout[:500]
    tag = body.group(0)
    n_img = len(_links(page).img)
    assert 'data-images="ok"' in tag, f"images did not load: {tag}"
    assert f'data-images-total="{n_img}"' in tag
    shot = tmp_path / "report.png"
    res = subprocess.run(flags + [f"--screenshot={shot}", url], capture_output=True, text=True, timeout=40)
    assert res.returncode == 0, res.stderr[-2000:]
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and shot.stat().st_size > 20_000

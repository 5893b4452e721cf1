"""Run report (pipeline.reports.run): index.html from a real, small run of every stage.

One module-scoped run of the whole chain on a coarse bundled spot (a few seconds), then: every
<img src> and <a href> of the page points at an existing file, the plots are deterministic, stages
missing from the manifest are left out, and the page renders in headless Chromium with all images
loaded (skipped only when Chromium is not installed).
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
from pipeline.engine import Runner, discover_stages
from pipeline.reports.run import write_run_report

CHROMIUM = Path("/usr/bin/chromium")

SMALL_CONFIG = """\
name: small
coarsen: {target_faces: 400, remesh_iterations: 4}
develop:
  rounds:
    - {energy: cov, optimizer: lbfgs, max_iterations: 25}
    - {energy: cov, optimizer: lbfgs, max_iterations: 15, defect_weight: 1000, defect_cutoff: 0.05}
cut: {epsilon: 0.01}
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
    # every stage preview, both plots, the sheet thumbnails and every output file are there
    imgs, hrefs = set(map(unquote, links.img)), set(map(unquote, links.href))
    for name, rec in manifest["stages"].items():
        assert rec["preview"] in imgs, name
        assert set(rec["artifacts"]) <= hrefs, name
    assert {"report/energy.png", "report/pieces.png"} <= imgs
    sheet_pngs = [p for p in manifest["stages"]["sheets"]["artifacts"] if re.search(r"files/sheets/.*\.png$", p)]
    assert sheet_pngs and set(sheet_pngs) <= imgs
    for ext in (".dxf", ".svg", ".pdf", ".step", ".iges", ".csv"):
        assert any(h.endswith(ext) for h in hrefs), ext
    text = page.read_text(encoding="utf-8")
    for name, rec in manifest["stages"].items():
        assert rec["key"] in text and f'id="stage-{name}"' in text
    assert "http://" not in text and "https://" not in text  # nothing fetched from the network
    assert manifest["versions"]["numpy"] in text and "target_faces: 400" in text


def test_report_is_deterministic_and_atomic(run_dir):
    write_run_report(run_dir)
    files = ["index.html", "report/energy.png", "report/pieces.png"]
    first = {f: (run_dir / f).read_bytes() for f in files}
    write_run_report(run_dir)
    assert {f: (run_dir / f).read_bytes() for f in files} == first
    assert not [p for p in run_dir.rglob("*.tmp")], "temporary files left behind"
    assert first["report/energy.png"][:8] == b"\x89PNG\r\n\x1a\n"


def test_absent_stages_are_omitted(run_dir, tmp_path):
    partial = tmp_path / "partial"
    shutil.copytree(run_dir, partial)
    manifest = json.loads((partial / "manifest.json").read_text())
    keep = {"coarsen", "develop"}
    manifest["stages"] = {k: v for k, v in manifest["stages"].items() if k in keep}
    (partial / "manifest.json").write_text(json.dumps(manifest))
    text = write_run_report(partial).read_text(encoding="utf-8")
    assert 'id="stage-develop"' in text and 'id="stage-flatten"' not in text and 'id="stage-sheets"' not in text
    assert (partial / "report/energy.png").is_file() and not (partial / "report/pieces.png").exists()
    assert "sheet-01.png" not in text
    for src in _links(partial / "index.html").img:
        assert (partial / unquote(src)).is_file()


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

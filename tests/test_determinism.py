"""Same inputs give the same bytes: the bundled example run twice from scratch writes identical files
(artifacts, previews, DXF, SVG, PDF, STEP, IGES, toolpath, report figures), and identical manifests
but for the timing fields; the report page differs only where it shows those timings."""

from __future__ import annotations

import json
import re
import subprocess
import sys

TIMING = {"seconds", "compute_seconds"}


def _without_timings(x):
    if isinstance(x, dict):
        return {k: _without_timings(v) for k, v in x.items() if k not in TIMING}
    if isinstance(x, list):
        return [_without_timings(v) for v in x]
    return x


def test_the_bundled_example_twice_gives_the_same_bytes(tmp_path, bundled_run):
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "pipeline.cli", "run", "--out", str(out), "--quiet"],
                          capture_output=True, text=True, timeout=1800)
    assert proc.returncode == 0, proc.stderr
    a, b = bundled_run, out / "default"
    files_a = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    files_b = sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    assert files_a == files_b and len(files_a) > 40
    kinds = {p.suffix for p in files_a}
    assert {".npz", ".png", ".dxf", ".svg", ".pdf", ".step", ".iges", ".csv", ".apt", ".ply"} <= kinds
    for rel in files_a:
        if rel.name in ("manifest.json", "index.html"):
            continue
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel
    ma, mb = (json.loads((d / "manifest.json").read_text()) for d in (a, b))
    assert _without_timings(ma) == _without_timings(mb)
    number = re.compile(r"\d+(\.\d+)?")
    pa, pb = ((d / "index.html").read_text() for d in (a, b))
    assert number.sub("#", pa) == number.sub("#", pb)      # the page differs in its numbers (timings) at most

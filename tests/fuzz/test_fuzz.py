"""The fuzz corpus (tests/fuzz/corpus.py): every bad mesh, config and argument ends in one line on
stderr with the documented exit code (2 config/arguments, 3 input mesh), no traceback, nothing
written outside --out and no cache entry."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from pipeline.cli import main
from tests.fuzz.corpus import cases

CASES = cases()


def test_the_corpus_is_large_and_names_are_unique():
    assert len(CASES) >= 60 and len({c[0] for c in CASES}) == len(CASES)


def _snapshot(folder: Path) -> set[str]:
    return {p.relative_to(folder).as_posix() for p in folder.rglob("*")}


@pytest.mark.parametrize("name, code, needle, build", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_clean_line(tmp_path, monkeypatch, capsys, name, code, needle, build):
    work = tmp_path / "work"
    work.mkdir()
    args = build(work)
    if "--out" not in args and args[0] in ("run", "sweep"):
        args += ["--out", str(tmp_path / "out")]
    args += ["--quiet"] if args[0] in ("run", "sweep") else []
    monkeypatch.chdir(work)
    # as on a clean install, where no charset detector is present for trimesh to fall back on
    monkeypatch.setitem(sys.modules, "charset_normalizer", None)
    monkeypatch.setitem(sys.modules, "chardet", None)
    before = _snapshot(work)
    assert main(args) == code
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "Traceback" not in err, err
    assert err.startswith("error: ") and needle in err, err
    assert _snapshot(work) == before, "files written outside --out"
    entries = tmp_path / "out" / "cache" / "entries"
    assert not entries.exists() or not any(entries.iterdir())

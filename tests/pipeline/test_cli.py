"""The devfab command as a user meets it: exit codes, one-line errors, nothing cached on failure."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pipeline.cli import main

from tests.meshdata import MESHES, mobius_obj

BAD_MESHES = {
    "empty.obj": "# nothing here\n",
    "text.obj": "this is not a mesh at all\n",
    "points.obj": "v 0 0 0\nv 1 0 0\nv 0 1 0\n",
    "nan.obj": "v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n",
    "fin.obj": "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 -1 0\nv 0 0 1\nf 1 2 3\nf 2 1 4\nf 1 2 5\n",
    "mobius.obj": mobius_obj(),
    "binary.stl": "\x00\x01garbage",
}


def cli(*args, cwd=None, env=None):
    return subprocess.run([sys.executable, "-m", "pipeline.cli", *args], capture_output=True, text=True,
                          cwd=cwd, env={**os.environ, **(env or {})}, timeout=600)


def assert_one_line_error(proc, code):
    assert proc.returncode == code, (proc.returncode, proc.stdout, proc.stderr)
    err = proc.stderr.strip()
    assert "Traceback" not in proc.stderr
    assert len(err.splitlines()) == 1, err
    return err


@pytest.mark.parametrize("name", sorted(BAD_MESHES))
def test_bad_meshes_exit_3_and_cache_nothing(tmp_path, name):
    bad = tmp_path / name
    bad.write_text(BAD_MESHES[name])
    out = tmp_path / "out"
    err = assert_one_line_error(cli("run", "--input", str(bad), "--out", str(out), "--quiet"), 3)
    assert name in err
    assert not out.exists() or not any(out.rglob("*")), list(out.rglob("*"))
    assert_one_line_error(cli("inspect", str(bad)), 3)


def test_bowtie_input_is_split_not_rejected(tmp_path):
    """Two triangles touching at one vertex load as two parts (the vertex split), not as an error."""
    bowtie = tmp_path / "bowtie.obj"
    bowtie.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv -1 0 0\nv -1 -1 0\nf 1 2 3\nf 1 4 5\n")
    proc = cli("inspect", str(bowtie))
    assert proc.returncode == 0, proc.stderr
    assert "bowtie_vertices_split: 1" in proc.stdout and "components: 2" in proc.stdout


def test_missing_and_unreadable_input(tmp_path):
    """A missing input mesh, or a folder given as one, is an input-mesh error (3) in `run`, in a config
    and in `inspect` alike."""
    err = assert_one_line_error(cli("run", "--input", str(tmp_path / "gone.obj"), "--out", str(tmp_path / "o")), 3)
    assert "gone.obj" in err
    assert_one_line_error(cli("inspect", str(tmp_path / "gone.obj")), 3)
    (tmp_path / "bad.yaml").write_text("input: missing.obj\n")
    err = assert_one_line_error(cli("run", str(tmp_path / "bad.yaml"), "--out", str(tmp_path / "o")), 3)
    assert "missing.obj" in err and "line 1" in err
    folder = tmp_path / "dir.obj"
    folder.mkdir()
    assert_one_line_error(cli("inspect", str(folder)), 3)
    assert_one_line_error(cli("run", "--input", str(folder), "--out", str(tmp_path / "o")), 3)
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("yaml_text, overrides, needle", [
    ("coarsen:\n  target_face: 100\n", [], "did you mean 'target_faces'"),
    ("coarsen:\n  target_faces: many\n", [], "coarsen.target_faces"),
    ("coarsen:\n  target_faces: -3\n", [], "coarsen.target_faces"),
    ("", ["coarsen.target_faces=-1"], "--set coarsen.target_faces=-1"),
    ("", ["coarsen.nope=1"], "coarsen.nope"),
])
def test_bad_configs_exit_2(tmp_path, yaml_text, overrides, needle):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml_text)
    out = tmp_path / "out"
    args = ["run", str(path), "--out", str(out)]
    for o in overrides:
        args += ["--set", o]
    err = assert_one_line_error(cli(*args), 2)
    assert needle in err
    assert not out.exists()
    assert_one_line_error(cli("validate", str(path), *sum((["--set", o] for o in overrides), [])), 2)


def test_bad_arguments_exit_2(tmp_path):
    assert_one_line_error(cli("run", "--until", "nonsense", "--out", str(tmp_path / "o")), 2)
    assert_one_line_error(cli("frobnicate"), 2)


def test_stages_and_validate():
    proc = cli("stages")
    assert proc.returncode == 0 and "coarsen" in proc.stdout
    proc = cli("validate", str(Path(__file__).resolve().parents[2] / "configs" / "default.yaml"))
    assert proc.returncode == 0, proc.stderr


def test_inspect_reports_topology(capsys):
    assert main(["inspect", str(MESHES / "bunny.obj"), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["n_faces"] == 69451
    assert report["boundary_loops"] == 5
    assert [c["genus"] for c in report["per_component"]] == [0]


def test_default_run_then_cached(tmp_path, bundled_run):
    """`devfab run` with no config: the bundled example; a second run reports every stage cached."""
    import shutil

    out = tmp_path / "out"
    shutil.copytree(bundled_run.parent, out, symlinks=True)     # the session's run, with its cache
    manifest = json.loads((out / "default" / "manifest.json").read_text())
    assert manifest["stages"], manifest
    assert all(r["status"] == "ran" for r in manifest["stages"].values())
    assert manifest["config"]["input"].endswith("spot.obj")
    assert (out / "default" / "coarsen" / "preview.png").stat().st_size > 1000
    drawn_first = {p.relative_to(out).as_posix(): p.stat().st_mtime_ns for p in (out / "default" / "report").rglob("*.png")}
    assert drawn_first
    second = cli("run", "--out", str(out), "--quiet")
    assert second.returncode == 0, second.stderr
    manifest = json.loads((out / "default" / "manifest.json").read_text())
    assert {r["status"] for r in manifest["stages"].values()} == {"cached"}
    # every run leaves a report; cached reruns reuse its plots (keyed by stage keys)
    assert (out / "default" / "index.html").stat().st_size > 1000
    stamps = sorted((out / "default" / "report").glob("*/figures.key"))
    assert [s.parent.name for s in stamps] == ["develop", "flatten", "milling"]
    for stamp in stamps:
        drawn = json.loads(stamp.read_text())
        assert drawn["key"] == manifest["stages"][stamp.parent.name]["key"]
        assert all((stamp.parent / f).is_file() for _, f in drawn["figures"])
    assert {p.relative_to(out).as_posix(): p.stat().st_mtime_ns
            for p in (out / "default" / "report").rglob("*.png")} == drawn_first  # not drawn again
    again = cli("report", str(out / "default"))
    assert again.returncode == 0 and again.stdout.strip().endswith("index.html")


def test_report_needs_a_run_folder(tmp_path):
    err = assert_one_line_error(cli("report", str(tmp_path)), 2)
    assert "manifest.json" in err


@pytest.mark.parametrize("sig,code,word", [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated")])
def test_signal_mid_stage_stops_at_once_and_leaves_nothing_servable(tmp_path, sig, code, word):
    """The signal arrives while coarsen works (inside C code much of the time): the run stops within
    seconds, before develop starts, says so in one line, and leaves no entry, temp folder or run."""
    out = tmp_path / "out"
    args = [sys.executable, "-m", "pipeline.cli", "run", "--input", str(MESHES / "bunny.obj"),
            "--out", str(out), "--set", "coarsen.target_faces=3000"]
    proc = subprocess.Popen(args, stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    deadline = time.time() + 300
    line = ""
    while time.time() < deadline:
        line = proc.stderr.readline()
        if "coarsen: running" in line or not line:
            break
    assert "coarsen: running" in line, line
    time.sleep(1.0)
    sent = time.time()
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    stopped_after = time.time() - sent
    assert proc.returncode == code, err
    assert "Traceback" not in err and "develop: running" not in err
    assert err.strip().splitlines()[-1].startswith(f"{word}: nothing partial was kept"), err
    assert stopped_after < 30, stopped_after      # the parent only waits; the stage process is killed
    entries = out / "cache" / "entries"
    assert not entries.exists() or list(entries.iterdir()) == []
    tmp = out / "cache" / "tmp"
    assert not tmp.exists() or list(tmp.iterdir()) == []
    assert not (out / "default").exists()


def test_internal_error_log_is_a_new_file_inside_out(tmp_path, monkeypatch):
    """An internal error writes its traceback to a file of its own inside --out (no fixed shared path)."""
    import pipeline.engine

    def broken(*args, **kwargs):
        raise RuntimeError("simulated bug")

    monkeypatch.setattr(pipeline.engine.Runner, "run", broken)
    out = tmp_path / "out"
    out.mkdir()
    logs = []
    for _ in range(2):
        assert main(["run", "--out", str(out), "--quiet"]) == 1
        logs = sorted(out.glob("devfab-error-*.log"))
    assert len(logs) == 2 and all("simulated bug" in p.read_text() for p in logs)


def test_flat_square_runs_end_to_end_and_flattens_as_is(tmp_path):
    """An open sheet with no curvature: every stage runs, nothing is cut, the net is the square itself
    (200 mm after `scale.fit`), no warnings on the terminal."""
    mesh = tmp_path / "square.obj"
    mesh.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3\nf 1 3 4\n")
    res = cli("run", "--input", str(mesh), "--out", str(tmp_path / "out"), "--quiet")
    assert res.returncode == 0, res.stderr
    assert "Warning" not in res.stderr and "Traceback" not in res.stderr
    st = json.loads((tmp_path / "out" / "default" / "manifest.json").read_text())["stages"]
    assert st["develop"]["metrics"]["daf"] == 1.0
    assert st["cut"]["metrics"]["cut_edges"] == 0 and st["flatten"]["metrics"]["pieces"] == 1
    assert st["flatten"]["metrics"]["area_distortion_max"] < 1e-12
    assert st["sheets"]["metrics"]["pieces"] == 1
    assert abs(st["sheets"]["metrics"]["cut_length_mm"] - 800.0) < 1e-6

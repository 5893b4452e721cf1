"""Sweeps on Dask distributed: shared upstream stages computed once, byte-identical to one-by-one runs,
failures isolated, a killed worker survived, resume after an interruption, concurrent cache writers."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path
from urllib.parse import unquote

import pytest

from pipeline.cache import Cache
from pipeline.cli import main
from pipeline.errors import ConfigError
from pipeline.sweep import load_sweep, run_sweep

ROOT = Path(__file__).resolve().parents[2]

BASE = """\
name: small
coarsen: {target_faces: 300, remesh_iterations: 3}
develop:
  rounds:
    - {energy: cov, optimizer: lbfgs, max_iterations: 10}
"""


def write(path: Path, text: str) -> Path:
    path.write_text(textwrap.dedent(text))
    return path


@pytest.fixture
def base(tmp_path):
    return write(tmp_path / "base.yaml", BASE)


def sweep_file(tmp_path, body: str, name: str = "s") -> Path:
    return write(tmp_path / f"{name}.yaml", f"name: {name}\nbase: base.yaml\n" + textwrap.dedent(body))


def tree_bytes(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_sweep_shares_upstream_and_matches_single_runs(tmp_path, base):
    spec = load_sweep(sweep_file(tmp_path, """\
        until: develop
        grid:
          develop.rounds.0.max_iterations: [4, 8]
          develop.rounds.0.energy: [cov, comb]
        """))
    out = run_sweep(spec, tmp_path / "out", workers=2, quiet=True, reports=False)
    assert [v.status for v in out.variants] == ["ok"] * 4
    coarsen = [t for t in out.tasks.values() if t["stage"] == "coarsen"]
    develop = [t for t in out.tasks.values() if t["stage"] == "develop"]
    assert len(coarsen) == 1 and coarsen[0]["status"] == "ran" and len(coarsen[0]["variants"]) == 4
    assert len(develop) == 4 and all(t["status"] == "ran" for t in develop)
    summary = json.loads((out.sweep_dir / "sweep.json").read_text())
    assert summary["totals"]["tasks_ran"] == 5
    assert summary["totals"]["compute_seconds_saved_by_reuse"] > 0
    # every variant's manifest names the same coarsen key, computed once by the sweep
    keys = {json.loads((Path(v.run_dir) / "manifest.json").read_text())["stages"]["coarsen"]["key"]
            for v in out.variants}
    assert len(keys) == 1
    csv_lines = (out.sweep_dir / "sweep.csv").read_text().splitlines()
    assert len(csv_lines) == 5 and csv_lines[0].startswith("variant,status,input,")
    assert "develop.rounds.0.energy" in csv_lines[0] and "DAF" in csv_lines[0]

    # the same variants run one by one with `devfab run` give the same stage folders byte for byte
    for v in out.variants:
        sets = [f"{k}={json.dumps(val)}" for k, val in v.overrides]
        single = tmp_path / "single" / v.name
        argv = ["run", str(base), "--until", "develop", "--quiet", "--out", str(single)]
        for s in sets:
            argv += ["--set", s]
        assert main(argv) == 0
        for stage in ("coarsen", "develop"):
            assert tree_bytes(Path(v.run_dir) / stage) == tree_bytes(single / "small" / stage), (v.name, stage)

    # run again: nothing is recomputed, every task is a cache hit
    again = run_sweep(spec, tmp_path / "out", workers=1, quiet=True, reports=False)
    assert all(t["status"] == "cached" for t in again.tasks.values())


def test_failures_are_isolated_and_reported(tmp_path, base):
    broken = tmp_path / "broken.obj"
    broken.write_text("v 0 0 0\nv 1 0 0\nf 1 2 7\n")
    good = ROOT / "pipeline" / "data" / "spot.obj"
    spec = load_sweep(sweep_file(tmp_path, f"""\
        until: coarsen
        inputs: [{good}, {broken}]
        grid:
          coarsen.target_faces: [200, 260]
        """))
    out = run_sweep(spec, tmp_path / "out", workers=1, quiet=True, reports=False)
    status = {v.name: (v.status, v.failed_stage) for v in out.variants}
    assert sorted(s for s, _ in status.values()) == ["failed", "failed", "ok", "ok"]
    for v in out.variants:
        if v.status == "failed":
            assert v.failed_stage == "input" and "broken.obj" in v.error
    rows = (out.sweep_dir / "sweep.csv").read_text()
    assert rows.count(",failed,") == 2 and "broken.obj" in rows
    # the CLI says so in one line and exits 4
    assert main(["sweep", str(tmp_path / "s.yaml"), "--out", str(tmp_path / "out"), "--workers", "1",
                 "--quiet", "--no-reports"]) == 4


def test_runtime_failure_of_one_variant_leaves_the_others(tmp_path, base):
    # a stage that raises inside the Dask task: sheets with oversize=error on a model larger than A4
    spec = load_sweep(sweep_file(tmp_path, """\
        until: sheets
        grid:
          sheets.scale.fit: [120, 3000]
        variants:
          - {sheets.oversize: error, sheets.sheet: A4}
        """))
    out = run_sweep(spec, tmp_path / "out", workers=2, quiet=True, reports=True)
    by_fit = {dict(v.overrides)["sheets.scale.fit"]: v for v in out.variants}
    assert by_fit[120].status == "ok" and (Path(by_fit[120].run_dir) / "index.html").is_file()
    assert by_fit[3000].status == "failed" and by_fit[3000].failed_stage == "sheets"
    assert "sheet" in by_fit[3000].error
    shared = [t for t in out.tasks.values() if t["stage"] in ("coarsen", "develop", "cut", "flatten")]
    assert len(shared) == 4 and all(t["status"] == "ran" and len(t["variants"]) == 2 for t in shared)
    html = (out.sweep_dir / "sweep.html").read_text()
    assert "failed" in html and 'class="sortable"' in html
    for src in re.findall(r'<img src="([^"]+)"', html):
        assert (out.sweep_dir / unquote(src)).is_file(), src
    # the variant's own report leads with its numbers; a run until sheets has no milling numbers
    page = (Path(by_fit[120].run_dir) / "index.html").read_text()
    metrics = by_fit[120].manifest["stages"]["sheets"]["metrics"]
    for metric in ("pieces", "sheets", "utilisation"):
        assert f'data-source="sheets.{metric}" data-value="{float(metrics[metric])!r}"' in page, metric
    assert 'data-source="milling.' not in page and "sheets/files/assembly.png" in page


def test_killed_worker_is_survived_without_corrupt_entries(tmp_path, base):
    spec = load_sweep(sweep_file(tmp_path, """\
        until: develop
        grid:
          develop.rounds.0.max_iterations: [60, 61, 62, 63]
        """))
    killed = []

    def kill_first_develop_worker(client):
        def target():
            deadline = time.time() + 120
            while time.time() < deadline and not killed:
                for addr, keys in client.processing().items():
                    if any(str(k).startswith("develop-") for k in keys):
                        time.sleep(0.3)  # let it get going, then kill it mid-task
                        pid = client.run(os.getpid, workers=[addr])[addr]
                        os.kill(pid, signal.SIGKILL)
                        killed.append((addr, list(keys)))
                        return
                time.sleep(0.02)

        threading.Thread(target=target, daemon=True).start()

    out = run_sweep(spec, tmp_path / "out", workers=2, quiet=True, reports=False, on_client=kill_first_develop_worker)
    assert killed, "no develop task was ever seen running"
    assert [v.status for v in out.variants] == ["ok"] * 4
    cache = Cache(tmp_path / "out" / "cache")
    entries = list(cache.entries.iterdir())
    assert entries and all(Cache.verify(e) for e in entries)
    for v in out.variants:
        manifest = json.loads((Path(v.run_dir) / "manifest.json").read_text())
        assert all(cache.get(r["key"]) is not None for r in manifest["stages"].values())


def test_resume_after_interruption(tmp_path, base):
    sweep = sweep_file(tmp_path, """\
        until: develop
        grid:
          develop.rounds.0.max_iterations: [40, 41, 42, 43]
        """)
    out_root = tmp_path / "out"
    state = out_root / "s" / "sweep.state.json"
    proc = subprocess.Popen([sys.executable, "-m", "pipeline.cli", "sweep", str(sweep), "--out", str(out_root),
                             "--workers", "1", "--quiet", "--no-reports"], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.time() + 120
    while time.time() < deadline:
        try:
            done = [n for n, r in json.loads(state.read_text())["variants"].items() if r["status"] == "ok"]
        except (OSError, ValueError, KeyError):
            done = []
        if done:
            break
        time.sleep(0.05)
    assert done, "no variant finished before the deadline"
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    if proc.returncode == 0:
        pytest.skip("the sweep finished before the interrupt arrived")
    assert proc.returncode == 130, err.decode()
    finished_before = set(n for n, r in json.loads(state.read_text())["variants"].items() if r["status"] == "ok")
    assert 1 <= len(finished_before) < 4

    out = run_sweep(load_sweep(sweep), out_root, workers=1, resume=True, quiet=True, reports=False)
    assert all(v.status in ("ok", "resumed") for v in out.variants)
    assert {v.name for v in out.variants if v.status == "resumed"} == finished_before
    cache = Cache(out_root / "cache")
    assert all(Cache.verify(e) for e in cache.entries.iterdir())


WRITER = """
import sys, time, os
from pathlib import Path
from pipeline.cache import Cache
root, key, start = sys.argv[1], sys.argv[2], Path(sys.argv[3])
while not start.exists():
    time.sleep(0.001)
def build(tmp):
    (tmp / "artifact").mkdir()
    for i in range(4):
        (tmp / "artifact" / f"part{i}.bin").write_bytes(bytes(range(256)) * 4096)
        time.sleep(0.01)
    return {"stage": "test", "seconds": 0.0}
print(Cache(root).put(key, build))
"""


def test_many_processes_writing_one_key_leave_one_valid_entry(tmp_path):
    root, key, start = tmp_path / "cache", "ab" * 32, tmp_path / "go"
    procs = [subprocess.Popen([sys.executable, "-c", WRITER, str(root), key, str(start)], cwd=ROOT,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE) for _ in range(8)]
    time.sleep(1.0)  # let every writer reach the start line
    start.touch()
    outs = [p.communicate(timeout=60) for p in procs]
    assert all(p.returncode == 0 for p in procs), [o[1].decode()[-400:] for o in outs]
    cache = Cache(root)
    assert [p.name for p in cache.entries.iterdir()] == [key]
    entry = cache.get(key)
    assert entry is not None and Cache.verify(entry)
    assert {o[0].decode().strip() for o in outs} == {str(entry)}
    assert len(list((entry / "artifact").iterdir())) == 4
    assert not [p for p in cache.tmp.iterdir() if not p.name.startswith("trash.")]  # no half-written leftovers


@pytest.mark.parametrize("body, message, code", [
    ("grid: {cut.epsilon: 0.01}\n", "must be a non-empty list", 2),
    ("grid: {cut.nonsense: [1, 2]}\n", "unknown key 'cut.nonsense'", 2),
    ("colour: red\n", "unknown sweep key 'colour'", 2),
    ("until: develop\n", "varies nothing", 2),
    ("inputs: [missing.obj, other.obj]\n", "does not exist", 3),   # an input-mesh problem, as in `run`
])
def test_bad_sweep_files_give_one_clear_line(tmp_path, base, capsys, body, message, code):
    path = sweep_file(tmp_path, body)
    assert main(["sweep", str(path), "--out", str(tmp_path / "out"), "--quiet"]) == code
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and message in err and str(path) in err and "Traceback" not in err


def test_unreachable_scheduler_is_a_clear_error(tmp_path, base):
    path = sweep_file(tmp_path, "grid: {coarsen.target_faces: [200, 260]}\nuntil: coarsen\n")
    with pytest.raises(ConfigError, match="cannot reach a Dask scheduler"):
        run_sweep(load_sweep(path), tmp_path / "out", scheduler="tcp://127.0.0.1:1", quiet=True)


def test_runs_on_an_existing_cluster_given_by_address(tmp_path, base):
    from distributed import LocalCluster

    path = sweep_file(tmp_path, "grid: {coarsen.target_faces: [200, 260]}\nuntil: coarsen\n")
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster:
        out = run_sweep(load_sweep(path), tmp_path / "out", scheduler=cluster.scheduler_address, quiet=True,
                        reports=False)
        assert [v.status for v in out.variants] == ["ok", "ok"]
        assert len(cluster.scheduler_info["workers"]) == 1  # the cluster was used, not closed by the sweep
    faces = [v.manifest["stages"]["coarsen"]["metrics"]["faces"] for v in out.variants]
    assert abs(faces[0] - 200) <= 30 and abs(faces[1] - 260) <= 30

"""Engine: DAG order, cache hits and invalidation, atomic run folders, determinism, manifests."""

import json
from pathlib import Path

import numpy as np
import pytest
from pydantic import Field

from pipeline.artifacts import MeshArtifact
from pipeline.config import StageConfig, load_run_config
from pipeline.engine import INPUT, Runner, Stage, discover_stages, stages_needed, topological_order
from pipeline.errors import ConfigError

from tests.meshdata import MESHES
THIS = (Path(__file__),)
CALLS: list[str] = []


class ScaleConfig(StageConfig):
    factor: float = Field(1.0, gt=0)


class ShiftConfig(StageConfig):
    dz: float = 0.0


def run_scale(inputs, cfg, ctx):
    CALLS.append("scale")
    m = inputs[INPUT]
    return MeshArtifact(V=m.V * cfg.factor, F=m.F, metrics={"faces": len(m.F)})


def run_shift(inputs, cfg, ctx):
    CALLS.append("shift")
    m = inputs["scale"]
    (ctx.workdir / "note.txt").write_text(f"dz={cfg.dz}\n")
    return MeshArtifact(V=m.V + [0, 0, cfg.dz], F=m.F, vertex_fields={"z": m.V[:, 2]}, metrics={"dz": cfg.dz})


def run_side(inputs, cfg, ctx):
    CALLS.append("side")
    m = inputs[INPUT]
    return MeshArtifact(V=m.V, F=m.F[:, ::-1], metrics={})


def preview_none(artifact, path):
    path.write_bytes(b"\x89PNG fake preview for tests")


REGISTRY = topological_order({
    "shift": Stage("shift", "dummy downstream", ("scale",), ShiftConfig, run_shift, preview_none, THIS),
    "scale": Stage("scale", "dummy first stage", (INPUT,), ScaleConfig, run_scale, preview_none, THIS),
    "side": Stage("side", "dummy sibling", (INPUT,), ShiftConfig, run_side, None, THIS),
})


def make_config(tmp_path, overrides=(), mesh="hemisphere.obj"):
    tmp_path.mkdir(parents=True, exist_ok=True)
    path = tmp_path / "run.yaml"
    path.write_text(f"input: {MESHES / mesh}\nname: t\n")
    models = {n: s.config_model for n, s in REGISTRY.items()}
    return load_run_config(path, models, list(overrides))


def run(tmp_path, overrides=(), **kw):
    CALLS.clear()
    cfg = make_config(tmp_path, overrides)
    return Runner(cfg, tmp_path / "out", registry=REGISTRY, quiet=True).run(**kw)


def statuses(manifest):
    return {n: r["status"] for n, r in manifest["stages"].items()}


def test_topological_order_and_until():
    assert list(REGISTRY) == ["scale", "side", "shift"]
    assert stages_needed(REGISTRY, "shift") == ["scale", "shift"]
    assert stages_needed(REGISTRY, "side") == ["side"]
    with pytest.raises(ConfigError, match="did you mean 'shift'"):
        stages_needed(REGISTRY, "shfit")
    # a stage whose upstream stage is absent or misspelled is a config error naming both
    with pytest.raises(ConfigError, match="stage 'shift' takes input 'scale', which is not a stage"):
        topological_order({"shift": REGISTRY["shift"]})
    typo = Stage("shift", "", ("scael",), ShiftConfig, run_shift, None, THIS)
    with pytest.raises(ConfigError, match="did you mean 'scale'"):
        topological_order({"scale": REGISTRY["scale"], "shift": typo})
    a = Stage("a", "", ("b",), ShiftConfig, run_shift, None, THIS)
    b = Stage("b", "", ("a",), ShiftConfig, run_shift, None, THIS)
    with pytest.raises(ConfigError, match="cycle"):
        topological_order({"a": a, "b": b})


def test_cache_hits_and_invalidation(tmp_path):
    first = run(tmp_path)
    assert statuses(first) == {"scale": "ran", "side": "ran", "shift": "ran"}
    again = run(tmp_path)
    assert statuses(again) == {"scale": "cached", "side": "cached", "shift": "cached"}
    assert CALLS == []
    downstream = run(tmp_path, ["shift.dz=1.5"])
    assert statuses(downstream) == {"scale": "cached", "side": "cached", "shift": "ran"}
    assert CALLS == ["shift"]
    upstream = run(tmp_path, ["scale.factor=2", "shift.dz=1.5"])
    assert statuses(upstream) == {"scale": "ran", "side": "cached", "shift": "ran"}
    assert upstream["stages"]["scale"]["key"] != first["stages"]["scale"]["key"]
    assert upstream["stages"]["side"]["key"] == first["stages"]["side"]["key"]


def test_manifest_contents(tmp_path):
    manifest = run(tmp_path, ["shift.dz=0.25"])
    on_disk = json.loads((tmp_path / "out" / "t" / "manifest.json").read_text())
    assert on_disk["config"]["shift"] == {"dz": 0.25}
    assert on_disk["config"]["scale"] == {"factor": 1.0}
    assert on_disk["versions"]["numpy"] == np.__version__
    rec = on_disk["stages"]["shift"]
    assert rec["status"] == "ran" and len(rec["key"]) == 64
    assert rec["metrics"]["dz"] == 0.25 and rec["metrics"]["seconds"] >= 0
    assert "shift/files/note.txt" in rec["artifacts"] and rec["preview"] == "shift/preview.png"
    for rel in rec["artifacts"]:
        assert (tmp_path / "out" / "t" / rel).is_file()
    art = MeshArtifact.load(tmp_path / "out" / "t" / "shift" / "artifact")
    assert np.allclose(art.vertex_fields["z"], art.V[:, 2] - 0.25)
    assert manifest["run_dir"] == str(tmp_path / "out" / "t")


def test_same_config_twice_gives_identical_bytes(tmp_path):
    a = run(tmp_path / "a")
    b = run(tmp_path / "b")
    ra, rb = Path(a["run_dir"]), Path(b["run_dir"])
    files = sorted(p.relative_to(ra) for p in ra.rglob("*") if p.is_file() and p.name != "manifest.json")
    assert files
    for rel in files:
        assert (ra / rel).read_bytes() == (rb / rel).read_bytes(), rel


def test_corrupted_entry_is_recomputed(tmp_path):
    first = run(tmp_path)
    entry = tmp_path / "out" / "cache" / "entries" / first["stages"]["scale"]["key"]
    (entry / "artifact" / "arrays.npz").write_bytes(b"garbage")
    again = run(tmp_path)
    assert again["stages"]["scale"]["status"] == "ran"
    assert again["stages"]["shift"]["status"] == "cached"  # same key: its own entry is intact


def test_failing_stage_leaves_no_entry_and_keeps_old_run(tmp_path):
    run(tmp_path)
    old_manifest = (tmp_path / "out" / "t" / "manifest.json").read_text()

    def boom(inputs, cfg, ctx):
        (ctx.workdir / "partial.txt").write_text("half")
        raise KeyboardInterrupt

    reg = dict(REGISTRY)
    reg["shift"] = Stage("shift", "", ("scale",), ShiftConfig, boom, None, THIS)
    cfg = make_config(tmp_path, ["shift.dz=9"])
    with pytest.raises(KeyboardInterrupt):
        Runner(cfg, tmp_path / "out", registry=reg, quiet=True).run()
    cache = tmp_path / "out" / "cache"
    assert list((cache / "tmp").iterdir()) == []
    assert (tmp_path / "out" / "t" / "manifest.json").read_text() == old_manifest
    assert not [p for p in (tmp_path / "out").iterdir() if p.name.startswith(".")]


def test_force_recomputes(tmp_path):
    run(tmp_path)
    forced = run(tmp_path, force=True)
    assert set(statuses(forced).values()) == {"ran"}


def test_real_stages_are_discovered():
    registry = discover_stages()
    assert "coarsen" in registry
    assert registry["coarsen"].inputs == (INPUT,)
    for stage in registry.values():
        assert stage.config_model.model_config.get("extra") == "forbid"
        assert stage.schema is not None and stage.schema.describe()


def test_a_stage_module_without_a_schema_is_refused():
    import types

    from pipeline.engine import stage_from_module

    module = types.ModuleType("stages.noschema")
    module.Config, module.run = ShiftConfig, run_shift
    module.__file__ = __file__
    with pytest.raises(ConfigError, match="declares no ARTIFACT schema"):
        stage_from_module(module)


def test_outputs_and_inputs_are_checked_against_the_schema(tmp_path):
    """A stage returning an undeclared array fails when it returns; a committed entry that no longer
    matches its stage's schema fails when the next stage reads it."""
    from pipeline.artifacts import ArtifactSchema, ArtifactSchemaError, vertex

    z = ArtifactSchema(vertex_fields=(vertex("z", "float64", (), "height before the shift"),), metrics={"dz": "shift"})
    reg = dict(REGISTRY)
    reg["shift"] = Stage("shift", "", ("scale",), ShiftConfig, run_shift, None, THIS, schema=ArtifactSchema())
    cfg = make_config(tmp_path)
    with pytest.raises(ArtifactSchemaError, match="shift output: vertex field 'z' is not declared"):
        Runner(cfg, tmp_path / "out", registry=reg, quiet=True).run()
    assert not list((tmp_path / "out" / "cache" / "entries").glob("*/artifact/vertex*"))
    reg["shift"] = Stage("shift", "", ("scale",), ShiftConfig, run_shift, None, THIS, schema=z)
    Runner(cfg, tmp_path / "out", registry=reg, quiet=True).run()
    # the committed shift entry, read back by a stage whose schema no longer matches it
    import zipfile

    from pipeline.engine import read_stage_artifact

    entry = next(p for p in (tmp_path / "out" / "cache" / "entries").iterdir()
                 if "vertex.z.npy" in zipfile.ZipFile(p / "artifact" / "arrays.npz").namelist())
    read_stage_artifact(reg["shift"], entry / "artifact")
    strict = ArtifactSchema(vertex_fields=(vertex("w", "float64", (), "a field the old entry lacks"),))
    changed = Stage("shift", "", ("scale",), ShiftConfig, run_shift, None, THIS, schema=strict)
    with pytest.raises(ArtifactSchemaError, match="shift artifact read from .*: vertex field 'z' is not declared"):
        read_stage_artifact(changed, entry / "artifact")


def test_schema_checks_dtypes_shared_sizes_and_pointers():
    from pipeline.artifacts import ArtifactSchema, ArtifactSchemaError, array, face

    V, F = np.zeros((4, 3)), np.array([[0, 1, 2], [0, 2, 3]])
    schema = ArtifactSchema(face_fields=(face("piece", "int64", (), "piece"),),
                            arrays=(array("ends", "float64", ("k", 2, 3), "ends"),
                                    array("ptr", "int64", ("k+1",), "pointers"),
                                    array("extra", "bool", ("*",), "anything", optional=True)),
                            metrics={"pieces": "pieces"})
    good = dict(face_fields={"piece": np.zeros(2, np.int64)},
                arrays={"ends": np.zeros((5, 2, 3)), "ptr": np.zeros(6, np.int64)}, metrics={"pieces": 1})
    schema.check(MeshArtifact(V=V, F=F, **good), "t")
    bad = [
        (dict(good, face_fields={"piece": np.zeros(2)}), "dtype float64, declared int64"),
        (dict(good, face_fields={}), "declared face field 'piece' is missing"),
        (dict(good, arrays={"ends": np.zeros((5, 2, 3)), "ptr": np.zeros(5, np.int64)}), "k\\+1 with k = 5"),
        (dict(good, arrays={**good["arrays"], "ends": np.zeros((5, 3))}), "declared \\(k, 2, 3\\)"),
        (dict(good, arrays={**good["arrays"], "other": np.zeros(1)}), "array 'other' is not declared"),
        (dict(good, metrics={}), "declared metric 'pieces' is missing"),
    ]
    for kwargs, message in bad:
        with pytest.raises(ArtifactSchemaError, match=message):
            schema.check(MeshArtifact(V=V, F=F, **kwargs), "t")


def test_an_interrupted_report_never_replaces_a_complete_run(tmp_path):
    """The report is written into the new run folder before it is swapped in: an interrupt there leaves
    the previous complete run (with its report) in place and no staging folder behind."""
    cfg = make_config(tmp_path)

    def report(folder):
        (folder / "index.html").write_text("report")

    Runner(cfg, tmp_path / "out", registry=REGISTRY, quiet=True).run(finalize=report)
    run_dir = tmp_path / "out" / "t"
    before = {p.relative_to(run_dir): p.read_bytes() for p in run_dir.rglob("*") if p.is_file()}

    def interrupted(folder):
        (folder / "index.html").write_text("half a rep")
        raise KeyboardInterrupt

    cfg2 = make_config(tmp_path, ["shift.dz=3"])
    with pytest.raises(KeyboardInterrupt):
        Runner(cfg2, tmp_path / "out", registry=REGISTRY, quiet=True).run(finalize=interrupted)
    after = {p.relative_to(run_dir): p.read_bytes() for p in run_dir.rglob("*") if p.is_file()}
    assert after == before and after[Path("index.html")] == b"report"
    assert not [p for p in (tmp_path / "out").iterdir() if p.name.startswith(".")]


def test_isolated_stages_give_the_same_bytes_and_user_errors_pass_through(tmp_path):
    """Stages computed in a child process commit the same entries; a DevfabError raised in the child
    reaches the caller as itself."""
    from pipeline.errors import DegenerateMeshError

    a = Runner(make_config(tmp_path / "a"), tmp_path / "a" / "out", registry=REGISTRY, quiet=True).run()
    b = Runner(make_config(tmp_path / "b"), tmp_path / "b" / "out", registry=REGISTRY, quiet=True,
               isolate=True).run()
    ra, rb = Path(a["run_dir"]), Path(b["run_dir"])
    for p in ra.rglob("*"):
        if p.is_file() and p.name != "manifest.json":
            assert (rb / p.relative_to(ra)).read_bytes() == p.read_bytes(), p

    def bad(inputs, cfg, ctx):
        raise DegenerateMeshError("shift: the mesh is degenerate; repair it.")

    reg = dict(REGISTRY)
    reg["shift"] = Stage("shift", "", ("scale",), ShiftConfig, bad, None, THIS)
    with pytest.raises(DegenerateMeshError, match="the mesh is degenerate"):
        Runner(make_config(tmp_path / "c", ["shift.dz=2"]), tmp_path / "c" / "out", registry=reg, quiet=True,
               isolate=True).run()


def test_parent_idle_work_runs_while_the_child_works_and_never_delays_the_answer():
    """call_in_child's ``idle`` pieces run in the parent only after ``idle_after`` seconds of the
    child's work, one per poll, until one returns False; a child that answers sooner gets no idle
    call; the child's result is returned either way."""
    import os
    import time

    from pipeline.isolation import call_in_child

    calls = []

    def piece():
        calls.append(os.getpid())
        time.sleep(0.05)
        return len(calls) < 3                      # three pieces of work, then none left

    def slow():
        time.sleep(1.0)
        return os.getpid()

    child = call_in_child(slow, idle=piece, idle_after=0.2)
    assert child != os.getpid() and calls == [os.getpid()] * 3     # in the parent, stopped when done
    calls.clear()
    assert call_in_child(lambda: 7, idle=piece, idle_after=5.0) == 7 and calls == []


def test_isolated_run_draws_the_report_figures_while_a_later_stage_works(tmp_path):
    """With ``isolate`` the parent draws a computed stage's report figures while it waits for a later
    stage child (one that works longer than call_in_child's idle delay); the report then reuses them
    (drawn once, before the report), they are the bytes a plain run's report draws, and the folder
    they were drawn in is gone after the run."""
    import time

    from pipeline.reports.figures import draw_stage_figures
    from pipeline.reports.run import write_run_report

    drawn = []

    def figures_scale(artifact, folder):
        drawn.append(len(artifact.F))
        (folder / "faces.txt").write_text(f"{len(artifact.F)} faces\n")
        return [("faces", "faces.txt")]

    def run_slow_shift(inputs, cfg, ctx):
        time.sleep(3.0)
        return run_shift(inputs, cfg, ctx)

    reg = dict(REGISTRY)
    reg["scale"] = Stage("scale", "", (INPUT,), ScaleConfig, run_scale, preview_none, THIS, figures=figures_scale)
    reg["shift"] = Stage("shift", "", ("scale",), ShiftConfig, run_slow_shift, preview_none, THIS)
    reg = topological_order(reg)
    before_report = []

    def report(folder):
        before_report.append(len(drawn))
        return write_run_report(folder, reg)

    iso = Runner(make_config(tmp_path / "a"), tmp_path / "a" / "out", registry=reg, quiet=True, isolate=True,
                 predraw=draw_stage_figures)
    a = Path(iso.run(until="shift", finalize=report)["run_dir"])
    assert before_report == [1] and len(drawn) == 1          # drawn during the run, reused by the report
    drawn.clear()
    b = Path(Runner(make_config(tmp_path / "b"), tmp_path / "b" / "out", registry=reg, quiet=True)
             .run(until="shift", finalize=lambda f: write_run_report(f, reg))["run_dir"])
    assert len(drawn) == 1                                    # a plain run draws them in its report
    files = sorted(p.relative_to(b / "report") for p in (b / "report").rglob("*") if p.is_file())
    assert files and files == sorted(p.relative_to(a / "report") for p in (a / "report").rglob("*") if p.is_file())
    assert all((a / "report" / f).read_bytes() == (b / "report" / f).read_bytes() for f in files)
    assert not [p for p in (tmp_path / "a" / "out").iterdir() if p.name.startswith(".")]

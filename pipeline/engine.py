"""Stage registry, DAG resolution, cache keys, running, and the run manifest.

A stage is a module in the ``stages`` package exporting ``Config`` (a pydantic model), ``run(inputs,
config, context) -> artifact``, ``ARTIFACT`` (the :class:`~pipeline.artifacts.ArtifactSchema` of what it
returns) and optionally ``preview(artifact, png_path)``, ``figures(artifact, folder)`` (the pictures the
run report shows for it), ``NAME``, ``DESCRIPTION`` and ``INPUTS`` (upstream stage names; ``"input"`` is
the input mesh). The engine discovers them, so a new stage plugs in by adding its module, with no
engine change. Every artifact is checked against its stage's schema when the stage returns it and
when the next stage reads it.

Cache key (DESIGN.md) = SHA-256 of canonical JSON of (stage name, stage code version — the project
modules the stage imports, transitively, and the versions of the libraries they import — stage
config, keys of its inputs); the input mesh's key is the hash of its welded geometry. Changing one
stage's config therefore reruns that stage and its dependants, nothing else.
"""

from __future__ import annotations

import hashlib
import importlib
import json
import os
import pkgutil
import platform
import shutil
import signal
import sys
import tempfile
import time
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from pipeline.artifacts import ArtifactSchema, MeshArtifact, load_artifact
from pipeline.blaskernels import blas_kernels_in_use
from pipeline.cache import Cache, sha256_file
from pipeline.codeversion import code_version
from pipeline.config import RunConfig, StageConfig, canonical_json
from pipeline.errors import ConfigError
from pipeline.io import check_mesh_file
from pipeline.isolation import call_in_child

INPUT = "input"
VERSIONED_PACKAGES = ("devfab", "numpy", "numba", "scipy", "trimesh", "fast-simplification", "shapely", "ezdxf",
                      "cadquery-ocp", "pydantic", "PyYAML", "matplotlib", "pillow", "Hershey-Fonts", "tqdm",
                      "distributed")
# Libraries most stages (or their previews) import: with ``isolate`` the parent imports them once before
# the first fork, so every stage child inherits them instead of importing them again (~0.3-0.5 s each).
SHARED_MODULES = ("matplotlib.pyplot", "matplotlib.collections", "mpl_toolkits.mplot3d", "scipy.sparse",
                  "scipy.sparse.linalg", "scipy.spatial", "shapely")


# Heavy libraries a single later stage imports (milling: OpenCascade, ~1-2 s; scipy.interpolate; sheets:
# ezdxf): the parent imports them while it waits for a long stage child (see BackgroundImports).
BACKGROUND_MODULES = ("OCP", "scipy.interpolate", "ezdxf")


class BackgroundImports:
    """The ``idle`` work of :func:`~pipeline.isolation.call_in_child` for the Runner: one module of
    ``names`` imported per call, so the children forked after it start with it loaded. A module that
    fails to import is skipped (the stage that needs it reports the error itself)."""

    def __init__(self, names=BACKGROUND_MODULES):
        self.todo = [n for n in names if n not in sys.modules]

    def keep_used_by(self, stages) -> None:
        """Keep only the modules whose top-level package the code of ``stages`` imports (their
        :func:`~pipeline.codeversion.module_closure`): ``--until develop`` imports no OpenCascade."""
        from pipeline.codeversion import module_closure

        used = set()
        for stage in stages:
            if stage.module:
                used.update(module_closure(stage.module)[1])
        self.todo = [n for n in self.todo if n.split(".")[0] in used]

    def __call__(self) -> bool:
        if self.todo:
            name = self.todo.pop(0)
            try:
                importlib.import_module(name)
            except Exception:  # noqa: BLE001 - optional here; the stage's own import raises it
                pass
        return bool(self.todo)


def preload_shared_modules() -> None:
    """Import :data:`SHARED_MODULES` (matplotlib on its non-interactive Agg backend, the one every
    preview and figure uses), so that forked stage children start with them loaded."""
    import matplotlib

    matplotlib.use("Agg")
    for name in SHARED_MODULES:
        importlib.import_module(name)


@dataclass(frozen=True)
class Stage:
    """One registered stage: what it is called, what it needs, how it is configured and run."""

    name: str
    description: str
    inputs: tuple[str, ...]
    config_model: type[StageConfig]
    run: Callable[..., Any]
    preview: Callable[[Any, Path], None] | None = None
    source_files: tuple[Path, ...] = ()
    schema: ArtifactSchema | None = None   # None only for ad-hoc stages built in tests
    module: str | None = None              # the stage's module: its import closure is its code version
    figures: Callable[[Any, Path], list] | None = None
    check: Callable[[Mapping[str, StageConfig]], None] | None = None   # cross-stage config checks


def stage_from_module(module) -> Stage:
    """Build a Stage from a module following the stage protocol (Config, run, ARTIFACT, preview,
    figures, NAME, INPUTS)."""
    name = getattr(module, "NAME", module.__name__.rsplit(".", 1)[-1])
    doc = (module.__doc__ or "").strip().splitlines()
    schema = getattr(module, "ARTIFACT", None)
    if not isinstance(schema, ArtifactSchema):
        raise ConfigError(f"stage module {module.__name__} declares no ARTIFACT schema (an "
                          "ArtifactSchema of the arrays it writes); add one.")
    return Stage(name=name, description=getattr(module, "DESCRIPTION", doc[0] if doc else name),
                 inputs=tuple(getattr(module, "INPUTS", (INPUT,))), config_model=module.Config,
                 run=module.run, preview=getattr(module, "preview", None),
                 module=module.__name__, schema=schema,
                 figures=getattr(module, "figures", None), check=getattr(module, "check_run", None))


def discover_stages() -> dict[str, Stage]:
    """Every stage module in the ``stages`` package, in dependency (topological) order."""
    import stages as package

    found = {}
    for info in sorted(pkgutil.iter_modules(package.__path__), key=lambda i: i.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"stages.{info.name}")
        if hasattr(module, "Config") and hasattr(module, "run"):
            stage = stage_from_module(module)
            found[stage.name] = stage
    return topological_order(found)


def topological_order(registry: Mapping[str, Stage]) -> dict[str, Stage]:
    """Registry re-ordered so each stage follows its inputs. A stage whose input names no stage (a
    typo, a missing module) or that depends on itself through others is a ConfigError."""
    import difflib

    for name, stage in registry.items():
        for i in stage.inputs:
            if i != INPUT and i not in registry:
                near = difflib.get_close_matches(i, list(registry) + [INPUT], n=1)
                hint = f"did you mean {near[0]!r}?" if near else f"stages are: {', '.join(registry)}."
                raise ConfigError(f"stage {name!r} takes input {i!r}, which is not a stage; {hint}")
    ordered: dict[str, Stage] = {}
    pending = dict(registry)
    while pending:
        ready = [n for n, s in pending.items() if all(i == INPUT or i in ordered for i in s.inputs)]
        if not ready:
            raise ConfigError(f"stages {', '.join(sorted(pending))} depend on each other in a cycle; "
                              "fix their INPUTS.")
        for n in sorted(ready):
            ordered[n] = pending.pop(n)
    return ordered


def check_run_config(registry: Mapping[str, Stage], config: RunConfig, until: str | None = None) -> None:
    """The ``check_run`` of every stage that will run (``--until``) on the whole validated config:
    checks that need several stages' settings, like the face count a subdivision schedule reaches,
    before anything runs."""
    for name in stages_needed(registry, until):
        if registry[name].check is not None:
            registry[name].check(config.stages)


def stages_needed(registry: Mapping[str, Stage], until: str | None) -> list[str]:
    """Names of the stages to run for ``--until``: the stage and its ancestors, in order."""
    if until is None:
        return list(registry)
    if until not in registry:
        import difflib
        near = difflib.get_close_matches(until, list(registry), n=1)
        hint = f"; did you mean {near[0]!r}?" if near else f"; available: {', '.join(registry)}."
        raise ConfigError(f"--until {until!r} is not a stage{hint}")
    need, todo = set(), [until]
    while todo:
        n = todo.pop()
        if n in need or n == INPUT:
            continue
        need.add(n)
        todo.extend(registry[n].inputs)
    return [n for n in registry if n in need]


def stage_code_version(stage: Stage) -> str:
    """Digest of the code a stage runs: every project module its module imports, transitively, and
    the versions of the libraries they import (:func:`pipeline.codeversion.code_version`), plus any
    extra ``source_files`` (ad-hoc stages). Editing any of them, or upgrading such a library, reruns
    the stage."""
    h = hashlib.sha256(code_version(stage.module).encode() if stage.module else b"")
    for path in stage.source_files:
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def stage_key(stage: Stage, config: StageConfig, input_keys: Mapping[str, str]) -> str:
    """Cache key = SHA-256 of canonical JSON of (name, code version, config, input keys)."""
    payload = {"stage": stage.name, "code": stage_code_version(stage),
               "config": config.model_dump(mode="json"), "inputs": dict(sorted(input_keys.items()))}
    return hashlib.sha256(canonical_json(payload).encode()).hexdigest()


def geometry_key(V: np.ndarray, F: np.ndarray) -> str:
    """Key of an input mesh: SHA-256 of its welded vertex and face arrays (not of the file's bytes)."""
    h = hashlib.sha256(b"devfab-geometry-v1")
    h.update(np.ascontiguousarray(V, dtype="<f8").tobytes())
    h.update(np.ascontiguousarray(F, dtype="<i8").tobytes())
    return h.hexdigest()


def package_versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in VERSIONED_PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    out["openblas_kernels"] = blas_kernels_in_use()
    return out


class _NullProgress:
    def __init__(self, *args, **kwargs):
        pass

    def update(self, n=1):
        pass

    def set_postfix(self, *args, **kwargs):
        pass

    def set_description(self, *args, **kwargs):
        pass

    def close(self):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


@dataclass(frozen=True)
class StageContext:
    """What a running stage may use: a private folder for extra output files, progress reporting, and
    notes — one sentence each, for things the user should know although nothing failed (a target the
    input cannot reach); they go into the cache entry, the manifest and the terminal."""

    workdir: Path
    quiet: bool = True
    stage: str = ""
    notes: list = field(default_factory=list)

    def note(self, message: str) -> None:
        """Record one sentence for the user (shown after the run, kept with the cached result)."""
        self.notes.append(str(message))

    def progress(self, total: int | None = None, desc: str = "", unit: str = "it"):
        """A progress bar (tqdm on stderr), or a silent stand-in when the run is quiet."""
        if self.quiet:
            return _NullProgress()
        from tqdm import tqdm
        return tqdm(total=total, desc=f"{self.stage}: {desc}" if desc else self.stage, unit=unit,
                    leave=False, file=sys.stderr, dynamic_ncols=True, mininterval=0.2,
                    disable=None)  # None: shown on a terminal, silent when stderr is a file or pipe


@dataclass
class StageRecord:
    name: str
    status: str  # "ran" | "cached"
    key: str
    seconds: float          # wall time this run spent on the stage (cache lookup only, if cached)
    compute_seconds: float  # time the stage's run() took when its cache entry was computed
    metrics: dict
    artifacts: list[str] = field(default_factory=list)
    preview: str | None = None
    notes: list[str] = field(default_factory=list)


def stage_record(name: str, status: str, key: str, entry: Path, seconds: float) -> StageRecord:
    """The manifest record of a committed entry: its compute time, notes and metrics come from the entry."""
    meta = json.loads((entry / "ENTRY.json").read_text())
    art_meta = json.loads((entry / "artifact" / "artifact.json").read_text())
    return StageRecord(name=name, status=status, key=key, seconds=round(seconds, 6),
                       compute_seconds=meta["seconds"], metrics=art_meta["metrics"], notes=list(meta.get("notes", [])))


def input_mesh_artifact(path: Path, quiet: bool = True) -> MeshArtifact:
    """The input mesh file as an artifact (welded geometry, the loading report as metrics); unless
    ``quiet``, with a progress bar of the reading and cleaning on stderr."""
    from pipeline.io import read_mesh

    with InputProgress(quiet) as progress:
        loaded = read_mesh(path, progress=progress)
    report = {k: v for k, v in loaded.report.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}
    return MeshArtifact(V=loaded.V, F=loaded.F, metrics=report)


class InputProgress:
    """``with InputProgress(quiet) as progress``: a tqdm bar (stderr, a terminal only) of the input's
    reading and cleaning, in percent, fed by ``progress(fraction done, what)``; None when quiet."""

    def __init__(self, quiet: bool):
        self.bar = None
        if not quiet:
            from tqdm import tqdm
            self.bar = tqdm(total=100, desc="input", unit="%", leave=False, file=sys.stderr, dynamic_ncols=True,
                            mininterval=0.2, disable=None, bar_format="{desc}: {percentage:3.0f}%|{bar}| {elapsed}")

    def __enter__(self):
        return None if self.bar is None else self.update

    def update(self, fraction: float, what: str) -> None:
        self.bar.set_description(f"input: {what}", refresh=False)
        self.bar.update(max(int(100 * fraction) - self.bar.n, 0))

    def __exit__(self, *exc):
        if self.bar is not None:
            self.bar.close()
        return False


def compute_entry(stage: Stage, config: StageConfig, inputs: Mapping[str, Any], cache: Cache, key: str,
                  quiet: bool = True) -> tuple[Path, Any]:
    """Run one stage on its input artifacts and commit the result to ``cache`` under ``key``.

    The entry holds ``artifact/`` (the stage's typed output), ``files/`` (extra files the stage wrote
    into its work folder, if any) and ``preview.png``. Returns (entry directory, artifact). Both the
    single-run Runner and sweep workers commit entries through this function, so a stage computed in
    a sweep is byte for byte the one ``devfab run`` computes.
    """
    holder = {}

    def build(tmp: Path) -> dict:
        files = tmp / "files"
        files.mkdir()
        ctx = StageContext(workdir=files, quiet=quiet, stage=stage.name)
        t0 = time.perf_counter()
        result = stage.run(inputs, config, ctx)
        seconds = time.perf_counter() - t0
        if stage.schema is not None:
            stage.schema.check(result, f"{stage.name} output")
        if not any(files.iterdir()):
            files.rmdir()  # the stage wrote no extra files: publish no empty folder
        result.save(tmp / "artifact")
        if stage.preview is not None:
            stage.preview(result, tmp / "preview.png")
        holder["result"] = result
        return {"stage": stage.name, "seconds": round(seconds, 6), "notes": ctx.notes}

    entry = cache.put(key, build)
    return entry, holder["result"]


def read_stage_artifact(stage: Stage | None, folder: Path):
    """Load a stage's committed artifact and check it against the stage's schema (``None``: the input
    mesh, or an ad-hoc stage without a schema)."""
    art = load_artifact(folder)
    if stage is not None and stage.schema is not None:
        stage.schema.check(art, f"{stage.name} artifact read from {folder}")
    return art


def input_artifact_path(cache: Cache, key: str) -> Path:
    """The artifact folder of a committed cache entry (a stage output or a stored input mesh)."""
    entry = cache.get(key)
    if entry is None:
        raise RuntimeError(f"cache entry {key[:16]} is missing from {cache.root}")
    return entry / "artifact"


def publish_run(config: RunConfig, out_root: Path, cache: Cache, records: list[StageRecord], input_key: str,
                extra: Mapping[str, Any] | None = None, finalize: Callable[[Path], Any] | None = None,
                figures_from: Path | None = None) -> dict:
    """Copy each stage's cache entry into a fresh ``out_root/<run name>/`` and swap it in place of the
    old one; write ``manifest.json`` (resolved config, versions, per-stage status/key/timings/metrics/
    files, plus ``extra``), then ``finalize(staging folder)`` (the run report), all before the swap:
    a run folder is only ever replaced by a complete one. SIGINT/SIGTERM are held during the two
    renames of the swap, so a reader never sees the old folder gone and the new one not yet there.
    ``figures_from``: a folder whose ``report/<stage>/`` figure folders (stamped with their stage's
    cache key, :mod:`pipeline.reports.figures`) were drawn during the run; they replace the previous
    run's, and the report reuses those whose key matches."""
    out_root = Path(out_root)
    run_dir = out_root / config.name
    out_root.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{config.name}.", dir=out_root))
    try:
        for rec in records:
            entry = cache.entry_dir(rec.key)
            dest = staging / rec.name
            shutil.copytree(entry, dest, ignore=shutil.ignore_patterns("ENTRY.json"))
            rec.artifacts = sorted(p.relative_to(staging).as_posix() for p in dest.rglob("*") if p.is_file())
            if (dest / "preview.png").exists():
                rec.preview = f"{rec.name}/preview.png"
        manifest = {
            "run": config.name,
            "config": config.resolved(),
            "config_source": config.source,
            "versions": package_versions(),
            "input_key": input_key,
            **(dict(extra) if extra else {}),
            "stages": {r.name: {"status": r.status, "key": r.key, "seconds": r.seconds,
                                "compute_seconds": r.compute_seconds,
                                "metrics": {**r.metrics, "seconds": r.compute_seconds}, "artifacts": r.artifacts,
                                "preview": r.preview, "notes": r.notes}
                       for r in records},
        }
        (staging / "manifest.json").write_text(json.dumps(manifest, indent=2, sort_keys=False) + "\n")
        if (run_dir / "report").is_dir():  # report plots are keyed by stage keys; the report reuses them
            shutil.copytree(run_dir / "report", staging / "report")
        drawn = Path(figures_from) / "report" if figures_from is not None else None
        if drawn is not None and drawn.is_dir():
            for folder in drawn.iterdir():
                shutil.rmtree(staging / "report" / folder.name, ignore_errors=True)
                shutil.copytree(folder, staging / "report" / folder.name)
        if finalize is not None:
            finalize(staging)
        old = None
        held = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
        try:
            if run_dir.exists():
                old = out_root / f".{config.name}.old.{os.getpid()}"
                os.rename(run_dir, old)
            os.rename(staging, run_dir)
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, held)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    manifest["run_dir"] = str(run_dir)
    return manifest


class Runner:
    """Runs a RunConfig's stages through the cache and writes ``out/<run>/``.

    With ``isolate`` (what ``devfab run`` uses) each stage that has to be computed runs in a forked
    child process (:func:`pipeline.isolation.call_in_child`), so Ctrl-C or SIGTERM stops it at once
    even inside a C extension; the child commits its cache entry and the parent reads it back. While
    it waits, the parent draws the report figures of the stages computed before with ``predraw(folder,
    stage, key)`` (the report's :func:`~pipeline.reports.figures.draw_stage_figures`, given by the
    caller) and imports :data:`BACKGROUND_MODULES` (:meth:`_idle`)."""

    def __init__(self, config: RunConfig, out_root: Path, registry: Mapping[str, Stage] | None = None,
                 cache_root: Path | None = None, quiet: bool = False, log: Callable[[str], None] | None = None,
                 isolate: bool = False, predraw: Callable[[Path, Stage, str], Any] | None = None):
        self.config = config
        self.isolate = isolate
        self.registry = dict(registry) if registry is not None else discover_stages()
        self.out_root = Path(out_root)
        self.cache = Cache(cache_root if cache_root is not None else self.out_root / "cache")
        self.quiet = quiet
        self.log = log or (lambda msg: None if quiet else print(msg, file=sys.stderr))
        self._artifacts: dict[str, Any] = {}
        self._keys: dict[str, str] = {}
        self._background = BackgroundImports() if isolate else None
        self._predraw = predraw if isolate else None
        self._figure_queue: list[tuple[Stage, str, Path]] = []   # computed stages whose figures to draw
        self._figures_dir: Path | None = None                      # where they were drawn (see _idle)

    # -- input ---------------------------------------------------------------------------------
    def input_key(self) -> str:
        """Geometry key of the input, memoised by the file's bytes so a cached run need not parse it."""
        check_mesh_file(self.config.input)   # a regular file of bounded size: hashing it ends
        digest = sha256_file(self.config.input)
        key = self.cache.input_key_memo(digest)
        if key is None:
            art = input_mesh_artifact(self.config.input, self.quiet)
            key = geometry_key(art.V, art.F)
            self._artifacts[INPUT] = art
            self.cache.remember_input_key(digest, key)
        return key

    def artifact(self, name: str):
        """The artifact of an input or stage, loaded from the cache on first use."""
        if name not in self._artifacts:
            if name == INPUT:
                self._artifacts[name] = input_mesh_artifact(self.config.input, self.quiet)
            else:
                entry = self.cache.get(self._keys[name])
                if entry is None:
                    raise RuntimeError(f"cache entry of stage {name!r} vanished during the run")
                self._artifacts[name] = read_stage_artifact(self.registry.get(name), entry / "artifact")
        return self._artifacts[name]

    # -- one stage -----------------------------------------------------------------------------
    def _compute(self, stage: Stage, key: str) -> Path:
        inputs = {name: self.artifact(name) for name in stage.inputs}
        if self.isolate:
            preload_shared_modules()
            def work() -> str:
                return str(compute_entry(stage, self.config.stages[stage.name], inputs, self.cache, key,
                                         self.quiet)[0])
            return Path(call_in_child(work, on_stop=self.cache.discard_by, idle=self._idle))
        entry, result = compute_entry(stage, self.config.stages[stage.name], inputs, self.cache, key, self.quiet)
        self._artifacts[stage.name] = result
        return entry

    def _idle(self) -> bool:
        """One piece of the work the parent does while it waits for a stage child (``isolate``): draw
        the report figures of the next stage computed earlier in this run into
        ``_figures_dir/report/<stage>/`` (stamped with its cache key, so the report reuses them instead
        of drawing them after the last stage), else import the next of :data:`BACKGROUND_MODULES`.
        Returns whether work is left."""
        if not self._figure_queue:
            self._background()
        else:
            stage, key, entry = self._figure_queue.pop(0)
            if self._figures_dir is None:
                self.out_root.mkdir(parents=True, exist_ok=True)
                self._figures_dir = Path(tempfile.mkdtemp(prefix=".figures.", dir=self.out_root))
            (self._figures_dir / stage.name).mkdir()
            (self._figures_dir / stage.name / "artifact").symlink_to((entry / "artifact").resolve())
            self._predraw(self._figures_dir, stage, key)
        return bool(self._background.todo or self._figure_queue)

    def run(self, until: str | None = None, force: bool = False,
            finalize: Callable[[Path], Any] | None = None) -> dict:
        try:
            return self._run(until, force, finalize)
        finally:
            if self._figures_dir is not None:
                shutil.rmtree(self._figures_dir, ignore_errors=True)
                self._figures_dir = None

    def _run(self, until: str | None, force: bool, finalize: Callable[[Path], Any] | None) -> dict:
        """Run (or fetch from cache) every needed stage, then publish ``out/<name>/`` atomically;
        ``finalize(folder)`` completes the run folder before it is swapped in (the report)."""
        names = stages_needed(self.registry, until)
        if self._background is not None:
            self._background.keep_used_by(self.registry[n] for n in names)
        self.cache.clean_stale()
        self._keys[INPUT] = self.input_key()
        records: list[StageRecord] = []
        for name in names:
            stage = self.registry[name]
            key = stage_key(stage, self.config.stages[name], {i: self._keys[i] for i in stage.inputs})
            self._keys[name] = key
            t0 = time.perf_counter()
            entry = None if force else self.cache.get(key)
            status = "cached"
            if entry is None:
                self.log(f"{name}: running")
                if force:
                    existing = self.cache.get(key)
                    if existing is not None:
                        self.cache.discard(existing)
                entry = self._compute(stage, key)
                status = "ran"
                if self._predraw is not None and stage.figures is not None:
                    self._figure_queue.append((stage, key, entry))
            seconds = time.perf_counter() - t0
            records.append(stage_record(name, status, key, entry, seconds))
            self.log(f"{name}: {status} ({seconds:.2f} s)")
        return publish_run(self.config, self.out_root, self.cache, records, self._keys[INPUT], finalize=finalize,
                           figures_from=self._figures_dir)

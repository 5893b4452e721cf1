"""Parameter sweeps: many variants of one run config, executed stage by stage on Dask distributed.

A sweep file is YAML::

    name: epsilon                 # sweep folder: OUT/<name>/ (default: the file's stem)
    base: ../default.yaml         # run config the variants start from (relative to this file;
                                  # omitted: the bundled default config)
    inputs: [a.obj, b.obj]        # optional: every variant on every mesh (relative to this file)
    grid:                         # optional: the cartesian product of these override lists
      cut.epsilon: [0.02, 0.01]
      develop.rounds.0.energy: [cov, comb]
    variants:                     # optional: explicit override sets, combined with the grid
      - {sheets.sheet: A4}
      - {sheets.sheet: A3}
    until: flatten                # optional: last stage to run

Variants = inputs × grid × variants. The unit of work is a *stage*, not a run: every variant's stage
keys are computed on the client (the same content-addressed keys ``devfab run`` uses), and each
distinct key becomes one Dask task that depends on its input keys' tasks. Identical upstream stages
across variants are therefore computed once. Workers read and write the shared cache
(``OUT/cache``: atomic rename, first writer wins, checksums verified on read), so the cache folder
must be visible to every worker — a local folder for a ``LocalCluster``, a shared file system for a
remote cluster.

Each finished variant is published as an ordinary run folder ``OUT/<name>/runs/<variant>/``
(manifest.json, stage folders, index.html); ``sweep.json``, ``sweep.csv`` and ``sweep.html`` summarise
the sweep. A failing variant is isolated: its error is recorded and the others go on. ``resume`` keeps
variants already published by an interrupted sweep with the same stage keys and submits the rest.
"""

from __future__ import annotations

import itertools
import json
import logging
import os
import re
import sys
import time
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from pipeline.cache import Cache, sha256_file
from pipeline.config import RunConfig, check_run_name, load_run_config, load_yaml
from pipeline.engine import (INPUT, Stage, StageRecord, check_run_config, compute_entry, discover_stages,
                             input_mesh_artifact,
                             geometry_key, publish_run, read_stage_artifact, stage_code_version, stage_key,
                             stage_record, stages_needed)
from pipeline.errors import ConfigError, DevfabError, MeshInputError
from pipeline.io import check_mesh_file

SWEEP_KEYS = ("name", "base", "inputs", "grid", "variants", "until")
STATE_FILE = "sweep.state.json"


class SweepWorkerError(DevfabError):
    """A worker cannot run a task it was given (different code, missing cache entry)."""

    exit_code = 1


# --------------------------------------------------------------------------- the sweep file


@dataclass(frozen=True)
class SweepSpec:
    """A parsed sweep file: what to vary and where the variants start from."""

    name: str
    base: Path | None                       # None: the bundled default config
    inputs: tuple[Path, ...]                # empty: the base config's input
    grid: tuple[tuple[str, tuple[Any, ...]], ...]
    variants: tuple[tuple[tuple[str, Any], ...], ...]
    until: str | None
    source: str
    lines: Mapping[tuple, Any] = field(default_factory=dict, compare=False)


def _where(spec_source: str, lines: Mapping, path: tuple) -> str:
    line = lines.get(path)
    return f"{spec_source} line {line}" if line else spec_source


def load_sweep(path: str | Path) -> SweepSpec:
    """Read and check a sweep file; every problem is one ConfigError naming the file, line and fix."""
    path = Path(path)
    data, lines = load_yaml(path)
    src = str(path)
    for key in data:
        if key not in SWEEP_KEYS:
            raise ConfigError(f"{_where(src, lines, (key,))}: unknown sweep key {key!r}; "
                              f"a sweep file has {', '.join(SWEEP_KEYS)}.")
    here = path.resolve().parent
    name = data.get("name", path.stem)
    check_run_name(name, _where(src, lines, ("name",)))
    base = data.get("base")
    if base is not None:
        if not isinstance(base, str):
            raise ConfigError(f"{_where(src, lines, ('base',))}: base must be the path of a run config.")
        base = (here / base).resolve() if not Path(base).is_absolute() else Path(base)
        if not base.is_file():
            raise ConfigError(f"{_where(src, lines, ('base',))}: base config {str(base)!r} does not exist; "
                              "give a run config path relative to the sweep file.")
    raw_inputs = data.get("inputs") or []
    if isinstance(raw_inputs, str):
        raw_inputs = [raw_inputs]
    inputs = []
    for i, item in enumerate(raw_inputs):
        p = Path(str(item)).expanduser()
        p = p if p.is_absolute() else here / p
        try:
            check_mesh_file(p)
        except MeshInputError as err:
            raise MeshInputError(f"{_where(src, lines, ('inputs', i))}: {err}") from None
        inputs.append(p.resolve())
    grid_raw = data.get("grid") or {}
    if not isinstance(grid_raw, dict):
        raise ConfigError(f"{_where(src, lines, ('grid',))}: grid must map stage.key to a list of values.")
    grid = []
    for key, values in grid_raw.items():
        if not isinstance(values, list) or not values:
            raise ConfigError(f"{_where(src, lines, ('grid', key))}: grid value of {key!r} must be a non-empty "
                              f"list, e.g. {key}: [a, b].")
        grid.append((str(key), tuple(values)))
    variants_raw = data.get("variants") or []
    if not isinstance(variants_raw, list) or not all(isinstance(v, dict) for v in variants_raw):
        raise ConfigError(f"{_where(src, lines, ('variants',))}: variants must be a list of mappings "
                          "stage.key: value.")
    variants = tuple(tuple((str(k), v) for k, v in item.items()) for item in variants_raw)
    until = data.get("until")
    if until is not None and not isinstance(until, str):
        raise ConfigError(f"{_where(src, lines, ('until',))}: until must be a stage name.")
    if not grid and not variants and len(inputs) < 2:
        raise ConfigError(f"{src}: the sweep varies nothing; add a grid, a variants list or several inputs.")
    return SweepSpec(name=name, base=base, inputs=tuple(inputs), grid=tuple(grid), variants=variants,
                     until=until, source=src, lines=lines)


# --------------------------------------------------------------------------- variants and tasks


@dataclass(frozen=True)
class Variant:
    """One run of the sweep: its name, the overrides that define it, and its validated config."""

    name: str
    overrides: tuple[tuple[str, Any], ...]
    config: RunConfig


@dataclass(frozen=True)
class StageTask:
    """One distinct stage computation (one cache key), shared by every variant that needs it."""

    stage: str
    key: str
    config: Mapping[str, Any]               # the stage's resolved config (plain JSON)
    inputs: tuple[tuple[str, str], ...]     # (upstream name, upstream key); INPUT keys are input meshes
    code: str                               # stage code version the key was computed with


def _slug(overrides: Sequence[tuple[str, Any]], input_path: Path | None) -> str:
    parts = [input_path.stem] if input_path is not None else []
    parts += [f"{k.split('.')[-1]}={json.dumps(v) if not isinstance(v, str) else v}" for k, v in overrides]
    text = re.sub(r"[^A-Za-z0-9._=-]+", "_", "-".join(parts)).strip("_")
    return text[:60]


def expand_variants(spec: SweepSpec, stage_models: Mapping[str, type]) -> list[Variant]:
    """Every variant of the sweep (inputs × grid × variants), each validated like a run config."""
    inputs: list[Path | None] = list(spec.inputs) or [None]
    keys = [k for k, _ in spec.grid]
    combos = [tuple(zip(keys, values)) for values in itertools.product(*(v for _, v in spec.grid))]
    extra = list(spec.variants) or [()]
    out = []
    for number, (inp, combo, more) in enumerate(itertools.product(inputs, combos, extra), start=1):
        overrides = tuple(combo) + tuple(more)
        name = f"v{number:02d}" + (f"-{_slug(overrides, inp)}" if overrides or inp else "")
        settings = []
        for key, value in overrides:
            where = (_where(spec.source, spec.lines, ("grid", key)) if key in keys
                     else f"{spec.source} (variants)")
            settings.append((key, value, f"{where}, {key}={value!r}"))
        config = load_run_config(spec.base, stage_models, input_override=str(inp) if inp else None,
                                 settings=settings, name=name)
        out.append(Variant(name=name, overrides=overrides, config=config))
    names = [v.name for v in out]
    if len(set(names)) != len(names):
        raise ConfigError(f"{spec.source}: two variants would share a folder name; make the values distinct.")
    return out


def store_input(cache: Cache, path: Path) -> str:
    """Geometry key of an input mesh, committed to the cache as an entry so any worker can load it."""
    digest = sha256_file(path)
    key = cache.input_key_memo(digest)
    if key is None or cache.get(key) is None:
        art = input_mesh_artifact(path)
        key = geometry_key(art.V, art.F)
        if cache.get(key) is None:
            def build(tmp: Path) -> dict:
                art.save(tmp / "artifact")
                return {"stage": INPUT, "seconds": 0.0}

            cache.put(key, build)
        cache.remember_input_key(digest, key)
    return key


@dataclass(frozen=True)
class SweepPlan:
    """The variants, each variant's stage keys, and the distinct tasks in dependency order."""

    variants: tuple[Variant, ...]
    stage_names: tuple[str, ...]
    keys: Mapping[str, Mapping[str, str]]          # variant -> stage (and INPUT) -> key
    tasks: Mapping[str, StageTask]                 # key -> task, in topological order
    input_errors: Mapping[str, str]                # variant -> why its input mesh could not be read


def plan_sweep(variants: Sequence[Variant], registry: Mapping[str, Stage], cache: Cache,
               until: str | None) -> SweepPlan:
    """Compute every variant's stage keys; identical keys across variants collapse to one task."""
    names = stages_needed(registry, until)
    input_keys: dict[Path, str] = {}
    bad_inputs: dict[Path, str] = {}
    keys: dict[str, dict[str, str]] = {}
    tasks: dict[str, StageTask] = {}
    errors: dict[str, str] = {}
    for variant in variants:
        path = variant.config.input
        if path not in input_keys and path not in bad_inputs:
            try:
                input_keys[path] = store_input(cache, path)
            except DevfabError as err:  # one unreadable mesh fails its variants, not the sweep
                bad_inputs[path] = str(err)
        if path in bad_inputs:
            errors[variant.name] = bad_inputs[path]
            keys[variant.name] = {}
            continue
        vk = {INPUT: input_keys[path]}
        for name in names:
            stage = registry[name]
            cfg = variant.config.stages[name]
            vk[name] = stage_key(stage, cfg, {i: vk[i] for i in stage.inputs})
            if vk[name] not in tasks:
                tasks[vk[name]] = StageTask(stage=name, key=vk[name], config=cfg.model_dump(mode="json"),
                                            inputs=tuple((i, vk[i]) for i in stage.inputs),
                                            code=stage_code_version(stage))
        keys[variant.name] = vk
    order = {n: i for i, n in enumerate(names)}
    ordered = dict(sorted(tasks.items(), key=lambda kv: order[kv[1].stage]))  # upstream stages first
    return SweepPlan(variants=tuple(variants), stage_names=tuple(names), keys=keys, tasks=ordered,
                     input_errors=errors)


# --------------------------------------------------------------------------- the worker side


@lru_cache(maxsize=1)
def _worker_registry() -> Mapping[str, Stage]:
    return discover_stages()


def run_stage_task(task: StageTask, cache_root: str, *upstream: Any) -> dict:
    """Dask task: make sure the entry of ``task.key`` exists in the shared cache, computing it if not.

    ``upstream`` are the results of the tasks this one depends on (only their completion matters).
    Returns ``{"key", "stage", "status": "ran" | "cached", "seconds", "worker"}``.
    """
    t0 = time.perf_counter()
    cache = Cache(cache_root)
    registry = _worker_registry()
    if task.stage not in registry:
        raise SweepWorkerError(f"worker {os.uname().nodename}: stage {task.stage!r} is not installed there; "
                               "install the same devfab version on every worker.")
    stage = registry[task.stage]
    if stage_code_version(stage) != task.code:
        raise SweepWorkerError(f"worker {os.uname().nodename}: the code of stage {task.stage!r} differs from the "
                               "client's; install the same devfab version on every worker.")
    status = "cached"
    if cache.get(task.key) is None:
        inputs = {}
        for name, key in task.inputs:
            entry = cache.get(key)
            if entry is None:
                raise SweepWorkerError(f"worker {os.uname().nodename}: cache entry {key[:12]} ({name}) is not "
                                       f"visible in {cache_root}; the cache folder must be shared by all workers.")
            inputs[name] = read_stage_artifact(registry.get(name), entry / "artifact")
        config = stage.config_model.model_validate(dict(task.config))
        compute_entry(stage, config, inputs, cache, task.key, quiet=True)
        status = "ran"
    return {"key": task.key, "stage": task.stage, "status": status,
            "seconds": round(time.perf_counter() - t0, 6), "worker": f"{os.uname().nodename}:{os.getpid()}"}


# --------------------------------------------------------------------------- the client side


@dataclass
class VariantResult:
    name: str
    overrides: tuple[tuple[str, Any], ...]
    status: str = "pending"                 # ok | failed | resumed
    error: str | None = None
    failed_stage: str | None = None
    run_dir: str | None = None
    manifest: dict | None = None


def _error_text(exc: BaseException) -> str:
    if isinstance(exc, DevfabError):
        return str(exc)
    name = type(exc).__name__
    return f"{name}: {exc}" if str(exc) else name


def _connect(scheduler: str | None, workers: int):
    """A Dask client on an existing scheduler, or on a fresh LocalCluster of ``workers`` processes."""
    from distributed import Client, LocalCluster

    if scheduler:
        try:
            return Client(scheduler, timeout="10s"), None
        except (OSError, TimeoutError) as err:
            raise ConfigError(f"--scheduler {scheduler}: cannot reach a Dask scheduler there ({err}); start one "
                              "with `dask scheduler` (and `dask worker ADDRESS` on each machine) or drop "
                              "--scheduler to use a local cluster.") from None
    if workers < 1:
        raise ConfigError(f"--workers {workers}: need at least one worker.")
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                           silence_logs=logging.ERROR)
    return Client(cluster), cluster


def _dashboard(client) -> str:
    """"; dashboard URL" when the Dask dashboard can be served (it needs bokeh), else ""."""
    try:
        import bokeh  # noqa: F401
    except ImportError:
        return ""
    return f"; dashboard {client.dashboard_link}"


def _read_state(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def _write_json_atomic(path: Path, data: Any) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    os.replace(tmp, path)


def _resumable(state: dict, variant: Variant, keys: Mapping[str, str], runs_root: Path) -> bool:
    rec = state.get("variants", {}).get(variant.name)
    return bool(rec and rec.get("status") == "ok" and rec.get("keys") == dict(keys)
                and (runs_root / variant.name / "manifest.json").is_file())


class _Progress:
    """One progress line for the whole sweep: tasks done / running / cached / failed."""

    def __init__(self, total: int, quiet: bool):
        self.bar = None
        if not quiet:
            from tqdm import tqdm
            self.bar = tqdm(total=total, desc="sweep", unit="task", file=sys.stderr, dynamic_ncols=True,
                            disable=None)

    def update(self, n: int, **counts) -> None:
        if self.bar is not None:
            if n:
                self.bar.update(n)
            self.bar.set_postfix(counts, refresh=True)

    def note(self, text: str) -> None:
        """A line above the bar (on a terminal) or a plain log line (when stderr is a file)."""
        if self.bar is not None:
            self.bar.write(text, file=sys.stderr)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


@dataclass
class SweepOutcome:
    sweep_dir: Path
    variants: list[VariantResult]
    tasks: dict                              # key -> {stage, status, seconds, variants, error}
    seconds: float


def submit_tasks(client, tasks: Mapping[str, StageTask], cache_root: Path) -> dict:
    """One Dask future per distinct stage key, each depending on the futures of its input stages."""
    futures: dict[str, Any] = {}
    for key, task in tasks.items():  # upstream first (plan order), so dependencies already exist
        deps = [futures[k] for _, k in task.inputs if k in futures]
        futures[key] = client.submit(run_stage_task, task, str(cache_root), *deps, key=f"{task.stage}-{key}",
                                     pure=False, retries=0)
    return futures


def drain(client, futures: Mapping[str, Any], task_info: dict[str, dict], progress: _Progress,
          on_progress: Callable[[set], None]) -> None:
    """Wait for every future, recording each task's status in ``task_info`` (ran / cached / failed with
    its error) and calling ``on_progress(pending futures)`` after every batch of completions."""
    from distributed import TimeoutError as DaskTimeout
    from distributed import wait

    key_of = {f.key: k for k, f in futures.items()}
    pending = set(futures.values())
    counts = {"ran": 0, "cached": 0, "failed": 0}
    while pending:
        try:
            done, pending = wait(pending, timeout=0.5, return_when="FIRST_COMPLETED")
        except DaskTimeout:
            done = set()
        for fut in done:
            info = task_info[key_of[fut.key]]
            if fut.status == "finished":
                res = fut.result()
                info.update(status=res["status"], seconds=res["seconds"], worker=res["worker"])
                counts[res["status"]] += 1
            else:  # the task raised, or a task it depends on did (Dask passes that error on)
                info.update(status="failed", error=_error_text(fut.exception()))
                counts["failed"] += 1
        running = sum(len(v) for v in client.processing().values()) if pending else 0
        progress.update(len(done), running=running, **counts)
        on_progress(pending)


def run_sweep(spec: SweepSpec, out_root: Path, scheduler: str | None = None, workers: int = 2,
              resume: bool = False, quiet: bool = False, reports: bool = True,
              on_client: Callable[[Any], None] | None = None) -> SweepOutcome:
    """Run every variant of ``spec`` on Dask; publish the finished variants; write the sweep summary.

    ``on_client(client)`` is called once the cluster is up (tests use it to kill a worker mid-sweep).
    """
    t_start = time.perf_counter()
    out_root = Path(out_root).resolve()
    cache = Cache(out_root / "cache")
    registry = discover_stages()
    stages_needed(registry, spec.until)  # a bad `until` is an error before any work
    variants = expand_variants(spec, {n: s.config_model for n, s in registry.items()})
    for variant in variants:
        check_run_config(registry, variant.config, spec.until)
    plan = plan_sweep(variants, registry, cache, spec.until)
    sweep_dir = out_root / spec.name
    runs_root = sweep_dir / "runs"
    runs_root.mkdir(parents=True, exist_ok=True)
    state_path = sweep_dir / STATE_FILE
    state = _read_state(state_path) if resume else {}
    state.setdefault("variants", {})
    state["sweep"] = spec.name

    results = {v.name: VariantResult(v.name, v.overrides) for v in variants}
    todo = []
    for v in variants:
        r = results[v.name]
        if v.name in plan.input_errors:
            r.status, r.failed_stage, r.error = "failed", INPUT, plan.input_errors[v.name]
            state["variants"].pop(v.name, None)
        elif resume and _resumable(state, v, plan.keys[v.name], runs_root):
            r.status, r.run_dir = "resumed", str(runs_root / v.name)
            r.manifest = json.loads((runs_root / v.name / "manifest.json").read_text())
        else:
            todo.append(v)
            state["variants"].pop(v.name, None)
    needed = {plan.keys[v.name][s] for v in todo for s in plan.stage_names}
    tasks = {k: t for k, t in plan.tasks.items() if k in needed}
    users: dict[str, list[str]] = {}
    for v in variants:
        for s in (plan.stage_names if plan.keys[v.name] else ()):
            users.setdefault(plan.keys[v.name][s], []).append(v.name)
    task_info = {k: {"stage": t.stage, "status": "resumed", "seconds": None, "variants": users[k], "error": None}
                 for k, t in plan.tasks.items()}

    client = cluster = None
    progress = _Progress(len(tasks), quiet)
    try:
        if tasks:
            client, cluster = _connect(scheduler, workers)
            if not quiet:
                print(f"sweep {spec.name}: {len(todo)} variants, {len(tasks)} stage tasks on "
                      f"{len(client.scheduler_info().get('workers', {}))} workers{_dashboard(client)}",
                      file=sys.stderr)
            if on_client is not None:
                on_client(client)
            futures = submit_tasks(client, tasks, cache.root)
            waiting = list(todo)

            def publish_finished(pending: set) -> None:
                nonlocal waiting
                still = []
                for v in waiting:
                    if any(futures[plan.keys[v.name][s]] in pending for s in plan.stage_names):
                        still.append(v)
                        continue
                    _finish_variant(v, plan, task_info, cache, runs_root, results[v.name], reports)
                    progress.note(f"{v.name}: {results[v.name].status}"
                                  + (f" in {results[v.name].failed_stage}" if results[v.name].failed_stage else ""))
                    state["variants"][v.name] = {"status": results[v.name].status, "keys": dict(plan.keys[v.name])}
                    _write_json_atomic(state_path, state)  # what --resume reads after an interruption
                waiting = still

            drain(client, futures, task_info, progress, publish_finished)
    finally:
        progress.close()
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    _write_json_atomic(state_path, state)
    outcome = SweepOutcome(sweep_dir=sweep_dir, variants=[results[v.name] for v in variants], tasks=task_info,
                           seconds=round(time.perf_counter() - t_start, 3))
    from pipeline.reports.sweep import write_sweep_summary
    write_sweep_summary(spec, plan, outcome)
    return outcome


def _finish_variant(variant: Variant, plan: SweepPlan, task_info: Mapping[str, dict], cache: Cache,
                    runs_root: Path, result: VariantResult, reports: bool) -> None:
    """Publish a variant whose tasks are all done as a run folder, or record why it failed."""
    for name in plan.stage_names:
        info = task_info[plan.keys[variant.name][name]]
        if info["status"] == "failed":
            result.status, result.failed_stage, result.error = "failed", name, info["error"]
            return
    records: list[StageRecord] = []
    for name in plan.stage_names:
        key = plan.keys[variant.name][name]
        info = task_info[key]
        entry = cache.get(key)
        if entry is None:
            result.status, result.failed_stage = "failed", name
            result.error = f"cache entry of {name} is missing after its task finished"
            return
        records.append(stage_record(name, "ran" if info["status"] == "ran" else "cached", key, entry,
                                    info["seconds"] or 0.0))
    extra = {"sweep": {"variant": variant.name, "overrides": {k: v for k, v in variant.overrides}}}
    report_error: list[str] = []

    def write_report(folder: Path) -> None:
        if not reports:
            return
        try:
            from pipeline.reports.run import write_run_report
            write_run_report(folder)
        except Exception as err:  # a report problem must not fail a finished variant
            report_error.append(_error_text(err))

    manifest = publish_run(variant.config, runs_root, cache, records, plan.keys[variant.name][INPUT], extra,
                           finalize=write_report)
    result.status, result.run_dir, result.manifest = "ok", manifest["run_dir"], manifest
    if report_error:
        result.error = f"report not written: {report_error[0]}"

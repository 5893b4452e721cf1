"""The ``devfab`` command: argument parsing, exit codes and output — nothing else.

Exit codes: 0 success, 2 bad config or arguments, 3 bad input mesh, 1 internal error (traceback in a
log file, one line on the terminal), 4 a sweep finished but some of its variants failed, 130 interrupted.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
import traceback
from pathlib import Path

from pipeline.errors import ConfigError, DevfabError
from pipeline.isolation import ChildError, Terminated, install_termination_handlers, restore_handlers

EXIT_OK, EXIT_INTERNAL, EXIT_CONFIG, EXIT_MESH, EXIT_PARTIAL, EXIT_INTERRUPTED = 0, 1, 2, 3, 4, 130


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse's own errors: one line, exit code 2
        raise ConfigError(f"devfab: {message}; see `devfab --help`.")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="devfab", description="Turn a triangle mesh into developable pieces you can build.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    r = sub.add_parser("run", help="run the pipeline (default: the bundled example with configs/default.yaml)")
    r.add_argument("config", nargs="?", help="YAML run config (default: the bundled default config)")
    r.add_argument("--input", help="input mesh (OBJ, PLY, STL, OFF); overrides the config's input")
    r.add_argument("--out", default="out", help="output root: runs in OUT/<name>/, cache in OUT/cache (default: out)")
    r.add_argument("--until", help="stop after this stage (runs it and what it depends on)")
    r.add_argument("--set", dest="overrides", action="append", default=[], metavar="STAGE.KEY=VALUE",
                   help="override a config value, e.g. --set coarsen.target_faces=2000 (repeatable)")
    r.add_argument("--force", action="store_true", help="recompute every stage, ignoring the cache")
    r.add_argument("--quiet", action="store_true", help="no progress output")

    v = sub.add_parser("validate", help="check a config file without running anything")
    v.add_argument("config")
    v.add_argument("--set", dest="overrides", action="append", default=[], metavar="STAGE.KEY=VALUE")

    sw = sub.add_parser("sweep", help="run every variant of a sweep file on Dask (a local cluster by default)")
    sw.add_argument("sweep", help="sweep YAML: base config + grid/variants/inputs (see configs/sweeps/)")
    sw.add_argument("--scheduler", help="address of an existing Dask scheduler, e.g. tcp://host:8786 "
                                        "(the --out folder must be shared with its workers)")
    sw.add_argument("--workers", type=int, default=2, help="worker processes of the local cluster (default 2)")
    sw.add_argument("--out", default="out", help="output root: sweep in OUT/<name>/, cache in OUT/cache (default: out)")
    sw.add_argument("--resume", action="store_true", help="keep variants an interrupted sweep already finished")
    sw.add_argument("--no-reports", dest="reports", action="store_false", help="skip each variant's index.html")
    sw.add_argument("--quiet", action="store_true", help="no progress output")

    st = sub.add_parser("stages", help="list the available stages")
    st.add_argument("--schema", action="store_true", help="also list what each stage's artifact holds")

    rep = sub.add_parser("report", help="(re)write the HTML report of a run folder (RUN_DIR/index.html)")
    rep.add_argument("run_dir")

    i = sub.add_parser("inspect", help="topology and quality report of a mesh")
    i.add_argument("mesh")
    i.add_argument("--json", action="store_true", help="machine-readable output")
    return p


def _stage_models(registry):
    return {name: stage.config_model for name, stage in registry.items()}


def output_root(out: str) -> Path:
    """The ``--out`` folder, checked before any work: not empty, not an existing file, and a folder
    this process can create and write (so nothing fails after the stages ran)."""
    if not out or not out.strip() or "\0" in out:
        raise ConfigError(f"--out {out!r}: give the folder for run outputs, e.g. --out out.")
    root = Path(out).expanduser()
    if root.exists() and not root.is_dir():
        raise ConfigError(f"--out {out}: this is an existing file, not a folder; give a folder (it is created if missing).")
    try:
        root.mkdir(parents=True, exist_ok=True)
        probe = tempfile.mkstemp(prefix=".devfab-write-test-", dir=root)
        os.close(probe[0])
        os.unlink(probe[1])
    except OSError as err:
        raise ConfigError(f"--out {out}: cannot write there ({err.strerror}); give a folder you can write to.") from None
    return root


def cmd_run(args) -> int:
    from pipeline.config import load_run_config
    from pipeline.engine import Runner, check_run_config, discover_stages

    registry = discover_stages()
    config = load_run_config(args.config, _stage_models(registry), args.overrides, args.input)
    check_run_config(registry, config, args.until)   # validates --until too, before any work
    from pipeline.reports.figures import draw_stage_figures
    from pipeline.reports.run import write_run_report

    runner = Runner(config, output_root(args.out), registry=registry, quiet=args.quiet, isolate=True,
                    predraw=draw_stage_figures)

    manifest = runner.run(until=args.until, force=args.force, finalize=write_run_report)
    report = Path(manifest["run_dir"]) / "index.html"
    for name, rec in manifest["stages"].items():   # what the user should know, even when quiet
        for note in rec.get("notes", []):
            print(f"note: {name}: {note}", file=sys.stderr)
    if not args.quiet:
        for name, rec in manifest["stages"].items():
            print(f"  {name:10s} {rec['status']:6s} {rec['compute_seconds']:8.2f} s  key {rec['key'][:12]}")
        print(f"outputs: {manifest['run_dir']}  (manifest.json, one folder per stage with preview.png)")
        print(f"report:  {report}")
    return EXIT_OK


def write_report(run_dir: Path) -> Path:
    """The run's HTML report (index.html); a run folder without a manifest is a usage error."""
    from pipeline.reports.run import write_run_report

    if not (run_dir / "manifest.json").is_file():
        raise ConfigError(f"{run_dir}: no manifest.json here, so it is not a devfab run folder; "
                          "give a folder written by `devfab run` (e.g. out/default).")
    return write_run_report(run_dir)


def cmd_report(args) -> int:
    print(write_report(Path(args.run_dir)))
    return EXIT_OK


def cmd_sweep(args) -> int:
    from pipeline.sweep import load_sweep, run_sweep
    from pipeline.reports.sweep import reuse_totals

    spec = load_sweep(args.sweep)
    outcome = run_sweep(spec, output_root(args.out), scheduler=args.scheduler, workers=args.workers,
                        resume=args.resume, quiet=args.quiet, reports=args.reports)
    totals = reuse_totals(outcome)
    failed = [v for v in outcome.variants if v.status == "failed"]
    if not args.quiet:
        for v in outcome.variants:
            tail = f"failed in {v.failed_stage}: {v.error}" if v.status == "failed" else (v.run_dir or "")
            print(f"  {v.name:40s} {v.status:8s} {tail}")
        print(f"tasks: {totals['tasks_ran']} ran, {totals['tasks_cached']} cached, {totals['tasks_failed']} failed, "
              f"{totals['tasks_resumed']} kept from before; sharing saved "
              f"{totals['compute_seconds_saved_by_reuse']:.1f} of {totals['compute_seconds_from_scratch']:.1f} "
              f"compute seconds; wall {outcome.seconds:.1f} s")
        print(f"summary: {outcome.sweep_dir / 'sweep.html'}  (sweep.csv, sweep.json)")
    if failed:
        print(f"error: {len(failed)} of {len(outcome.variants)} variants failed; see {outcome.sweep_dir / 'sweep.csv'}.",
              file=sys.stderr)
        return EXIT_PARTIAL
    return EXIT_OK


def cmd_validate(args) -> int:
    from pipeline.config import load_run_config
    from pipeline.engine import check_run_config, discover_stages

    registry = discover_stages()
    config = load_run_config(args.config, _stage_models(registry), args.overrides)
    check_run_config(registry, config)
    print(f"{args.config}: valid ({', '.join(config.stages)}; input {config.input})")
    return EXIT_OK


def cmd_stages(args) -> int:
    from pipeline.engine import discover_stages

    for name, stage in discover_stages().items():
        print(f"{name:10s} {stage.description}  [inputs: {', '.join(stage.inputs)}]")
        if args.schema:
            for line in stage.schema.describe():
                print(f"    {line}")
    return EXIT_OK


def cmd_inspect(args) -> int:
    from pipeline.geometry.core.report import mesh_report
    from pipeline.io import read_mesh

    loaded = read_mesh(args.mesh)
    report = {"file": str(args.mesh), "loading": loaded.report, **mesh_report(loaded.V, loaded.F)}
    if args.json:
        print(json.dumps(report, indent=2, default=str))
    else:
        for key, value in report.items():
            if isinstance(value, dict):
                print(f"{key}:")
                for k, v in value.items():
                    print(f"  {k}: {v}")
            else:
                print(f"{key}: {value}")
    return EXIT_OK


COMMANDS = {"run": cmd_run, "validate": cmd_validate, "stages": cmd_stages, "inspect": cmd_inspect,
            "report": cmd_report, "sweep": cmd_sweep}


def write_error_log(out: str | None, text: str) -> Path:
    """The traceback of an internal error, in a new file of its own: inside ``--out`` when that is a
    folder we can write, else a fresh file in the temp folder (created exclusively, never followed
    through a symlink, never shared by two runs)."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    for folder in ([Path(out)] if out else []) + [Path(tempfile.gettempdir())]:
        try:
            if folder.is_dir() and not folder.is_symlink():
                fd, name = tempfile.mkstemp(prefix=f"devfab-error-{stamp}-", suffix=".log", dir=folder)
                with os.fdopen(fd, "w") as fh:
                    fh.write(text)
                return Path(name)
        except OSError:
            continue
    raise OSError("no writable folder for the error log")


def main(argv: list[str] | None = None) -> int:
    args = None
    handlers = install_termination_handlers()
    try:
        args = build_parser().parse_args(argv)
        return COMMANDS[args.command](args)
    except DevfabError as err:
        print(f"error: {err}", file=sys.stderr)
        return err.exit_code
    except (KeyboardInterrupt, Terminated) as exc:
        what = "terminated" if isinstance(exc, Terminated) else "interrupted"
        hint = " Continue a sweep with `devfab sweep FILE --resume`." if getattr(args, "command", "") == "sweep" else ""
        print(f"{what}: nothing partial was kept (finished stages stay cached).{hint}", file=sys.stderr)
        return 128 + exc.signum if isinstance(exc, Terminated) else EXIT_INTERRUPTED
    except SystemExit as exc:  # --help
        return int(exc.code or 0)
    except Exception as exc:
        text = traceback.format_exc()
        if isinstance(exc, ChildError) and exc.child_traceback:
            text += "\nin the stage process:\n" + exc.child_traceback
        try:
            log = write_error_log(getattr(args, "out", None), text)
            where = f"details in {log}"
        except OSError:
            where = "no log could be written"
        print(f"internal error: {exc!r}; {where}. Please report it.", file=sys.stderr)
        return EXIT_INTERNAL
    finally:
        restore_handlers(handlers)


if __name__ == "__main__":
    sys.exit(main())

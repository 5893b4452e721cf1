"""The pictures the run report asks each stage for, drawn into ``report/<stage>/`` of a run folder.

A stage module may export ``figures(artifact, folder) -> [(title, file name relative to folder)]``
(the engine's ``Stage.figures``); the report calls it for every stage of the manifest that has one,
with the stage's published artifact and the folder ``report/<stage>/``. A stage's figures are a
function of its artifact, so they are kept while the stage's cache key is the same: a stamp
``report/<stage>/figures.key`` records the key and the list ``figures()`` returned (the engine carries
``report/`` over from the previous run), and a cached rerun draws nothing. Folders of stages that are
no longer in the manifest, or no longer have figures, are removed. A ``figures()`` that raises, or
names a file it did not write, gives a note on the page instead of an error.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

from pipeline.reports.html import atomic_write

REPORT_DIR = "report"
STAMP = "figures.key"


@dataclass(frozen=True)
class StageFigure:
    """One picture of a stage for the report: ``path`` relative to the run folder, or ``None`` with a
    ``note`` saying why the stage's figures could not be drawn."""

    stage: str
    title: str
    path: str | None = None
    note: str | None = None


def cached_figure_list(folder: Path, key: str) -> list[tuple[str, str]] | None:
    """The ``(title, file)`` list stamped in ``folder`` if it was drawn for cache key ``key`` and every
    file is still there; ``None`` when the figures must be drawn again."""
    stamp = folder / STAMP
    if not key or not stamp.is_file():
        return None
    try:
        data = json.loads(stamp.read_text())
        listed = [(str(t), str(f)) for t, f in data["figures"]]
    except (ValueError, KeyError, TypeError):
        return None
    if data.get("key") != key or not all((folder / f).is_file() for _, f in listed):
        return None
    return listed


def checked_figure_list(listed, folder: Path) -> list[tuple[str, str]]:
    """``figures()``'s return value as a list of ``(title, file)`` string pairs, each file written
    inside ``folder``; raises ``ValueError`` naming the first entry that is not."""
    out = []
    root = folder.resolve()
    for entry in listed or ():
        title, rel = entry
        path = (folder / rel).resolve()
        if not path.is_relative_to(root) or not path.is_file():
            raise ValueError(f"figure {title!r}: {rel!r} was not written inside the figure folder")
        out.append((str(title), Path(rel).as_posix()))
    return out


def draw_stage_figures(run_dir: Path, stage, key: str) -> list[StageFigure]:
    """The figures of one stage: reused from ``report/<stage>/`` while its cache key is ``key``,
    otherwise drawn afresh from the stage's artifact (``run_dir/<stage>/artifact``, checked against
    the stage's schema) into an emptied folder, then stamped. Never raises: a failure is one
    :class:`StageFigure` with a note, and leaves no folder behind."""
    from pipeline.engine import read_stage_artifact

    folder = run_dir / REPORT_DIR / stage.name
    rel = f"{REPORT_DIR}/{stage.name}"
    listed = cached_figure_list(folder, key)
    if listed is None:
        shutil.rmtree(folder, ignore_errors=True)
        try:
            folder.mkdir(parents=True)
            artifact = read_stage_artifact(stage, run_dir / stage.name / "artifact")
            listed = checked_figure_list(stage.figures(artifact, folder), folder)
            stamp = json.dumps({"key": key, "figures": listed}, indent=1) + "\n"
            atomic_write(folder / STAMP, lambda tmp: tmp.write_text(stamp))
        except Exception as exc:  # the report must still be written; say what is missing and why
            shutil.rmtree(folder, ignore_errors=True)
            return [StageFigure(stage.name, f"{stage.name} figures",
                                note=f"could not draw: {type(exc).__name__}: {exc}")]
    return [StageFigure(stage.name, title, f"{rel}/{f}") for title, f in listed]


def stage_figures(run_dir: Path, manifest: dict, registry: Mapping) -> list[StageFigure]:
    """Every figure of the run, stage by stage in manifest order: for each stage of the manifest that
    the registry knows, that has ``figures`` and whose artifact was published. Then removes from
    ``report/`` everything that is not the folder of one of those stages (a figure whose stage is
    gone must not linger)."""
    run_dir = Path(run_dir)
    out: list[StageFigure] = []
    kept = set()
    for name, rec in (manifest.get("stages") or {}).items():
        stage = registry.get(name)
        if stage is None or stage.figures is None or not (run_dir / name / "artifact" / "artifact.json").is_file():
            continue
        kept.add(name)
        out += draw_stage_figures(run_dir, stage, str(rec.get("key", "")))
    report = run_dir / REPORT_DIR
    if report.is_dir():
        for entry in report.iterdir():
            if entry.is_dir() and entry.name in kept and (entry / STAMP).is_file():
                continue
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry)
            else:
                entry.unlink()
        if not any(report.iterdir()):
            report.rmdir()
    return out

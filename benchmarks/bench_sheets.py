"""Benchmark of the sheets stage (`stages.sheets.run`) and of its nesters.

Cases:
* ``nest``: 60 random concave parts on A4, the spyrrow nester (sparrow strip packing cut into sheets,
  topped up by the bottom-left placer) vs the bottom-left placer alone vs the shelf fallback;
* ``torus``: a square-section torus through the real cut and flatten stages, then sheets at 80 mm;
* ``spot``: the bundled example's flatten artifact (``devfab run --until flatten`` with the default
  config, in a temporary folder, or ``--flatten DIR``): the default sheets (A3) with each nester (the
  spyrrow one twice, to check the bytes are equal), on A4, on a 12×24 in mat, without tabs;
* ``bunny``: the bunny with ``configs/approximate.yaml`` (A4, the sheets defaults), with each nester.

Prints one line per case: pieces, sheets, utilisation (overall, per sheet and the lowest full sheet),
tabs, dropped tabs, cut / score / tab-fold length, score over cut, the nester used, seconds.  Writes
``benchmarks/records/sheets.json`` (one case per line) after a full default run (not with
``--skip-real`` or ``--flatten``).

    python benchmarks/bench_sheets.py [--skip-real] [--flatten DIR]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.record import write_record  # noqa: E402
from pipeline.artifacts import load_artifact  # noqa: E402
from pipeline.engine import StageContext  # noqa: E402


def torus_flatten(n=24, sub=2):
    from benchmarks.bench_flatten import developed, square_torus
    from stages import cut, flatten

    V, F = square_torus(n, sub)
    ctx = StageContext(workdir=Path(tempfile.mkdtemp()), quiet=True)
    c = cut.run({"develop": developed(V, F)}, cut.Config(), ctx)
    return flatten.run({"cut": c}, flatten.Config(), ctx)


def _number(x) -> float | None:
    """A float for the record, None where the stage has none (NaN: e.g. no full sheet)."""
    x = float(x)
    return None if np.isnan(x) else x


def flatten_of(config: Path | None, mesh: Path | None) -> object:
    """The flatten artifact of a real run (``devfab run --until flatten``) in a temporary folder."""
    with tempfile.TemporaryDirectory(prefix="devfab-bench-sheets-") as tmp:
        cmd = [sys.executable, "-m", "pipeline.cli", "run", "--out", tmp, "--quiet", "--until", "flatten"]
        cmd += [str(config)] if config else []
        cmd += ["--input", str(mesh)] if mesh else []
        subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
        return load_artifact(next(Path(tmp).glob("*/flatten/artifact")))


def sheets_case(name, art, keep: Path | None = None, **cfg) -> dict:
    """Print one line and return the case's figures (``keep``: copy the DXF bytes of sheet 1 there)."""
    import json

    from stages import sheets

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        res = sheets.run({"flatten": art}, sheets.Config(**cfg), StageContext(workdir=Path(tmp), quiet=True))
        dt = time.perf_counter() - t0
        js = json.loads((Path(tmp) / "sheets.json").read_text())
        if keep is not None:
            keep.write_bytes((Path(tmp) / "sheets" / "sheet-01.dxf").read_bytes())
    m = res.metrics
    per = js["utilisation_per_sheet"]
    print(f"{name:26s} pieces {int(m['pieces']):3d}  sheets {int(m['sheets']):2d}  util {100 * m['utilisation']:5.1f} % "
          f"({' '.join(f'{100 * u:.1f}' for u in per)})  min full {100 * m['utilisation_min_full']:5.1f} %  "
          f"tabs {int(m['tabs']):4d} (dropped {int(m['tabs_dropped'])})  cut {m['cut_length_mm'] / 1000:5.2f} m  "
          f"score {m['score_length_mm'] / 1000:5.2f} m ({m['score_over_cut']:.2f} of cut)  "
          f"tab folds {m['tab_fold_length_mm'] / 1000:5.2f} m  {js['nesting']['nester']}  {dt:6.2f} s", flush=True)
    return {"case": name, "pieces": int(m["pieces"]), "sheets": int(m["sheets"]), "utilisation": float(m["utilisation"]),
            "utilisation_per_sheet": per, "utilisation_min_full": _number(m["utilisation_min_full"]),
            "tabs": int(m["tabs"]), "tabs_dropped": int(m["tabs_dropped"]), "cut_length_mm": float(m["cut_length_mm"]),
            "score_length_mm": float(m["score_length_mm"]), "tab_fold_length_mm": float(m["tab_fold_length_mm"]),
            "score_over_cut": float(m["score_over_cut"]),
            "score_and_tab_folds_over_cut": (m["score_length_mm"] + m["tab_fold_length_mm"]) / m["cut_length_mm"],
            "nester": js["nesting"]["nester"], "sparrow_sheets": int(m["nesting_sparrow_sheets"]),
            "time_capped_solves": int(m["nesting_time_capped"]), "seconds": round(dt, 3)}


def nest_case() -> list[dict]:
    """Print one line per nester and return their figures."""
    from shapely.geometry import Point

    from pipeline.fabrication import nesting

    rng = np.random.default_rng(1)
    parts = [Point(0, 0).buffer(r).difference(Point(0.5 * r, 0).buffer(0.6 * r)) for r in rng.uniform(10, 45, 60)]
    area = sum(p.area for p in parts)
    records = []
    from stages.sheets import Nesting

    grow = Nesting().grow_solves
    for method, grow_solves in (("spyrrow", grow), ("spyrrow", 0), ("bottom_left", 0), ("shelf", 0)):
        t0 = time.perf_counter()
        place, sizes, info = nesting.nested_layout(parts, {}, 210, 297, 10, 2, rotations=4, method=method,
                                                   grow_solves=grow_solves)
        dt = time.perf_counter() - t0
        pl = [place[i] for i in range(len(parts))]
        ok = not nesting.validate(parts, pl, 210, 297, 10, 2)
        n = len(sizes)
        per = [sum(parts[i].area for i in place if place[i].sheet == s) / (210 * 297) for s in range(n)]
        name = f"nest {method.replace('_', '-')}" + (" without growing" if method == "spyrrow" and not grow_solves else "")
        print(f"{name:26s} parts {len(parts):4d}  sheets {n:2d}  util {100 * area / (n * 210 * 297):5.1f} % "
              f"({' '.join(f'{100 * u:.1f}' for u in per)})  valid {ok}  {info['nester']}  {dt:6.2f} s", flush=True)
        records.append({"case": name, "parts": len(parts), "sheets": n, "utilisation": area / (n * 210 * 297),
                        "utilisation_per_sheet": [round(u, 6) for u in per], "valid": ok, "nester": info["nester"],
                        "seconds": round(dt, 3)})
    return records


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flatten", type=Path, help="a saved flatten artifact folder for the spot cases")
    ap.add_argument("--skip-real", action="store_true", help="no spot / bunny cases (no pipeline runs)")
    args = ap.parse_args()
    records = nest_case()
    records.append(sheets_case("torus 80 mm A4", torus_flatten(), scale={"fit": 80}))
    if not args.skip_real:
        spot = load_artifact(args.flatten) if args.flatten else flatten_of(None, None)
        with tempfile.TemporaryDirectory() as tmp:
            a, b = Path(tmp) / "a.dxf", Path(tmp) / "b.dxf"
            records.append(sheets_case("spot default (A3) spyrrow", spot, keep=a, sheet="A3"))
            again = sheets_case("spot default (A3) again", spot, keep=b, sheet="A3")
            records[-1]["same_bytes_twice"] = a.read_bytes() == b.read_bytes()
            print(f"  same DXF bytes twice: {records[-1]['same_bytes_twice']}  (again: {again['seconds']} s)")
        records.append(sheets_case("spot default (A3) bottom-left", spot, sheet="A3", nesting={"method": "bottom_left"}))
        records.append(sheets_case("spot A4 spyrrow", spot))
        records.append(sheets_case("spot mat 12x24 spyrrow", spot, sheet="mat12x24"))
        records.append(sheets_case("spot no tabs (A3)", spot, sheet="A3", tabs=False))
        records.append(sheets_case("spot crease 5 deg (A3)", spot, sheet="A3", crease_deg=5.0))
        bunny = flatten_of(ROOT / "configs" / "approximate.yaml", ROOT / "tests" / "data" / "bunny.obj")
        records.append(sheets_case("bunny approximate spyrrow", bunny))
        records.append(sheets_case("bunny approximate bottom-left", bunny, nesting={"method": "bottom_left"}))
    if not args.skip_real and args.flatten is None:
        write_record("sheets", records)


if __name__ == "__main__":
    main()

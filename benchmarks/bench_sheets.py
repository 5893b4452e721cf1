"""Benchmark of the sheets stage (`stages.sheets.run`) and of its nester alone.

Cases:
* ``torus``: a square-section torus through the real cut and flatten stages, then sheets at 80 mm;
* ``spot``: a flatten artifact folder given with ``--flatten DIR`` (e.g. ``out/default/flatten/artifact``
  after ``devfab run --until flatten``), sheets on A4 and on a 12×24 in mat;
* ``nest``: 60 random concave parts, bottom-left placer vs shelf fallback.

Prints one line per case: pieces, sheets, utilisation (overall and the lowest full sheet), tabs,
dropped tabs, cut/score length, seconds.  Writes ``benchmarks/records/sheets.json`` (one case per
line; with ``--flatten`` the spot cases are in it too).

    python benchmarks/bench_sheets.py [--flatten DIR]
"""

from __future__ import annotations

import argparse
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


def sheets_case(name, art, **cfg) -> dict:
    """Print one line and return the case's figures."""
    from stages import sheets

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        res = sheets.run({"flatten": art}, sheets.Config(**cfg), StageContext(workdir=Path(tmp), quiet=True))
        dt = time.perf_counter() - t0
    m = res.metrics
    print(f"{name:18s} pieces {int(m['pieces']):4d}  sheets {int(m['sheets']):2d}  util {100 * m['utilisation']:5.1f} %"
          f"  min full {100 * m['utilisation_min_full']:5.1f} %  tabs {int(m['tabs']):4d} (dropped {int(m['tabs_dropped'])})"
          f"  cut {m['cut_length_mm'] / 1000:6.2f} m  score {m['score_length_mm'] / 1000:6.2f} m  {dt:6.2f} s", flush=True)
    return {"case": name, "pieces": int(m["pieces"]), "sheets": int(m["sheets"]), "utilisation": float(m["utilisation"]),
            "utilisation_min_full": _number(m["utilisation_min_full"]), "tabs": int(m["tabs"]),
            "tabs_dropped": int(m["tabs_dropped"]), "cut_length_mm": float(m["cut_length_mm"]),
            "score_length_mm": float(m["score_length_mm"]), "seconds": round(dt, 3)}


def nest_case() -> list[dict]:
    """Print one line per nester and return their figures."""
    from shapely.geometry import Point

    from pipeline.fabrication import nesting

    rng = np.random.default_rng(1)
    parts = [Point(0, 0).buffer(r).difference(Point(0.5 * r, 0).buffer(0.6 * r)) for r in rng.uniform(10, 45, 60)]
    area = sum(p.area for p in parts)
    records = []
    for name, fn in (("nest bottom-left", nesting.nest), ("nest shelf", nesting.shelf)):
        t0 = time.perf_counter()
        pl = fn(parts, 210, 297, 10, 2)
        dt = time.perf_counter() - t0
        ok = not nesting.validate(parts, pl, 210, 297, 10, 2)
        n = max(p.sheet for p in pl) + 1
        print(f"{name:18s} parts {len(parts):4d}  sheets {n:2d}  util {100 * area / (n * 210 * 297):5.1f} %  "
              f"valid {ok}  {dt:6.2f} s", flush=True)
        records.append({"case": name, "parts": len(parts), "sheets": n, "utilisation": area / (n * 210 * 297),
                        "valid": ok, "seconds": round(dt, 3)})
    return records


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flatten", type=Path, help="a saved flatten artifact folder (spot case)")
    args = ap.parse_args()
    records = nest_case()
    records.append(sheets_case("torus 80 mm A4", torus_flatten(), scale={"fit": 80}))
    if args.flatten is not None:
        art = load_artifact(args.flatten)
        records.append(sheets_case("spot 200 mm A4", art))
        records.append(sheets_case("spot 200 mm mat", art, sheet="mat12x24"))
        records.append(sheets_case("spot no tabs", art, tabs=False))
    write_record("sheets", records)


if __name__ == "__main__":
    main()

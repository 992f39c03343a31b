"""The calibration campaign of the benchmark's case, kept for ``bench_diagnose --design-runs``.

Runs the case's CCD (``[design]``: 20 runs for the quick case) with LIGGGHTS as ``cotton-calib run``
would, with the stem count ``bench_diagnose --stems`` uses, then measures every heap through the photo
path the signature runs use (``attribution_runs.design_rows``, every case azimuth) and writes that
table: ``bench/data/quick200_design_runs.csv`` is the quick case's at 200 stems. Resumable (the runner
keeps finished runs in ``--out``). Prints the runs' wall time and the table's angle range.

    python3 bench/bench_design_runs.py --case cases/quick --stems 200 --workers 2 \\
        --out /tmp/bench_ccd --table bench/data/quick200_design_runs.csv

What it measured: docs/benchmark-log.md ("the calibration's CCD for the Jacobian").
"""

import argparse
import time
from pathlib import Path

from cotton_calib.diagnosis.campaign import design_rows
from cotton_calib.case import load_case
from cotton_calib.doe.design import design_for_case
from cotton_calib.sim.executors import LocalExecutor
from cotton_calib.sim.runner import run_specs, specs_from_design

from _common import with_stems


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default=str(Path(__file__).parents[1] / "cases" / "quick"))
    ap.add_argument("--stems", type=int, default=None, help="override the case's stem count, as bench_diagnose")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="/tmp/bench_ccd")
    ap.add_argument("--table", default="/tmp/bench_ccd/design_runs.csv")
    a = ap.parse_args()
    case = load_case(a.case)
    case = with_stems(case, a.stems)
    specs = specs_from_design(case, design_for_case(case))
    t0 = time.perf_counter()
    with LocalExecutor(a.workers) as ex:
        res = run_specs(case, specs, Path(a.out), executor=ex, progress=True)
    t1 = time.perf_counter()
    rows = design_rows(case, Path(a.out), cache=Path(a.table), progress=print)
    t2 = time.perf_counter()
    ok = int((res["status"] == "ok").sum())
    print(f"design runs: {ok} of {len(res)} ok in {t1 - t0:.0f} s; measured {len(rows)} through the photo path "
          f"in {t2 - t1:.0f} s")
    print(f"angle {rows['angle_deg'].min():.1f}–{rows['angle_deg'].max():.1f}°; table: {a.table}")


if __name__ == "__main__":
    main()

"""Benchmark of ``fineseek campaign``: drives per second with 1 and 2 Dask workers.

Run ``python -m tests.benchmarks.campaign [--drives N] [--json] [--population FILE]
[--design FILE]``. The design (by default the default drive, designed as ``fineseek run``
does, not timed) and the population (by default examples/population.toml) are the same for
every executor. For each of: 1 worker and 2 workers of a ``distributed.LocalCluster``, and this
process alone (``--workers 0``, for reference), the same N drives run through
:func:`bench.campaign.runner.run_dask` / ``run_in_process``, each drive on its own emulated
board through XCP with ``--fast`` timing. Printed per executor:

* ``start_s``: the cluster's start-up (worker processes spawned and registered);
* ``wall_drives_per_s``: N over the wall time from submitting the drives to the last row
  (every worker's first drive pays its imports and the numba cache load);
* ``steady_drives_per_s``: the rows after each worker's first, over the time they took.

The tables of all executors are compared (``identical``: the campaign is deterministic by
seed whatever the number of workers). The 1-minute load average is printed before and after:
other jobs on the machine slow every figure.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def _executors(drives: int, ctx, runs: list[tuple[str, int]]) -> dict[str, dict]:
    from bench.campaign.runner import dask_client, run_dask, run_in_process

    out: dict[str, dict] = {}
    for name, workers in runs:
        rows: dict[int, dict] = {}
        times: list[float] = []

        def on_row(row: dict, rows=rows, times=times) -> None:
            rows[row["drive"]] = row
            times.append(time.perf_counter())

        t0 = time.perf_counter()
        if workers == 0:
            start_s = 0.0
            t1 = time.perf_counter()
            run_in_process(ctx, range(drives), on_row)
        else:
            with dask_client(workers) as ex:
                t1 = time.perf_counter()
                start_s = t1 - t0
                run_dask(ex, ctx, range(drives), on_row)
        wall = times[-1] - t1
        first = max(1, workers)
        steady = ((len(times) - first) / (times[-1] - times[first - 1])
                  if len(times) > first and times[-1] > times[first - 1] else None)
        out[name] = {"workers": workers, "drives": len(rows), "start_s": start_s,
                     "wall_s": wall, "wall_drives_per_s": len(rows) / wall,
                     "steady_drives_per_s": steady,
                     "rows": [rows[i] for i in sorted(rows)]}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--drives", type=int, default=24)
    parser.add_argument("--population", type=Path, default=REPO / "examples" /
                        "population.toml")
    parser.add_argument("--design", type=Path, default=None,
                        help="design.json (default: design the default drive, not timed)")
    parser.add_argument("--no-in-process", action="store_true",
                        help="skip the in-process reference")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)

    from bench.campaign.controller import design_default, load_design
    from bench.campaign.drive import CampaignContext
    from bench.campaign.population import load_population
    from bench.plan import load_config, run_plan

    load_before = os.getloadavg()[0]
    cfg = load_config(None)
    plan = run_plan(cfg)
    pop = load_population(args.population)
    pop = pop.with_speeds(pop.speeds_rpm or (plan.estimate.target_rpm,))
    drives = min(args.drives, pop.drives)
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        design = args.design or design_default(Path(tmp) / "design", cfg, plan)
        design_s = time.perf_counter() - t
        ctx = CampaignContext(pop, load_design(design), cfg, plan)
        runs = [("1 worker", 1), ("2 workers", 2)]
        if not args.no_in_process:
            runs.append(("in process", 0))
        results = _executors(drives, ctx, runs)
    tables = {name: r.pop("rows") for name, r in results.items()}
    first = next(iter(tables.values()))
    differ = {name: [a["drive"] for a, b in zip(first, t, strict=True) if a != b]
              for name, t in tables.items()}
    identical = not any(differ.values())
    report = {"drives": drives, "population": str(args.population),
              "design_s": None if args.design else design_s, "identical": identical,
              "differing_drives": {k: v for k, v in differ.items() if v},
              "executors": results, "load_before": load_before,
              "load_after": os.getloadavg()[0], "cores": os.cpu_count()}
    if args.json:
        print(json.dumps(report, indent=2))
        return
    print(f"campaign benchmark: {drives} drives of {args.population.name}, {os.cpu_count()} "
          f"cores, load {load_before:.2f} before / {report['load_after']:.2f} after")
    for name, r in results.items():
        steady = r["steady_drives_per_s"]
        print(f"  {name:<10} start {r['start_s']:5.1f} s, {r['drives']} drives in "
              f"{r['wall_s']:6.1f} s: {r['wall_drives_per_s']:.2f} drives/s wall, "
              + (f"{steady:.2f} drives/s steady" if steady else "steady n/a"))
    print(f"  tables identical across executors: {identical}"
          + ("" if identical else f" (differing drives: {report['differing_drives']})"))


if __name__ == "__main__":
    main()

"""Benchmark: one robust synthesis of the paper's problem, its figures and its wall time.

Run ``python -m tests.benchmarks.synthesis [--repeat N] [--json]``. One synthesis is what
``design.synthesize`` does for a user: the scalar lambda search, the multiplier alternation,
recovery, the certificates, the independent verification (nominal, 8 vertices, 64 samples)
and, in implementable mode, the cover of the unmodelled dynamics and the mode sweep. The
figure printed is the median of the repeats after one warm-up (the first call in a process
also pays cvxpy's import and compilation; that is printed too). Target: 1.5 s median on the
project's 2-core machine.

Printed per mode: the guaranteed (certified) gamma and the verified worst ||W S|| on the box,
each over the floor |W(0)| (P(0) = 0 forces S(0) = 1, so nothing beats it), the crossovers and
phase margin of the nominal loop, and in implementable mode the smallest phase margin with a
secondary mode anywhere in the band.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import time


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    t0 = time.perf_counter()
    from design import DesignConfig, synthesize

    cfg = DesignConfig.default()
    weight = cfg.weight_tf()
    rows = []
    for implementable in (True, False):
        opts = dataclasses.replace(cfg.synthesis, implementable=implementable)
        t1 = time.perf_counter()
        synthesize(cfg.plant, weight, opts)  # warm-up
        first = time.perf_counter() - t1 + (t1 - t0 if implementable else 0.0)
        times = []
        for _ in range(args.repeat):
            t = time.perf_counter()
            r = synthesize(cfg.plant, weight, opts)
            times.append(time.perf_counter() - t)
        row = {
            "mode": "implementable" if implementable else "paper",
            "median_s": statistics.median(times), "min_s": min(times),
            "first_call_s": first, "repeats": args.repeat,
            "floor": r.floor, "gamma": r.gamma, "gamma_over_floor": r.gamma_over_floor,
            "verified_worst": r.robust_gamma_worst,
            "verified_over_floor": r.robust_gamma_worst / r.floor,
            "lambda": r.lam, "multipliers": [float(x) for x in r.scales],
            "lmis": len(r.lambda_history) + len(r.scale_history),
            "order": r.order, "crossover_hz": r.crossover_hz,
            "phase_margin_deg": r.phase_margin_deg,
            "peak_sensitivity": r.verification.nominal.s_norm,
            "modes_worst_phase_margin_deg": (None if r.modes is None
                                             else r.modes.worst_phase_margin_deg),
            "modes_max_t_band": None if r.modes is None else r.modes.max_t_band,
            "modes_loops": None if r.modes is None else r.modes.cases,
        }
        rows.append(row)
        if not args.json:
            modes = ("" if r.modes is None else
                     f"; with a mode in {cfg.synthesis.unmodelled.band_hz[0] / 1e3:.0f}-"
                     f"{cfg.synthesis.unmodelled.band_hz[1] / 1e3:.0f} kHz ({r.modes.cases} "
                     f"loops): all stable {r.modes.all_stable}, worst phase margin "
                     f"{r.modes.worst_phase_margin_deg:.1f} deg, max |T| {r.modes.max_t_band:.2f}")
            print(f"{row['mode']:13s}: median {row['median_s']:.3f} s, min {row['min_s']:.3f} s "
                  f"over {args.repeat} (first call {first:.2f} s); {row['lmis']} LMIs; "
                  f"guaranteed gamma {r.gamma:.4f} ({row['gamma_over_floor']:.4f} x floor "
                  f"{r.floor:.5f}), verified worst ||W S|| {r.robust_gamma_worst:.5f} "
                  f"({row['verified_over_floor']:.5f} x floor); order {r.order}, crossover "
                  f"{max(r.crossover_hz):.0f} Hz, phase margin {r.phase_margin_deg:.1f} deg, "
                  f"||S|| {row['peak_sensitivity']:.2f}{modes}")
    if args.json:
        print(json.dumps({"load_1min": os.getloadavg()[0], "rows": rows}))
    else:
        print(f"load average (1 min) {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()

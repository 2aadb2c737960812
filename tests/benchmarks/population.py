"""Benchmark: the whole design and the predicted seek over a population of random drives.

Run ``python -m tests.benchmarks.population [--drives 50] [--seed 1] [--json]``. Each drive
(design.population.draw_drives: actuator gain 0.5-2.0 x nominal, alpha and beta anywhere in the
+-10 % box, fundamentals 0.5-12 mm/s with decaying harmonics, 6X or 12X) goes through L_min,
the weight fit, the robust synthesis, Tustin and the fixed point, and its seek is predicted on
the integer controller against the drive's true actuator (design.population.predict). Prints
the worst certified gamma over the floor |W(0)|, the worst tracking error, residual and
per-harmonic error against their limits, and every failure; ``--json`` prints one object.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import statistics
import time

import numpy as np

from design import DesignConfig
from design.population import draw_drives, predict


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--drives", type=int, default=50)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)
    cfg = DesignConfig.default()
    t0 = time.perf_counter()
    rows, times = [], []
    for d in draw_drives(args.drives, args.seed, cfg):
        t = time.perf_counter()
        p = predict(d, cfg)
        times.append(time.perf_counter() - t)
        rows.append({
            "drive": d.index, "gain": d.gain, "alpha": d.actuator.alpha,
            "beta": d.actuator.beta, "rpm": d.rpm, "fundamental_mm_s": 1e3 * d.harmonics_m_s[0],
            "gamma": p.gamma, "floor": p.floor, "gamma_over_floor": p.gamma_over_floor,
            "verified_over_floor": p.verified_over_floor,
            "worst_ws": p.worst_ws, "crossover_hz": p.crossover_hz,
            "tracking_mm_s": 1e3 * p.tracking_error_m_s, "residual_mm_s": 1e3 * p.residual_m_s,
            "harmonic_mm_s": (1e3 * float(np.max(p.harmonic_error_m_s))
                              if p.harmonic_error_m_s.size else math.nan),
            "passed": p.passed, "error": p.error, "seconds": times[-1]})
        if not args.json:
            r = rows[-1]
            print(f"drive {d.index:3d}: gain {d.gain:4.2f}, {d.rpm:.0f} rpm, fundamental "
                  f"{r['fundamental_mm_s']:5.2f} mm/s -> gamma {p.gamma:.4f} "
                  f"(verified {p.worst_ws:.4f} = {r['verified_over_floor']:.3f} x |W(0)|), "
                  f"tracking {r['tracking_mm_s']:.3f}, "
                  f"residual {r['residual_mm_s']:.3f}, harmonic {r['harmonic_mm_s']:.3f} mm/s "
                  f"{'pass' if p.passed else 'FAIL ' + (p.error or '')} ({times[-1]:.1f} s)",
                  flush=True)
    ok = [r for r in rows if r["error"] is None]
    summary = {
        "drives": len(rows), "passed": sum(r["passed"] for r in rows),
        "failures": [{"drive": r["drive"], "error": r["error"]} for r in rows
                     if not r["passed"]],
        "worst_gamma_over_floor": max((r["gamma_over_floor"] for r in ok), default=math.nan),
        "worst_verified_over_floor": max((r["verified_over_floor"] for r in ok),
                                         default=math.nan),
        "worst_tracking_mm_s": max((r["tracking_mm_s"] for r in ok), default=math.nan),
        "worst_residual_mm_s": max((r["residual_mm_s"] for r in ok), default=math.nan),
        "worst_harmonic_mm_s": max((r["harmonic_mm_s"] for r in ok), default=math.nan),
        "tolerance_mm_s": 1e3 * cfg.tolerance_m_s, "v_emx_mm_s": 1e3 * cfg.v_emx_m_s,
        "median_seconds_per_drive": statistics.median(times),
        "total_seconds": time.perf_counter() - t0,
    }
    if args.json:
        print(json.dumps({**summary, "rows": rows}))
        return
    print(f"\n{summary['passed']}/{summary['drives']} drives pass; worst gamma "
          f"{summary['worst_gamma_over_floor']:.3f} x |W(0)| (verified "
          f"{summary['worst_verified_over_floor']:.3f} x; |W(0)| is tight only where no "
          "harmonic peak binds); worst tracking "
          f"{summary['worst_tracking_mm_s']:.3f} mm/s, residual "
          f"{summary['worst_residual_mm_s']:.3f} mm/s (tolerance {summary['tolerance_mm_s']:g}), "
          f"harmonic {summary['worst_harmonic_mm_s']:.3f} mm/s (v_emx "
          f"{summary['v_emx_mm_s']:.3f}); {summary['median_seconds_per_drive']:.1f} s per drive "
          f"median, {summary['total_seconds']:.0f} s in all")
    for f in summary["failures"]:
        print(f"  drive {f['drive']}: {f['error'] or 'predicted seek out of its limits'}")


if __name__ == "__main__":
    main()

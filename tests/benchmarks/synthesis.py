"""Benchmark: wall time of one robust synthesis for the paper's problem.

Run ``python -m tests.benchmarks.synthesis [--repeat N]``. One synthesis is the lambda search,
the backed-off solve, controller recovery and conditioning, and the independent verification
(nominal, 8 vertices, 64 samples). Target: <= 2 s on the project's 2-core machine. The first
run also pays cvxpy's import and compilation; the figure printed is the median of the
repeats after one warm-up.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time

from design import DesignConfig, synthesize


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    cfg = DesignConfig.default()
    weight = cfg.weight_tf()
    for implementable in (True, False):
        opts = dataclasses.replace(cfg.synthesis, implementable=implementable)
        synthesize(cfg.plant, weight, opts)  # warm-up
        times = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            r = synthesize(cfg.plant, weight, opts)
            times.append(time.perf_counter() - t0)
        mode = "implementable" if implementable else "paper (W S only)"
        print(f"{mode:18s}: median {statistics.median(times):.3f} s, min {min(times):.3f} s "
              f"over {args.repeat} runs; {len(r.lambda_history)} LMIs, gamma = {r.gamma:.4f}, "
              f"lambda = {r.lam:.4g}, worst ||W S|| on the box = {r.robust_gamma_worst:.4f}")


if __name__ == "__main__":
    main()

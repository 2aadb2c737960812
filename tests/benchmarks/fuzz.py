"""Fuzzing: ``python -m tests.benchmarks.fuzz [--cases 100000] [--seed 0]``.

Seeded mutations of valid inputs (and random bytes) into every decoder of
tests/reliability/hostile.py, spread evenly; prints per decoder the cases run, the escapes
(an exception that is not the decoder's typed error, with the first one), and the time.
"""

from __future__ import annotations

import argparse
import logging
import random
import time

from tests.reliability.hostile import TARGETS, random_case


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    logging.disable(logging.CRITICAL)
    per = args.cases // len(TARGETS)
    print(f"fuzz: {per * len(TARGETS)} cases, {per} per decoder, seed {args.seed}")
    print(f"{'decoder':18} {'cases':>7} {'escapes':>8} {'us/case':>8}  first escape")
    total = 0
    for name, target in TARGETS.items():
        rng = random.Random(f"{args.seed}-{name}")
        escapes, first = 0, ""
        t0 = time.perf_counter()
        for _ in range(per):
            data = random_case(rng, name)
            try:
                target(data)
            except Exception as exc:  # noqa: BLE001 - counting what escapes is the point
                escapes += 1
                first = first or f"{type(exc).__name__}: {str(exc)[:60]}"
        dt = (time.perf_counter() - t0) / per * 1e6
        total += escapes
        print(f"{name:18} {per:7d} {escapes:8d} {dt:8.0f}  {first}")
    print(f"escapes: {total}")


if __name__ == "__main__":
    main()

"""Fault campaign: ``python -m tests.benchmarks.faults [--trials 100] [--seed 0]``.

Per transport (classic CAN, CAN FD, SxI), ``--trials`` seeded captures and as many full flashes
under the link faults of tests/reliability/campaigns.py (2 % frame loss, 1 % duplication, 1 %
delayed up to 30 ms, truncation; serial also bit errors and cut writes; both directions),
then the power-cut series at every PGM packet. Prints the table docs/evidence.md quotes.
"""

from __future__ import annotations

import argparse
import collections
import logging
import platform
import time

from tests.reliability.campaigns import capture_trial, flash_trial, pgm_commands, power_cut_trial


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--transports", default="can,canfd,sxi")
    args = ap.parse_args()
    logging.basicConfig(level=logging.CRITICAL)
    print(f"fault campaign: {args.trials} trials per transport and kind, seed {args.seed}, "
          f"{platform.node()} ({__import__('os').cpu_count()} cores)")
    print(f"{'transport':10} {'kind':8} {'ok':>5} {'error':>6} {'silent':>7} {'faults':>7} "
          f"{'time s':>7}  most common error")
    total_silent = 0
    for transport in args.transports.split(","):
        for name, trial in (("capture", capture_trial), ("flash", flash_trial)):
            t0 = time.monotonic()
            counts: collections.Counter = collections.Counter()
            injected = 0
            errors: collections.Counter = collections.Counter()
            for i in range(args.trials):
                r = trial(transport, args.seed + i)
                counts[r.outcome] += 1
                injected += sum(r.injected.values())
                if r.outcome == "error":
                    errors[r.detail.split(":")[0]] += 1
                elif r.outcome == "silent":
                    print(f"  SILENT ({transport} {name} seed {args.seed + i}): {r.detail}")
            total_silent += counts["silent"]
            common = errors.most_common(1)[0] if errors else ("-", 0)
            print(f"{transport:10} {name:8} {counts['ok']:5d} {counts['error']:6d} "
                  f"{counts['silent']:7d} {injected:7d} {time.monotonic() - t0:7.1f}  "
                  f"{common[0]} ({common[1]})")
        t0 = time.monotonic()
        seq = pgm_commands(transport)
        found: collections.Counter = collections.Counter()
        cuts = [(0, "before")] + [(k, "after") for k in range(len(seq))] + \
            [(len(seq) - 1, "during")]
        for k, how in cuts:
            out = power_cut_trial(transport, k, how)
            found[(out.runs, ",".join(out.interrupted) or "clean")] += 1
        print(f"{transport:10} {'powercut':8} {len(cuts):5d} {0:6d} {0:7d} {len(cuts):7d} "
              f"{time.monotonic() - t0:7.1f}  booted/state: "
              + ", ".join(f"{r}/{s} x{n}" for (r, s), n in sorted(found.items())))
    print(f"silent corruptions: {total_silent}")


if __name__ == "__main__":
    main()

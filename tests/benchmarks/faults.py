"""Fault campaign: ``python -m tests.benchmarks.faults [--trials 100] [--seed 0] [--json]``.

Per transport (classic CAN, CAN FD, SxI), ``--trials`` seeded captures and as many full flashes
under the link faults of tests/reliability/campaigns.py (2 % frame loss, 1 % duplication, 1 %
delayed up to 30 ms, truncation; serial also bit errors and cut writes; both directions),
then the power-cut series at every PGM packet (``--no-power-cuts`` skips it). Prints the
table docs/evidence.md quotes; ``--json`` prints ``{"rows": [{"transport", "kind"
("capture" | "flash"), "ok", "error", "silent", "trials", "faults", "seconds",
"resumes"}], "power_cuts": [...], "load": [...]}``.
"""

from __future__ import annotations

import argparse
import collections
import json
import logging
import os
import platform
import sys
import time

from tests.reliability.campaigns import (
    CutNotReached,
    capture_trial,
    flash_trial,
    pgm_commands,
    power_cut_trial,
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--transports", default="can,canfd,sxi")
    ap.add_argument("--no-power-cuts", action="store_true", help="skip the power-cut series")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = ap.parse_args()
    logging.basicConfig(level=logging.CRITICAL)
    say = (lambda *a, **k: print(*a, **k, file=sys.stderr, flush=True)) if args.json \
        else print
    say(f"fault campaign: {args.trials} trials per transport and kind, seed {args.seed}, "
        f"{platform.node()} ({os.cpu_count()} cores, load {os.getloadavg()[0]:.2f})")
    say(f"{'transport':10} {'kind':8} {'ok':>5} {'error':>6} {'silent':>7} {'faults':>7} "
        f"{'time s':>7}  most common error")
    rows, cuts_rows = [], []
    for transport in args.transports.split(","):
        for name, trial in (("capture", capture_trial), ("flash", flash_trial)):
            t0 = time.monotonic()
            counts: collections.Counter = collections.Counter()
            injected = resumes = 0
            errors: collections.Counter = collections.Counter()
            for i in range(args.trials):
                r = trial(transport, args.seed + i)
                counts[r.outcome] += 1
                injected += sum(r.injected.values())
                resumes += r.resumes
                if r.outcome == "error":
                    errors[r.detail.split(":")[0]] += 1
                elif r.outcome == "silent":
                    say(f"  SILENT ({transport} {name} seed {args.seed + i}): {r.detail}")
            seconds = time.monotonic() - t0
            rows.append({"transport": transport, "kind": name, "ok": counts["ok"],
                         "error": counts["error"], "silent": counts["silent"],
                         "trials": args.trials, "faults": injected, "seconds": seconds,
                         "resumes": resumes})
            common = errors.most_common(1)[0] if errors else ("-", 0)
            say(f"{transport:10} {name:8} {counts['ok']:5d} {counts['error']:6d} "
                f"{counts['silent']:7d} {injected:7d} {seconds:7.1f}  "
                f"{common[0]} ({common[1]})" + (f"; {resumes} resumes" if resumes else ""))
        if args.no_power_cuts:
            continue
        t0 = time.monotonic()
        seq = pgm_commands(transport)
        found: collections.Counter = collections.Counter()
        cuts = [(0, "before")] + [(k, "after") for k in range(len(seq))] + \
            [(len(seq) - 1, "during")]
        failed, unplaced = [], 0
        for k, how in cuts:
            for _attempt in range(3):     # a cut the harness could not place is tried again
                try:
                    out = power_cut_trial(transport, k, how)
                except CutNotReached:
                    continue
                except AssertionError as exc:       # a guarantee broken: count, go on
                    failed.append(f"{how} #{k}: {exc}")
                    say(f"  POWER CUT FAILED ({transport} {how} #{k}): {exc}")
                    break
                found[(out.runs, ",".join(out.interrupted) or "clean")] += 1
                break
            else:
                unplaced += 1
        seconds = time.monotonic() - t0
        recovered = sum(found.values())
        cuts_rows.append({"transport": transport, "cuts": len(cuts), "recovered": recovered,
                          "failed": len(failed), "unplaced": unplaced, "seconds": seconds,
                          "failures": failed,
                          "found": {f"{r}/{s}": n for (r, s), n in sorted(found.items())}})
        say(f"{transport:10} {'powercut':8} {recovered:5d} {len(failed):6d} {0:7d} "
            f"{len(cuts):7d} {seconds:7.1f}  booted/state: "
            + ", ".join(f"{r}/{s} x{n}" for (r, s), n in sorted(found.items()))
            + (f"; {unplaced} cut points not reached" if unplaced else ""))
    say(f"silent corruptions: {sum(r['silent'] for r in rows)}")
    if args.json:
        print(json.dumps({"trials": args.trials, "seed": args.seed, "cores": os.cpu_count(),
                          "load": list(os.getloadavg()), "rows": rows,
                          "power_cuts": cuts_rows}, indent=2))


if __name__ == "__main__":
    main()

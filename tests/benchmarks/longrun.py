"""Long run: ``python -m tests.benchmarks.longrun [--runs 50]``.

Back-to-back runs of the pipeline's core on varied seeds, each through the bench's own link
set-up (bench.connection.open_link, embedded board, --fast): connect, identify, a capture
(regulate, disk and speed varied by the seed), the design reused (the board's controller
with a seed-dependent gain), RAM trial, flash with the commit and reset, and the board's
state read back. Prints failures, RSS and tracemalloc before/after, and the threads, open
file descriptors and virtual CAN channels left over (all must return to where they started).
"""

from __future__ import annotations

import argparse
import gc
import logging
import os
import threading
import time
import tracemalloc
import zlib
from types import SimpleNamespace

from bench.connection import open_link
from bench.flashing import flash, read_state
from protocol.memory_map import Channel, Mode
from tests.reliability.campaigns import scaled_image
from tests.reliability.faults import board_seek_test, capture


def _rss_mib() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def _fds() -> int:
    return len(os.listdir("/proc/self/fd"))


def _buses() -> int:
    from can.interfaces import virtual

    return sum(len(v) for v in virtual.channels.values())


def _args() -> SimpleNamespace:
    return SimpleNamespace(can=None, serial=None, bitrate=None, fd=True, data_bitrate=None,
                           can_ids=None, extended_ids=False, baud=921600, key_function=None,
                           memory_map=None, timeout=None, scenario=None, fast=True)


def one_run(seed: int) -> None:
    with open_link(_args()) as link:
        m = link.master
        m.read("id_board")
        codes = capture(m, Mode.REGULATE, 4000, int(Channel.VM | Channel.UF),
                        rpm=3600 + 120 * (seed % 31), disk=seed % 5)
        assert codes.shape == (2, 4000)
        data = scaled_image(link.board.firmware, 1.0 + 0.005 * (seed % 40))
        flash(m, data, board_seek_test(), ram_only=True)
        result = flash(m, data, board_seek_test(), reconnect=link.reconnect)
        assert result.verified
        assert read_state(m).running_crc == zlib.crc32(data[:-4])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=50)
    args = ap.parse_args()
    logging.basicConfig(level=logging.CRITICAL)
    one_run(10_000)                       # warm-up: JIT compilation, imports, caches
    gc.collect()
    before = {"threads": threading.active_count(), "fds": _fds(), "buses": _buses(),
              "rss": _rss_mib()}
    tracemalloc.start()
    snap0 = tracemalloc.take_snapshot()
    failures, durations = [], []
    for seed in range(args.runs):
        t0 = time.monotonic()
        try:
            one_run(seed)
        except Exception as exc:  # noqa: BLE001 - a long run counts failures, it does not stop
            failures.append(f"seed {seed}: {type(exc).__name__}: {exc}")
        durations.append(time.monotonic() - t0)
    gc.collect()
    snap1 = tracemalloc.take_snapshot()
    grown = sum(s.size_diff for s in snap1.compare_to(snap0, "filename")) / 1024
    after = {"threads": threading.active_count(), "fds": _fds(), "buses": _buses(),
             "rss": _rss_mib()}
    print(f"long run: {args.runs} runs, {len(failures)} failures, "
          f"{sum(durations):.1f} s ({min(durations):.2f}..{max(durations):.2f} s per run)")
    for f in failures:
        print("  " + f)
    print(f"RSS {before['rss']:.1f} -> {after['rss']:.1f} MiB; tracemalloc growth over the "
          f"runs {grown:.1f} KiB")
    print(f"threads {before['threads']} -> {after['threads']}, open fds {before['fds']} -> "
          f"{after['fds']}, virtual CAN buses {before['buses']} -> {after['buses']}")


if __name__ == "__main__":
    main()

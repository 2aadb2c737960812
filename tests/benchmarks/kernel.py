"""Benchmark of the emulator's physics kernel: ``python -m tests.benchmarks.kernel``.

Prints the JIT compile time (a fresh, uncached compile of the kernel) and the real-time
factor (simulated seconds per wall second) of 1 s of ``regulate`` at the scenario's loop rate
(500 kHz by default), on one core: best and median of several repetitions, without and with
recording the capture arrays.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numba

import emulator.kernel as kernel
from emulator import Drive, Scenario


def fresh_compile_seconds() -> float:
    """Compile the kernel's Python source anew (no on-disk cache) and time it."""
    dispatcher = numba.njit(cache=False, error_model="numpy")(kernel.run_kernel.py_func)
    drive = Drive(Scenario.default())
    real = kernel.run_kernel
    kernel.run_kernel = dispatcher
    try:
        t0 = time.perf_counter()
        drive.run(1, "regulate", record=False)
        return time.perf_counter() - t0
    finally:
        kernel.run_kernel = real


def realtime_factor(scenario: Scenario, seconds: float, repeats: int, record: bool,
                    mode: str = "regulate") -> tuple[float, float]:
    """(best, median) simulated seconds per wall second."""
    drive = Drive(scenario)
    drive.run(10, mode, record=False)                # load the cached machine code
    n = round(seconds * scenario.dsp.loop_rate_hz)
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        drive.run(n, mode, record=record)
        walls.append(time.perf_counter() - t0)
    return seconds / min(walls), seconds / statistics.median(walls)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=1.0)
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args(argv)
    sc = Scenario.default()
    print(f"JIT compile (fresh, uncached): {fresh_compile_seconds():.2f} s")
    rate_khz = sc.dsp.loop_rate_hz / 1e3
    for label, scenario, record in [
        ("regulate", sc, False),
        ("regulate, capture recorded", sc, True),
        ("regulate, no noise", sc.replace(disk={"noise_mm_s": 0.0}, adc={"uf_noise_v": 0.0}),
         False),
    ]:
        best, median = realtime_factor(scenario, args.seconds, args.repeats, record)
        print(f"{label:28s} {args.seconds:g} s at {rate_khz:g} kHz: real-time factor "
              f"{best:6.1f}x best, {median:6.1f}x median "
              f"({1e9 / (best * sc.dsp.loop_rate_hz):.1f} ns per tick)")


if __name__ == "__main__":
    main()

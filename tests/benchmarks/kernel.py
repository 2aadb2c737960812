"""Benchmark of the emulator's physics kernel and API: ``python -m tests.benchmarks.kernel``.

Real-time factors (simulated seconds per wall second) of 1 s of ``regulate`` at the
scenario's loop rate (500 kHz by default) on one core, best and median of ``--repeats`` runs:

* ``kernel``: ``Drive.run(n, "regulate", record=False)``, the tick loop alone;
* ``simulate``: ``emulator.simulate(scenario, 1.0, mode="regulate")``, what users and tests
  call: a fresh drive, the run and the capture it returns (codes recorded; the truth arrays
  are computed when first read); ``simulate_warm``: the next ``--repeats`` calls, once the
  process's allocator holds freed memory of a capture's size (the first calls fault their
  3 MB of fresh pages in, about 0.9 ms each on this machine);
* ``simulate_truth``: the same with every per-tick truth array read once;
* ``kernel_quiet``: the kernel without converter noise;
* ``clock_ghz``: the core's clock while measuring (:func:`clock_ghz`), and
  ``cycles_per_tick_kernel``: the kernel's time per tick in cycles of that clock, which does
  not move with the host's turbo state as the real-time factors do.

Also the JIT compile time of a fresh process with an empty numba cache, and the start-up of a
fresh process with the cache in place (that the cache is used). The 1-minute load average is
printed with the figures: other jobs on the machine slow every one of them.

One core: BLAS gets one thread here (set before numpy loads). The scenario set-up calls scipy
(matrix exponential, filter design), whose BLAS worker threads otherwise go on competing with
the tick loop for this machine's two cores (measured: a 4.7 ms second becomes 8.7 ms).
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402

from numba import njit  # noqa: E402

from emulator import Drive, Scenario, simulate  # noqa: E402
from emulator.kernel import _fma  # noqa: E402

#: The targets of the issue "Faults, speed and scale" (real-time factors).
TARGETS = {"kernel_rtf": 300.0, "simulate_rtf": 200.0}

_FIRST_RUN = ("import time; from emulator import Drive, Scenario; d = Drive(Scenario.default()); "
              "t0 = time.perf_counter(); d.run(1, 'regulate', record=False); "
              "d.run(1, 'regulate'); print(time.perf_counter() - t0)")


def first_run_seconds(fresh_cache: bool) -> float:
    """Wall time (s) of the first closed-loop runs in a new process: with ``fresh_cache`` the
    numba cache is an empty folder (a full JIT compile), else the usual cache (a load)."""
    env = dict(os.environ)
    with tempfile.TemporaryDirectory() as cache:
        if fresh_cache:
            env["NUMBA_CACHE_DIR"] = cache
        out = subprocess.run([sys.executable, "-c", _FIRST_RUN], env=env, check=True,
                             capture_output=True, text=True)
    return float(out.stdout.strip().splitlines()[-1])


def _walls(run: Callable[[], object], repeats: int) -> list[float]:
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        run()
        walls.append(time.perf_counter() - t0)
    return walls


def realtime_factors(run: Callable[[], object], seconds: float,
                     repeats: int) -> tuple[float, float]:
    """(best, median) simulated seconds per wall second of ``run``, which simulates
    ``seconds``."""
    walls = _walls(run, repeats)
    return seconds / min(walls), seconds / statistics.median(walls)


@njit(cache=True)
def _fma_chain(n: int, a: float, b: float) -> float:
    x = 1.0
    for _ in range(n):
        x = _fma(x, a, b)
    return x


def clock_ghz(steps: int = 50_000_000) -> float:
    """The core's clock now (GHz), from a chain of dependent fused multiply-adds taken at 4
    cycles each (best of 3; their latency on the Intel cores this runs on). The host's clock
    moves with its load and turbo state (3.5-4.2 GHz seen here), and every real-time factor
    with it: the benchmark prints it beside them, and the cycles per tick that do not move."""
    _fma_chain(10, 0.5, 0.1)
    best = min(_walls(lambda: _fma_chain(steps, 0.999, 1e-3), 3))
    return 4.0 * steps / best / 1e9


def measure(seconds: float = 1.0, repeats: int = 3) -> dict[str, float]:
    """All figures of the benchmark as a dict (real-time factors, seconds, load)."""
    sc = Scenario.default()
    quiet = sc.replace(disk={"noise_mm_s": 0.0}, adc={"uf_noise_v": 0.0})
    n = round(seconds * sc.dsp.loop_rate_hz)
    simulate(sc, 0.01, mode="regulate")            # load the cached machine code
    out: dict[str, float] = {}
    for key, scenario in (("kernel", sc), ("kernel_quiet", quiet)):
        drive = Drive(scenario)
        drive.run(10, "regulate", record=False)
        best, median = realtime_factors(lambda d=drive: d.run(n, "regulate", record=False),
                                        seconds, repeats)
        out[f"{key}_rtf"], out[f"{key}_rtf_median"] = best, median

    def with_truth() -> None:
        cap = simulate(sc, seconds, mode="regulate")
        for key in ("vd", "vf", "current", "xf"):
            cap.truth[key]

    best, median = realtime_factors(lambda: simulate(sc, seconds, mode="regulate"), seconds,
                                    repeats)
    out["simulate_rtf"], out["simulate_rtf_median"] = best, median
    # the same once the process's allocator holds memory of a capture's size: the first
    # calls of a process fault their fresh capture pages in (docs/emulator.md)
    best, median = realtime_factors(lambda: simulate(sc, seconds, mode="regulate"), seconds,
                                    repeats)
    out["simulate_warm_rtf"], out["simulate_warm_rtf_median"] = best, median
    best, median = realtime_factors(with_truth, seconds, repeats)
    out["simulate_truth_rtf"], out["simulate_truth_rtf_median"] = best, median
    out["ns_per_tick_kernel"] = 1e9 / (out["kernel_rtf"] * sc.dsp.loop_rate_hz)
    out["ns_per_tick_simulate"] = 1e9 / (out["simulate_rtf"] * sc.dsp.loop_rate_hz)
    out["clock_ghz"] = clock_ghz()
    out["cycles_per_tick_kernel"] = out["ns_per_tick_kernel"] * out["clock_ghz"]
    out["load_1min"] = os.getloadavg()[0]
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=1.0, help="simulated seconds per run")
    parser.add_argument("--repeats", type=int, default=3, help="runs per figure (best, median)")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    parser.add_argument("--no-compile", action="store_true",
                        help="skip the two fresh-process start-up measurements")
    args = parser.parse_args(argv)
    load_before = os.getloadavg()[0]
    figures = measure(args.seconds, args.repeats)
    if not args.no_compile:
        figures["jit_compile_s"] = first_run_seconds(fresh_cache=True)
        figures["jit_cached_s"] = first_run_seconds(fresh_cache=False)
    figures["load_1min_before"] = load_before
    figures["repeats"] = args.repeats
    figures["seconds"] = args.seconds
    if args.json:
        print(json.dumps({k: round(v, 4) if isinstance(v, float) else v
                          for k, v in figures.items()}))
        return
    rate_khz = Scenario.default().dsp.loop_rate_hz / 1e3
    print(f"{args.seconds:g} s of regulate at {rate_khz:g} kHz, best and median of "
          f"{args.repeats} (load {load_before:.2f} before, {figures['load_1min']:.2f} after)")
    for key, label in (("kernel", "kernel, no recording"),
                       ("simulate", "simulate() with its capture"),
                       ("simulate_warm", "  the next 3 calls (warm)"),
                       ("simulate_truth", "simulate(), truth arrays read"),
                       ("kernel_quiet", "kernel, no noise")):
        best, median = figures[f"{key}_rtf"], figures[f"{key}_rtf_median"]
        target = TARGETS.get(f"{key}_rtf")
        mark = f"   target {target:g}x: {'met' if best >= target else 'NOT met'}" if target else ""
        print(f"  {label:31s} {best:6.1f}x best {median:6.1f}x median "
              f"({1e9 / (best * rate_khz * 1e3):5.1f} ns per tick){mark}")
    print(f"  host clock                      {figures['clock_ghz']:.2f} GHz (a dependent FMA "
          f"chain); the kernel takes {figures['cycles_per_tick_kernel']:.1f} cycles per tick, "
          f"300x at this clock needs {figures['clock_ghz'] * 1e9 / (300 * rate_khz * 1e3):.1f}")
    if not args.no_compile:
        print(f"  JIT compile, empty cache        {figures['jit_compile_s']:.2f} s; "
              f"with the cache {figures['jit_cached_s']:.2f} s")


if __name__ == "__main__":
    main()

"""`fineseek simulate`: run the emulated drive offline and write the capture as MCAP."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path
from typing import Any

from bench.errors import UsageError
from bench.units import M_PER_MM, MM_PER_M, MV_PER_V

log = logging.getLogger(__name__)

MODES = ("idle", "regulate", "seek", "inject", "openloop")


def register(sub: Any) -> None:
    p = sub.add_parser(
        "simulate", help="run the emulated drive offline and write an MCAP capture",
        description="Run the emulated drive (physics kernel and the board's fixed-point loop "
                    "with its factory controller) offline; print rms of v_m and u_f and the "
                    "disk's disturbance harmonics; write the capture as MCAP.")
    p.add_argument("--scenario", type=Path, help="scenario TOML (default: built-in DVD 12X)")
    p.add_argument("--seconds", type=float, default=0.2, help="captured time, s (default 0.2)")
    p.add_argument("--mode", choices=MODES, default="regulate", help="default: regulate")
    p.add_argument("--rpm", type=float, help="disk speed, rev/min (default: scenario)")
    p.add_argument("--disk", type=int, default=0, help="disk index (default 0)")
    p.add_argument("--settle", type=float, default=0.05, metavar="S",
                   help="unrecorded run before the capture, s (default 0.05)")
    p.add_argument("--injection-hz", type=float, default=700.0,
                   help="inject/openloop sine frequency, Hz (default 700)")
    p.add_argument("--injection-mm-s", type=float, default=2.0,
                   help="inject: amplitude added to the velocity error, mm/s (default 2)")
    p.add_argument("--injection-v", type=float, default=0.05,
                   help="openloop: DAC sine amplitude, V (default 0.05)")
    p.add_argument("--tracks", type=int, help="seek: tracks to move (default: scenario)")
    p.add_argument("--out", type=Path, default=Path("runs/simulate.mcap"),
                   help="MCAP file to write (default runs/simulate.mcap)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run)


def summarize(cap: Any) -> dict[str, Any]:
    """rms of v_m and u_f and, per disturbance harmonic, the disk's truth and what v_m shows
    at that frequency (single-bin DFT over the capture)."""
    import numpy as np

    vm, uf = cap.vm, cap.uf
    n = np.arange(len(cap))
    harmonics = []
    h = cap.truth.get("vd_harmonics", {})
    for f, amp in zip(h.get("frequency_hz", []), h.get("amplitude_m_s", []), strict=True):
        z = 2 * np.mean((vm - vm.mean()) * np.exp(-2j * np.pi * f * n / cap.rate_hz))
        harmonics.append({"frequency_hz": round(float(f), 3),
                          "disk_amplitude_mm_s": round(float(amp) * MM_PER_M, 4),
                          "vm_amplitude_mm_s": round(float(abs(z)) * MM_PER_M, 4)})
    return {
        "mode": cap.mode, "samples": len(cap), "rate_hz": cap.rate_hz,
        "rpm": cap.truth.get("rpm"), "disk": cap.truth.get("disk"),
        "vm_rms_mm_s": round(float(np.sqrt(np.mean(vm ** 2))) * MM_PER_M, 4),
        "vm_ac_rms_mm_s": round(float(vm.std()) * MM_PER_M, 4),
        "vm_mean_mm_s": round(float(vm.mean()) * MM_PER_M, 4),
        "uf_rms_mv": round(float(np.sqrt(np.mean(uf ** 2))) * MV_PER_V, 4),
        "vm_peak_mm_s": round(float(np.abs(vm).max()) * MM_PER_M, 4),
        "saturation": cap.truth.get("saturation", {}),
        "harmonics": harmonics,
    }


def _print_summary(s: dict[str, Any], out: Path) -> None:
    print(f"{s['mode']}: {s['samples']} samples at {s['rate_hz'] / 1e3:g} kHz, "
          f"{s['rpm']:g} rpm, disk {s['disk']}")
    print(f"  v_m rms {s['vm_rms_mm_s']:.3f} mm/s (ac {s['vm_ac_rms_mm_s']:.3f}, "
          f"mean {s['vm_mean_mm_s']:.3f}, peak {s['vm_peak_mm_s']:.3f})")
    print(f"  u_f rms {s['uf_rms_mv']:.3f} mV")
    sat = {k: v for k, v in s["saturation"].items() if v}
    if sat:
        print(f"  saturation (ticks): {sat}")
    if s["harmonics"]:
        print("  harmonic   f [Hz]   disk [mm/s]   in v_m [mm/s]")
        for i, h in enumerate(s["harmonics"], 1):
            print(f"  {i:>8d} {h['frequency_hz']:>8.1f} {h['disk_amplitude_mm_s']:>13.3f} "
                  f"{h['vm_amplitude_mm_s']:>15.3f}")
    print(f"  wrote {out}")


def run(args: argparse.Namespace) -> int:
    from bench.connection import load_scenario
    from bench.recording import Recording
    from emulator import EmulatorError, simulate

    sc = load_scenario(args.scenario)
    if not args.seconds > 0:
        raise UsageError(f"--seconds must be > 0, got {args.seconds}")
    kwargs: dict[str, Any] = {}
    if args.mode == "inject":
        kwargs = {"injection_hz": args.injection_hz,
                  "injection_m_s": args.injection_mm_s * M_PER_MM}
    elif args.mode == "openloop":
        kwargs = {"injection_hz": args.injection_hz, "injection_v": args.injection_v}
    elif args.mode == "seek":
        kwargs = {"tracks": args.tracks if args.tracks is not None else sc.seek.tracks}
    try:
        log.info("simulating %.3f s of %s", args.seconds, args.mode)
        cap = simulate(sc, args.seconds, mode=args.mode, disk=args.disk, rpm=args.rpm,
                       settle_s=args.settle, **kwargs)
    except EmulatorError as exc:
        raise UsageError(str(exc)) from None
    with Recording(args.out) as rec:
        rec.add_capture(cap, name="capture", scenario=sc.to_toml())
        rec.add_metadata("simulate", {"argv": sys.argv[1:], "mode": args.mode,
                                      "seconds": args.seconds, "settle_s": args.settle,
                                      "scenario_source": sc.source})
    summary = summarize(cap)
    if args.json:
        summary["out"] = str(args.out)
        print(json.dumps(summary, indent=2))
    else:
        _print_summary(summary, args.out)
    return 0

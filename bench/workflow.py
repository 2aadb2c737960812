"""The board work of a run's steps (docs/run.md, "The steps of a run") that the single-step
commands reuse: the loop gain adjustment, the disturbance captures and their estimates.

These are functions of a :class:`~bench.board_client.BoardClient`, a design configuration and
a plan, not of a run context: ``fineseek run`` calls them from its steps
(:mod:`bench.run_steps`), ``fineseek adjust`` and ``fineseek estimate`` on their own.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np

from bench import progress
from bench.board_client import BoardCapture, BoardClient, restoring
from bench.plan import AdjustPlan, EstimatePlan
from bench.units import M_PER_MM, MM_PER_M

log = logging.getLogger(__name__)



# ----------------------------------------------------------------------------------------------
# helpers shared with the single-step commands


def nominal_plant_tf(cfg, k_c: float = 1.0):
    """``K_v P_fn`` with the driver pole (V -> m/s), the nominal gain scaled by ``k_c``."""
    plant = cfg.plant.scaled(k_c) if k_c != 1.0 else cfg.plant
    return plant.tf(driver=True)


def record_capture(rec, cap: BoardCapture, name: str) -> None:
    """Add a board capture to the session recording (if there is one)."""
    if rec is not None:
        rec.add_capture(cap, name=name)


@dataclass
class AdjustOutcome:
    result: Any              # design.gain_adjust.GainAdjustResult
    plan: Any                # design.gain_adjust.InjectionPlan
    gain_register: int       # the register before the adjustment (restored after)
    captures: list[BoardCapture]


def run_gain_adjustment(board: BoardClient, cfg, plan: AdjustPlan,
                        rpm: float | None = None) -> AdjustOutcome:
    """Loop gain adjustment on the board (paper eq. 5): inject at f0, demodulate, iterate the
    controller gain until the phase matches the nominal loop with the board's own controller.

    The gain register is restored afterwards: K_c is a measurement, not a setting.
    """
    from design.gain_adjust import (
        GainAdjustment,
        adjust_gain,
        choose_injection,
        measure_response,
    )
    from design.loop import DiscreteLoop

    fmt = board.identify().format
    running = board.running_controller()
    nominal = DiscreteLoop(nominal_plant_tf(cfg), running.controller, fmt)
    if rpm is not None:
        board.master.write("rpm", int(round(rpm)))
    rotation_hz = float(board.master.read("rpm")) / 60.0
    inj = choose_injection(nominal, rotation_hz, amplitude_m_s=plan.amplitude_mm_s * M_PER_MM,
                           min_window_s=plan.min_window_s)
    dec = plan.decimation
    samples = int(round(inj.window_ticks / dec))
    g0 = board.gain_register
    captures: list[BoardCapture] = []

    def measure(k: float) -> complex:
        board.set_gain_register(round(g0 * k))
        with progress.bar(f"gain adjustment K={k:.4f}") as bar:
            cap = board.capture("inject", samples, decimation=dec, channels=("vm", "inj"),
                                delay_ticks=inj.settle_ticks, injection_hz=inj.freq_hz,
                                injection_m_s=inj.amplitude_m_s, progress=bar)
        cap.extra["gain_factor"] = k
        captures.append(cap)
        return measure_response(cap.si("vm"), cap.si("inj"), cap.rate_hz, inj.freq_hz,
                                rotation_hz)

    with restoring(lambda: board.set_gain_register(g0), "restore the gain register"):
        result = adjust_gain(measure, GainAdjustment.from_loop(nominal, inj.freq_hz,
                                                               plan.tolerance_deg),
                             max_iterations=plan.max_iterations)
    return AdjustOutcome(result, inj, g0, captures)


def disturbance_captures(board: BoardClient, plan: EstimatePlan,
                         rec=None) -> dict[float, list[BoardCapture]]:
    """Regulate-mode captures of v_m and u_f on every disk at every speed."""
    out: dict[float, list[BoardCapture]] = {}
    rate = board.identify().loop_rate_hz
    samples = int(round(plan.seconds * rate / plan.decimation))
    for rpm in plan.speeds_rpm:
        caps = []
        for disk in range(plan.disks):
            with progress.bar(f"capture {rpm:g} rpm disk {disk}") as bar:
                cap = board.capture("regulate", samples, decimation=plan.decimation,
                                    channels=("vm", "uf"), delay_ticks=int(plan.settle_s * rate),
                                    rpm=rpm, disk=disk, progress=bar)
            record_capture(rec, cap, f"disturbance_{rpm:g}rpm_disk{disk}")
            caps.append(cap)
        out[float(rpm)] = caps
    return out


@dataclass
class SpeedEstimate:
    rpm: float
    estimates: list            # design.estimation.DisturbanceEstimate per disk
    average: Any               # design.estimation.DisturbanceAverage

    def section(self) -> dict[str, Any]:
        a = self.average
        return {"harmonics": [{"frequency_hz": float(f), "amplitude_mm_s": float(v * MM_PER_M)}
                              for f, v in zip(a.frequency_hz, a.amplitude_m_s, strict=True)],
                "disks": int(a.count),
                "spread": [float(s) for s in a.spread] if a.count > 1 else [],
                "max_mm_s": [float(v * MM_PER_M) for v in a.amplitude_max_m_s],
                "bias_mm_s": float(np.mean([e.bias_m_s for e in self.estimates]) * MM_PER_M)}


def estimate_speeds(captures: dict[float, list], cfg, k_c: float, plan: EstimatePlan,
                    loop_rate_hz: float) -> dict[float, SpeedEstimate]:
    """Eq. (4) on every capture, averaged over the disks at each speed."""
    from design.estimation import average_estimates, estimate_disturbance

    plant = nominal_plant_tf(cfg)
    out = {}
    for rpm, caps in captures.items():
        ests = [estimate_disturbance(c.si("vm"), c.si("uf"), c.rate_hz, plant, rpm / 60.0,
                                     k_c=k_c, n_harmonics=plan.harmonics,
                                     loop_rate_hz=loop_rate_hz) for c in caps]
        out[rpm] = SpeedEstimate(rpm, ests, average_estimates(ests))
    return out

"""Trials shared by the reliability tests and ``python -m tests.benchmarks.faults``.

Each trial builds a fresh emulated board, does one thing to it under faults, and judges the
outcome with a clean link and the board's own memory: a trial is ``ok`` (bit-exact),
``error`` (a typed error with a message, the board consistent) or ``silent`` (wrong data or a
corrupt board with no error: the number that must stay 0).
"""

from __future__ import annotations

import time
import zlib
from dataclasses import dataclass, field

from bench.board_client import BoardClient
from bench.errors import BenchError
from bench.flashing import flash, read_state, rollback
from protocol import XcpError, image
from protocol.constants import Command
from protocol.dsp_format import FixedPointController
from protocol.master import Timeouts
from protocol.memory_map import ControllerSource

from .faults import FAST_TIMEOUTS, Rig, board_seek_test

BANKS = {ControllerSource.BANK_A: "FLASH_A", ControllerSource.BANK_B: "FLASH_B"}

#: the issue's link faults: 2 % frame loss, 1 % duplication, random delays, truncation
CAN_FAULTS = {"loss": 0.02, "dup": 0.01, "delay": 0.01, "trunc": 0.005}
#: serial: the same packet faults plus bit errors (per byte) and truncated writes
SXI_FAULTS = {"loss": 0.02, "dup": 0.01, "delay": 0.01}
SXI_NOISE = {"ber_byte": 2e-4, "trunc": 0.005}


@dataclass
class Trial:
    """One trial's outcome: ``ok``, ``error`` or ``silent``, what was injected, why."""

    outcome: str
    detail: str = ""
    injected: dict[str, int] = field(default_factory=dict)
    resumes: int = 0          # faults the flash procedure resumed after


def scaled_image(firmware, factor: float) -> bytes:
    """The factory controller with its gain register scaled: a distinct, sane image."""
    ref = firmware.controller()
    return image.pack(FixedPointController(ref.sections, ref.shifts, round(ref.gain * factor),
                                           ref.fmt), 500_000)


def running_image(firmware) -> tuple[int, bytes]:
    """(boot source, the image bytes the board booted), read from the board's memory."""
    src = firmware.boot_source
    return int(src), bytes(firmware._reference)


def rig_faults(transport: str) -> dict:
    if transport == "sxi":
        return {"master_faults": SXI_FAULTS, "slave_faults": SXI_FAULTS, "line_noise": SXI_NOISE}
    return {"master_faults": CAN_FAULTS, "slave_faults": CAN_FAULTS}


def capture_trial(transport: str, seed: int, samples: int = 2000) -> Trial:
    """A capture under link faults, the bench's own (:meth:`BoardClient.capture`, which runs
    a capture the link fails again), compared with the board's buffer (bit-exact)."""
    with Rig(transport, seed=seed, timeouts=FAST_TIMEOUTS, **rig_faults(transport)) as rig:
        try:
            rig.master.connect()
            cap = BoardClient(rig.master).capture("regulate", samples, channels=("vm", "uf"),
                                                  rpm=3600 + 60 * (seed % 50), disk=seed % 4)
        except (XcpError, BenchError, RuntimeError, TimeoutError) as exc:
            injected = rig.injected()
            master = rig.clean_master()
            master.connect()
            alive = master.read("id_board") == "FS-DVD-EMU"
            return Trial("error" if alive and str(exc) else "silent",
                         f"{type(exc).__name__}: {exc}", injected)
        injected = rig.injected()
        got = b"".join(cap.codes[c].astype("<i2").tobytes() for c in ("vm", "uf"))
        truth = bytes(rig.firmware._memory["CAPTURE"][:len(got)])
        ok = got == truth
        return Trial("ok" if ok else "silent", "" if ok else "capture differs from the board's "
                     "buffer", injected)


def flash_trial(transport: str, seed: int) -> Trial:
    """A full flash under link faults; the judge reads the board's flash directly."""
    with Rig(transport, seed=seed, **rig_faults(transport)) as rig:
        old = scaled_image(rig.firmware, 1.1)
        new = scaled_image(rig.firmware, 1.0 + 0.01 * (seed % 20 + 2))
        rig.faults(False)
        rig.master.timeouts = Timeouts()            # set-up on a clean link, the standard's
        rig.master.connect()                        # timeouts (the host may be loaded)
        flash(rig.master, old, board_seek_test())
        rig.master.timeouts = FAST_TIMEOUTS
        rig.faults(True)
        error = ""
        try:
            rig.master.connect()
            result = flash(rig.master, new, board_seek_test())
        except (XcpError, BenchError, RuntimeError, TimeoutError) as exc:
            error = f"{type(exc).__name__}: {exc}"
            result = None
        injected = rig.injected()
        verdict = judge_board(rig, {zlib.crc32(old[:-4]), zlib.crc32(new[:-4])})
        if verdict:
            return Trial("silent", verdict, injected)
        if result is not None:
            src, ref = running_image(rig.firmware)
            if not (result.verified and ref[:len(new)] == new and src == result.bank):
                return Trial("silent", "flash reported success but the board runs something "
                             "else", injected)
            return Trial("ok", "", injected, len(result.recoveries))
        return Trial("error" if error else "silent", error, injected)


def judge_board(rig: Rig, allowed_crcs: set[int]) -> str:
    """'' if the board boots a CRC-valid image in ``allowed_crcs`` after a power cycle and
    its state reads back consistently over a clean link; else what is wrong."""
    fw = rig.firmware
    fw.boot()                                        # what would it boot now?
    rig.power.slave = type(rig.power.slave)(fw, rig.power.config)
    src, ref = running_image(fw)
    if src not in BANKS:
        return f"board booted {ControllerSource(src).name}, not a flash bank"
    img = image.unpack(ref)
    if img.crc32 not in allowed_crcs:
        return f"board runs CRC 0x{img.crc32:08X}, neither the old nor the new image"
    master = rig.clean_master()
    time.sleep(0.05)                                 # late packets of the faulty link land
    master.connect()
    state = read_state(master)
    if state.running_crc != img.crc32 or state.boot_source != src:
        return f"state over XCP disagrees with the board: {state.describe()}"
    return ""


def pgm_commands(transport: str) -> list[int]:
    """The command codes the master sends from GET_SEED (PGM) to PROGRAM_RESET, from a
    clean flash: the cut points of the power-cut campaign."""
    with Rig(transport) as rig:
        rig.master.connect()
        flash(rig.master, scaled_image(rig.firmware, 1.1), board_seek_test())
        seen: list[int] = []
        rig.power.arm(lambda p, i: seen.append(p[0]))
        flash(rig.master, scaled_image(rig.firmware, 1.2), board_seek_test())
    start = seen.index(Command.GET_SEED)
    end = seen.index(Command.PROGRAM_RESET, start)
    return seen[start:end + 1]


class CutNotReached(AssertionError):
    """The interrupted flash ended before the planned cut point (e.g. it gave up early on a
    loaded host): the trial says nothing about the board, and may be run again."""


@dataclass
class CutOutcome:
    """What one power cut left and what the bench did about it."""

    cut: str                  # e.g. "after #7 PROGRAM_NEXT"
    found: str                # the state the bench reported after the cut
    interrupted: tuple[str, ...]
    runs: str                 # "old" or "new"
    flash_error: str          # the interrupted flash's error ('' if it completed)


def power_cut_trial(transport: str, index: int, how: str = "after") -> CutOutcome:
    """Cut the power at PGM packet ``index`` (counted from GET_SEED), then check the board
    boots a valid controller, the bench reports the state, resumes (flash again: the new
    image runs) and rolls back (the old image runs). Raises AssertionError otherwise."""
    with Rig(transport) as rig:
        old = scaled_image(rig.firmware, 1.1)
        new = scaled_image(rig.firmware, 1.2)
        crc_old, crc_new = zlib.crc32(old[:-4]), zlib.crc32(new[:-4])
        rig.master.connect()
        flash(rig.master, old, board_seek_test())
        counting = {"on": False, "k": 0, "where": ""}

        def plan(packet: bytes, _i: int) -> str | None:
            if packet[0] == Command.GET_SEED and not counting["on"]:
                counting["on"] = True
            if not counting["on"]:
                return None
            k = counting["k"]
            counting["k"] += 1
            if k == index and rig.power.cuts == 0:
                counting["where"] = f"{how} #{k} {Command(packet[0]).name}"
                return how
            return None

        rig.power.arm(plan)
        rig.master.timeouts = FAST_TIMEOUTS          # the cut costs milliseconds, not seconds
        error = ""
        try:
            flash(rig.master, new, board_seek_test())
        except (XcpError, BenchError) as exc:
            error = f"{type(exc).__name__}: {exc}"
        rig.power.disarm()
        rig.master.timeouts = Timeouts()
        if rig.power.cuts != 1:
            raise CutNotReached(f"cut point {index} never reached ({error or 'no error'})")
        # the board boots a CRC-valid controller, the old or the new one
        src, ref = running_image(rig.firmware)
        assert src in BANKS, f"{counting['where']}: booted {ControllerSource(src).name}"
        running = image.unpack(ref).crc32
        assert running in (crc_old, crc_new), f"{counting['where']}: garbage runs"
        # the old bank is never touched
        assert bytes(rig.firmware._memory["FLASH_A"][:len(old)]) == old
        master = rig.master
        master.connect()
        state = read_state(master)
        assert state.running_crc == running and state.boot_source == src
        assert state.banks[ControllerSource.BANK_A].valid
        outcome = CutOutcome(counting["where"], state.describe(), state.interrupted,
                             "old" if running == crc_old else "new", error)
        # resume: the same image again completes the attempt
        result = flash(master, new, board_seek_test())
        assert result.verified and result.crc32 == crc_new
        after = read_state(master)
        assert after.running_crc == crc_new and after.interrupted == ()
        assert after.banks[ControllerSource.BANK_A].crc32 == crc_old
        # roll back: the other bank holds the old image
        rollback(master)
        back = read_state(master)
        assert back.running_crc == crc_old and back.interrupted == ()
        return outcome


"""Safe flashing of a coefficient image: RAM trial, inactive bank, commit marker last.

The procedure follows the field's conventions (XCP PGM; the A/B schemes of MCUboot and RAUC):

1. **state** — read what the board holds before touching anything: the bank it booted, the
   boot record (the commit marker), each bank's validity and CRC, the controller running, and
   the traces of an interrupted earlier attempt (a torn bank, a missing boot record, a commit
   not yet followed by a reset);
2. **check** — the interlocks (:mod:`bench.interlocks`) on the image;
3. **ram-trial** — download to the calibration RAM page and select it; **ram-seek** — run the
   seek test through the injected callable; **ram-check** — the board loaded exactly this
   image (``controller_crc``);
   ``ram_only`` stops here, the trial image stays on the working page until the next reset;
4. **unlock** — seed/key for PGM, PROGRAM_START;
5. **program** — erase and program the INACTIVE bank only (the board refuses the other);
6. **verify** — the board's BUILD_CHECKSUM against the host's checksum of the same type (the
   one the board declares, :mod:`protocol.checksum`), and the bank read back and decoded as
   an image;
7. **commit** — erase and program the boot record selecting the new bank: the last write;
8. **reset** — PROGRAM_RESET, connect again;
9. **reverify** — ``boot_source`` is the new bank, ``controller_crc`` is the image's CRC, the
   boot record selects it;
10. **health** — the seek test again on the controller booted from flash; if it fails, the
    boot record is switched back to the old bank and the board reset (**revert**).

A power cut at any point leaves the board booting a CRC-valid controller: the old one until
the boot record is rewritten, then the new one (the board falls back to the other valid bank
while the record is erased). :func:`read_state` reports what an interrupted attempt left;
:func:`flash` with the same image resumes it (skipping what is already done), and
:func:`rollback` undoes it (or, with nothing interrupted, switches back to the other bank).

The decisions are pure functions of what :func:`read_state` found and what is asked:
:func:`plan_flash`, :func:`plan_rollback` and :func:`plan_revert` return a :class:`FlashPlan`
(its :class:`FlashStep` s, the bank it ends on, what it resumes), and an executor carries the
plan out over the master. Every step is an event ``on_event(kind, message, data)`` (kinds
``flash.<step>``, the bench puts them on the MCAP log channel) and a log line.
"""

from __future__ import annotations

import logging
import time
import zlib
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

from bench.board_client import read_identity
from bench.errors import CheckFailed, LinkError, UsageError
from boardspec import BoardIdentity
from protocol import XcpArgumentError, XcpError, checksum, image
from protocol.constants import CalPageMode, Command, ErrorCode, Resource
from protocol.errors import XcpLinkLostError, XcpResponseError, XcpTransportError
from protocol.memory_map import BOOT_RECORD_SIZE, boot_record, parse_boot_record

log = logging.getLogger(__name__)

__all__ = [
    "BankState",
    "BoardState",
    "FlashError",
    "FlashPlan",
    "FlashResult",
    "FlashStep",
    "Resume",
    "ResumePolicy",
    "SeekTest",
    "SeekVerdict",
    "flash",
    "plan_flash",
    "plan_revert",
    "plan_rollback",
    "read_state",
    "rollback",
]

#: ControllerSource values of the banks and their names
BANK_A, BANK_B = 1, 2
BANK_LETTER = {BANK_A: "A", BANK_B: "B"}
_SEGMENT = {BANK_A: "FLASH_A", BANK_B: "FLASH_B"}
_SOURCE_NAME = {0: "RAM", 1: "bank A", 2: "bank B", 3: "factory"}

EventHook = Callable[[str, str, Mapping[str, Any]], None]


@dataclass(frozen=True)
class SeekVerdict:
    """The outcome of a seek test.

    Attributes
    ----------
    passed : bool
        Whether the seek met its limits.
    message : str
        One line for the operator.
    data : dict
        Figures (e.g. ``max_error_mm_s``, ``residual_mm_s``).
    """

    passed: bool
    message: str = ""
    data: Mapping[str, Any] = field(default_factory=dict)


#: ``seek_test(master) -> SeekVerdict``: runs a seek on the controller the board runs now
SeekTest = Callable[[Any], SeekVerdict]


class FlashError(LinkError):
    """The board failed or refused a step of the procedure (exit 3); ``step`` names it and
    ``error`` is the link's error behind it (None for a board that answered, but not what the
    step expected)."""

    def __init__(self, step: str, message: str, error: BaseException | None = None) -> None:
        super().__init__(f"flash {step}: {message}")
        self.step = step
        self.error = error


class _HealthFailed(Exception):
    """The health check failed after the reset: the flash turns into a revert to ``bank``."""

    def __init__(self, verdict: SeekVerdict, bank: int | None) -> None:
        super().__init__(verdict.message)
        self.verdict = verdict
        self.bank = bank


@dataclass(frozen=True)
class BankState:
    """One flash bank as read back.

    Attributes
    ----------
    bank : int
        1 (A) or 2 (B).
    erased : bool
        The image area reads all 0xFF.
    valid : bool
        It holds an image the board would boot (format, loop rate, CRC, ranges).
    crc32 : int or None
        The image's CRC-32 when valid.
    problem : str or None
        Why a non-erased bank is not valid.
    """

    bank: int
    erased: bool
    valid: bool
    crc32: int | None
    problem: str | None

    @property
    def letter(self) -> str:
        return BANK_LETTER[self.bank]

    def describe(self) -> str:
        if self.valid:
            return f"bank {self.letter} valid (CRC 0x{self.crc32:08X})"
        if self.erased:
            return f"bank {self.letter} erased"
        return f"bank {self.letter} INVALID ({self.problem})"


@dataclass(frozen=True)
class BoardState:
    """What the board holds, read before (and after) a flash.

    Attributes
    ----------
    board, firmware : str
        Identification.
    boot_source : int
        What the last boot loaded (ControllerSource: 1 A, 2 B, 3 factory).
    controller_source : int
        Where the running controller came from (0 RAM page, 1 A, 2 B, 3 factory).
    running_crc : int
        CRC-32 of the running controller's image.
    selected_bank : int or None
        The bank the boot record selects; None when the record is erased or corrupt.
    boot_sequence : int or None
        The boot record's sequence number.
    banks : dict of int to BankState
    interrupted : tuple of str
        Traces of an interrupted attempt: ``torn-bank``, ``no-boot-record``,
        ``pending-reset`` (committed, not yet rebooted), ``fell-back`` (the record selects a
        bank the board could not boot).
    """

    board: str
    firmware: str
    boot_source: int
    controller_source: int
    running_crc: int
    selected_bank: int | None
    boot_sequence: int | None
    banks: dict[int, BankState]
    interrupted: tuple[str, ...]

    @property
    def active_bank(self) -> int | None:
        """The bank the board booted, None if it booted the factory controller."""
        return self.boot_source if self.boot_source in BANK_LETTER else None

    @property
    def inactive_bank(self) -> int:
        """The bank a new image goes to: never the one booted, nor a valid selected one."""
        if self.active_bank is not None:
            return BANK_B if self.active_bank == BANK_A else BANK_A
        sel = self.selected_bank
        if sel is not None and self.banks[sel].valid:
            return BANK_B if sel == BANK_A else BANK_A
        return BANK_A

    def bank_with(self, crc32: int) -> int | None:
        """The bank holding a valid image with this CRC, preferring the active one."""
        order = [b for b in (self.active_bank, BANK_A, BANK_B) if b is not None]
        for b in order:
            if self.banks[b].valid and self.banks[b].crc32 == crc32:
                return b
        return None

    def describe(self) -> str:
        """One line: what runs, what the boot record says, the banks, what was interrupted."""
        sel = "erased" if self.selected_bank is None else f"bank {BANK_LETTER[self.selected_bank]}"
        parts = [f"booted {_SOURCE_NAME.get(self.boot_source, self.boot_source)}",
                 f"running {_SOURCE_NAME.get(self.controller_source, '?')} "
                 f"(CRC 0x{self.running_crc:08X})",
                 f"boot record {sel}",
                 *(self.banks[b].describe() for b in (BANK_A, BANK_B))]
        if self.interrupted:
            parts.append("interrupted attempt: " + ", ".join(self.interrupted))
        return "; ".join(parts)

    def as_dict(self) -> dict[str, Any]:
        return {
            "board": self.board, "firmware": self.firmware,
            "boot_source": self.boot_source, "controller_source": self.controller_source,
            "running_crc": self.running_crc, "selected_bank": self.selected_bank,
            "boot_sequence": self.boot_sequence,
            "banks": {BANK_LETTER[b]: {"erased": s.erased, "valid": s.valid, "crc32": s.crc32,
                                       "problem": s.problem} for b, s in self.banks.items()},
            "interrupted": list(self.interrupted),
        }


@dataclass
class FlashResult:
    """What :func:`flash` or :func:`rollback` did.

    Attributes
    ----------
    bank : int
        The bank the board boots afterwards (1 A, 2 B); 0 after a RAM-only trial.
    crc32 : int
        CRC-32 of the image the board runs afterwards.
    verified : bool
        Board and host checksums agreed after the bank switch and the reset (RAM only: the
        working page was verified and loaded).
    found : BoardState
        The state read before anything was done.
    final : BoardState or None
        The state read at the end (None after a RAM-only trial).
    steps : list of str
        The steps done, in order.
    resumed : str or None
        What an interrupted earlier attempt let this one skip.
    reverted : bool
        The health check failed and the board went back to the old bank.
    seeks : list of SeekVerdict
        The RAM trial's and the health check's seek tests.
    recoveries : list of str
        Each fault this flash resumed after (``"<step>: <error>"``), in order: the board's
        state was read again and the rest re-planned from it (:class:`ResumePolicy`).
    """

    bank: int
    crc32: int
    verified: bool
    found: BoardState
    final: BoardState | None = None
    steps: list[str] = field(default_factory=list)
    resumed: str | None = None
    reverted: bool = False
    seeks: list[SeekVerdict] = field(default_factory=list)
    recoveries: list[str] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        """The ``flash`` section of summary.json (docs/summary.md)."""
        return {"bank": int(self.bank), "crc32": int(self.crc32), "verified": bool(self.verified)}


# ------------------------------------------------------------------------------------------
# reading the board


def _read_bank(master: Any, bank: int, ident: BoardIdentity) -> BankState:
    fmt = ident.format
    seg = master.memory_map.segment(_SEGMENT[bank])
    size = image.image_size(fmt)
    data = master.verified_upload(seg.address, size)
    if data == b"\xff" * size:
        return BankState(bank, True, False, None, None)
    try:
        img = image.unpack(data, fmt, fmt.loop_rate_hz)
    except image.ImageError as exc:
        return BankState(bank, False, False, None, str(exc))
    return BankState(bank, False, True, img.crc32, None)


def read_state(master: Any, ident: BoardIdentity | None = None) -> BoardState:
    """Read the board's flash state (banks, boot record, what runs) without changing it.

    Parameters
    ----------
    master : protocol.Master
        Connected, with the board's memory map.
    ident : boardspec.BoardIdentity, optional
        The board's identification, as the connection read it (``BoardClient.identify()``;
        read here if not given).

    Raises
    ------
    protocol.XcpError
        If the board does not answer.
    """
    ident = ident or read_identity(master.read)
    boot = master.memory_map.segment("BOOT")
    record = master.verified_upload(boot.address, BOOT_RECORD_SIZE)
    parsed = parse_boot_record(record)
    banks = {b: _read_bank(master, b, ident) for b in (BANK_A, BANK_B)}
    boot_source = int(master.read("boot_source"))
    selected = parsed[0] if parsed else None
    findings = []
    if any(not s.erased and not s.valid for s in banks.values()):
        findings.append("torn-bank")
    if parsed is None and any(s.valid for s in banks.values()):
        findings.append("no-boot-record")
    if selected is not None and not banks[selected].valid:
        findings.append("fell-back")
    elif selected is not None and selected != boot_source:
        findings.append("pending-reset")
    return BoardState(
        board=ident.board, firmware=ident.firmware,
        boot_source=boot_source, controller_source=int(master.read("controller_source")),
        running_crc=int(master.read("controller_crc")), selected_bank=selected,
        boot_sequence=parsed[1] if parsed else None, banks=banks,
        interrupted=tuple(findings))


# ------------------------------------------------------------------------------------------
# the plan: what is on the board + what is asked -> the steps (pure, no I/O)


@dataclass(frozen=True)
class FlashStep:
    """One step of a :class:`FlashPlan`.

    Attributes
    ----------
    action : str
        ``note`` (say what the plan resumes, rolls back or reverts, and why), ``ram-trial``
        (download to the working page and select it), ``ram-seek`` (the seek
        test on it; failing restores the page), ``ram-check`` (the board runs the trial
        image), ``unlock`` (PGM seed/key, PROGRAM_START), ``program`` (make ``bank`` hold
        the image: erase, program and verify it; with ``erase`` False verify first and
        program only after a fault), ``erase`` (erase a torn ``bank``), ``commit`` (the boot
        record selecting ``bank`` with ``sequence``), ``reset`` (PROGRAM_RESET, connect
        again), ``reverify`` (``bank`` boots and runs ``crc32``), ``health`` (the seek test on
        the booted controller; failing reverts to ``bank`` when it is set).
    bank : int or None
    sequence : int or None
    crc32 : int or None
    erase : bool
        ``program`` only: erase and program from the start. False for a bank that already
        holds the image (verify first).
    may_erase : bool
        ``program`` only: after a fault the bank may be erased and programmed again. False
        for the active bank, which is never erased.
    """

    action: str
    bank: int | None = None
    sequence: int | None = None
    crc32: int | None = None
    erase: bool = True
    may_erase: bool = True


@dataclass(frozen=True)
class FlashPlan:
    """What :func:`flash` or :func:`rollback` will do to the board, decided before anything
    is sent.

    Attributes
    ----------
    steps : tuple of FlashStep
        In order.
    bank : int
        The bank the board boots when the plan completes; 0 for a RAM-only trial.
    crc32 : int
        CRC-32 of the image it runs then.
    resumed : str or None
        What an interrupted earlier attempt (or an earlier flash of the same image) lets the
        plan skip: ``already-flashed``, ``booted-uncommitted``, ``programmed``,
        ``pending-reset``; ``rollback`` for a rollback.
    note : str
        One line saying why, for the event log (empty for a plain flash).
    done : str
        The last event's message.
    """

    steps: tuple[FlashStep, ...]
    bank: int
    crc32: int
    resumed: str | None = None
    note: str = ""
    done: str = ""


def _other(bank: int) -> int:
    return BANK_B if bank == BANK_A else BANK_A


def _next_sequence(found: BoardState, previous: FlashPlan | None) -> int:
    """The boot record's next sequence number: one past the record's, and never below what
    an earlier plan of the same call committed (a torn or erased record reads as none)."""
    earlier = [s.sequence for s in (previous.steps if previous else ())
               if s.action == "commit" and s.sequence is not None]
    return max([(found.boot_sequence or 0) + 1, *earlier])


def _revert_bank(previous: FlashPlan | None) -> int | None:
    """The bank an earlier plan's health check would revert to."""
    for s in previous.steps if previous else ():
        if s.action == "health":
            return s.bank
    return None


def plan_flash(found: BoardState, crc32: int, *, ram_only: bool = False,
               trial_passed: bool = False, previous: FlashPlan | None = None) -> FlashPlan:
    """The steps that put the image with ``crc32`` on a board in state ``found``.

    Always a RAM trial first (unless the board already boots and runs this very image, or the
    trial passed already in this call), then only the inactive bank is programmed and
    verified, the boot record (the commit marker) written last, the board reset and
    re-verified, and the health check run with the old bank to revert to. A bank that already
    holds the image (an interrupted attempt) is not programmed again; a torn or CRC-failing
    bank is erased and programmed anew.

    The same function resumes a flash after a fault: the executor reads the board's state
    again and asks for the plan from there (``trial_passed``, ``previous``), so an attempt
    cut anywhere continues from what the flash really holds, never from what the bench
    believed it had done.

    Parameters
    ----------
    found : BoardState
        :func:`read_state` before anything was done (or after the fault).
    crc32 : int
        The image's CRC-32 (its own CRC field).
    ram_only : bool
        Stop after the RAM trial.
    trial_passed : bool
        The RAM trial and its seek test passed already in this call: not repeated.
    previous : FlashPlan, optional
        The plan a fault interrupted: its commit's sequence number is not reused, and its
        health check keeps the bank it would have reverted to.

    Returns
    -------
    FlashPlan
    """
    active = found.active_bank
    keep = _revert_bank(previous)
    if (not ram_only and active is not None and found.selected_bank == active
            and found.banks[active].crc32 == crc32 and found.running_crc == crc32):
        back = keep if keep is not None and keep != active and found.banks[keep].valid \
            else None
        return FlashPlan(
            (FlashStep("note"), FlashStep("reverify", active, crc32=crc32),
             FlashStep("health", back)),
            active, crc32,
            "already-flashed", f"bank {BANK_LETTER[active]} already holds and runs this image: "
            "nothing to program",
            f"bank {BANK_LETTER[active]} runs this image and is healthy (CRC 0x{crc32:08X})")
    trial = () if trial_passed else (
        FlashStep("ram-trial", crc32=crc32), FlashStep("ram-seek"),
        FlashStep("ram-check", crc32=crc32))
    if ram_only:
        return FlashPlan(trial, 0, crc32, done="RAM trial passed; flash untouched (the trial "
                         "image runs until the next reset)")
    target, resumed = found.inactive_bank, None
    sel = found.selected_bank
    if active is not None and found.banks[active].crc32 == crc32 and found.running_crc == crc32:
        target, resumed = active, "booted-uncommitted"   # booted by fall-back, record missing
    elif (sel is not None and sel != active and found.banks[sel].valid
          and found.banks[sel].crc32 == crc32):
        target, resumed = sel, "pending-reset"           # committed, not yet rebooted
    elif found.banks[target].valid and found.banks[target].crc32 == crc32:
        resumed = "programmed"
    old_bank = next((b for b in (keep, active, BANK_A, BANK_B)
                     if b is not None and b != target and found.banks[b].valid), None)
    steps = [*trial, *([FlashStep("note", target)] if resumed else []),
             FlashStep("unlock")]                      # PROGRAM_RESET needs PGM unlocked too
    if resumed != "pending-reset":
        holds = resumed is not None
        steps += [FlashStep("program", target, crc32=crc32, erase=not holds,
                            may_erase=target != active),
                  FlashStep("commit", target, sequence=_next_sequence(found, previous))]
    steps += [FlashStep("reset"), FlashStep("reverify", target, crc32=crc32),
              FlashStep("health", old_bank)]
    nxt = "reset" if resumed == "pending-reset" else "commit" if resumed else "program"
    note = (f"{'the board' if previous else 'an interrupted attempt'} left bank "
            f"{BANK_LETTER[target]} holding this image ({resumed}): next step {nxt}"
            ) if resumed else ""
    return FlashPlan(tuple(steps), target, crc32, resumed, note,
                     f"bank {BANK_LETTER[target]} committed and healthy (CRC 0x{crc32:08X})")


def _boot_steps(found: BoardState, bank: int, crc: int,
                previous: FlashPlan | None) -> tuple[FlashStep, ...]:
    """Make the board boot the valid ``bank``: commit it (unless the record selects it
    already), reset (unless it booted it already), re-verify."""
    steps: list[FlashStep] = []
    if not (found.selected_bank == bank and found.boot_source == bank):
        steps.append(FlashStep("unlock"))
        if found.selected_bank != bank:
            steps.append(FlashStep("commit", bank, sequence=_next_sequence(found, previous)))
        steps.append(FlashStep("reset"))
    return (*steps, FlashStep("reverify", bank, crc32=crc))


def plan_revert(final: BoardState, old_bank: int | None,
                previous: FlashPlan | None = None) -> FlashPlan | None:
    """After a failed health check: the steps back to ``old_bank`` (the boot record switched
    back, the board reset and re-verified), or None when there is no valid bank to go to.

    Parameters
    ----------
    final : BoardState
        The state read after the reset into the new image (or after a fault in the revert).
    old_bank : int or None
        The bank the flash plan would revert to (:class:`FlashStep` ``health``'s bank).
    previous : FlashPlan, optional
        The revert plan a fault interrupted (its sequence number is not reused).
    """
    if old_bank is None or not final.banks[old_bank].valid:
        return None
    crc = final.banks[old_bank].crc32 or 0
    return FlashPlan((FlashStep("note"), *_boot_steps(final, old_bank, crc, previous)),
                     old_bank, crc, "revert",
                     f"health check failed: switching back to bank {BANK_LETTER[old_bank]}")


def plan_rollback(found: BoardState, target: int | None = None,
                  previous: FlashPlan | None = None) -> FlashPlan:
    """The steps that undo the last change to the board's flash.

    With an interrupted attempt (torn bank, missing boot record, pending reset, fall-back) the
    board keeps the controller it runs: torn banks other than it are erased and the boot
    record rewritten to select the bank it booted. Otherwise the boot record is switched to the
    other bank, which must hold a valid image.

    Parameters
    ----------
    found : BoardState
        :func:`read_state` before anything was done (or after a fault).
    target : int, optional
        Resuming a rollback a fault interrupted: the bank it goes to (chosen from the state
        found first, not from what the half-done rollback left).
    previous : FlashPlan, optional
        The interrupted rollback plan (its sequence number is not reused).

    Raises
    ------
    UsageError
        Nothing to roll back to (the other bank is not valid, or the board runs its factory
        controller with no valid bank).
    """
    if target is not None:
        if not found.banks[target].valid:
            raise UsageError(f"rollback: {found.banks[target].describe()}: nothing to roll "
                             "back to")
        why = f"resuming the rollback to bank {BANK_LETTER[target]}"
    elif found.interrupted and found.active_bank is not None:
        target = found.active_bank
        why = (f"undoing the interrupted attempt ({', '.join(found.interrupted)}): keeping "
               f"bank {BANK_LETTER[target]}")
    else:
        if found.active_bank is None:
            raise UsageError("rollback: the board runs its factory controller; no bank to "
                             "roll back from")
        target = found.inactive_bank
        if not found.banks[target].valid:
            raise UsageError(f"rollback: {found.banks[target].describe()}: nothing to roll "
                             "back to")
        why = f"switching back to bank {BANK_LETTER[target]}"
    crc = found.banks[target].crc32 or 0
    torn = [FlashStep("erase", b) for b, st in found.banks.items()
            if b != target and not st.erased and not st.valid]
    boot = list(_boot_steps(found, target, crc, previous))
    if torn:
        if boot[0].action != "unlock":
            boot.insert(0, FlashStep("unlock"))
        boot[1:1] = torn
    steps = (FlashStep("note", target), *boot)
    return FlashPlan(steps, target, crc, "rollback", why,
                     f"board boots bank {BANK_LETTER[target]} (CRC 0x{crc:08X})")


# ------------------------------------------------------------------------------------------
# the resume policy: what a fault in a step leads to (pure, no I/O)


@dataclass(frozen=True)
class Resume:
    """The :class:`ResumePolicy`'s decision about a fault.

    Attributes
    ----------
    resume : bool
        Resume (connect again, read the board's state, re-plan from it) or give up (raise).
    wait_s : float
        Wait this long first, s (a board that locks its seed out after a rejected key).
    why : str
        One line for the event log.
    key_rejected : bool
        The fault was the board rejecting the key (counted against
        :attr:`ResumePolicy.key_rejections`).
    """

    resume: bool
    wait_s: float = 0.0
    why: str = ""
    key_rejected: bool = False


#: refusals no resume can change: the plan asked for something the board will never do
_PERMANENT = frozenset({
    ErrorCode.ERR_ACCESS_DENIED, ErrorCode.ERR_WRITE_PROTECTED, ErrorCode.ERR_CMD_UNKNOWN,
    ErrorCode.ERR_PAGE_NOT_VALID, ErrorCode.ERR_SEGMENT_NOT_VALID,
    ErrorCode.ERR_MODE_NOT_VALID})


@dataclass(frozen=True)
class ResumePolicy:
    """What the flash procedure does after a fault in one of its steps (pure: no I/O, no
    clock). Every resume is the same action: connect again, read the board's state
    (:func:`read_state`) and carry out the plan the planners make of it, so the procedure
    continues from what the flash really holds.

    =====================================  =================================================
    fault                                  decision
    =====================================  =================================================
    ``resumes`` resumes made already       give up
    the link is lost (SYNCH unanswered,    give up: the board is gone (a power cut, a cable);
    or the port itself fails)              a second flash resumes from what it left
    a refusal no resume changes (access    give up
    denied: the active bank; write
    protected; unknown command; bad page,
    segment or mode)
    the key rejected (ERR_ACCESS_LOCKED    resume after ``lockout_wait_s``, at most
    answering UNLOCK: a damaged key)       ``key_rejections`` times, then give up
    seeds refused for a while              resume after ``lockout_wait_s``
    (ERR_RESOURCE_TEMPORARY_NOT_
    ACCESSIBLE)
    anything else: a timeout, a damaged    resume
    or out-of-sequence answer, a
    checksum mismatch, the board not
    booting or running what the step
    expected, a failed reconnect
    =====================================  =================================================

    Parameters
    ----------
    resumes : int
        Resumes per call (of :func:`flash` or :func:`rollback`).
    key_rejections : int
        Rejected keys resumed after (a second rejection means a wrong key function).
    lockout_wait_s : float
        Wait before resuming after a rejected key or refused seeds, s (the emulated board
        locks seeds out for 0.5 s after the first wrong key).
    """

    resumes: int = 8
    key_rejections: int = 1
    lockout_wait_s: float = 0.6

    def decide(self, step: str, error: BaseException | None, resumes: int,
               key_rejections: int = 0) -> Resume:
        """Whether to resume after ``error`` in ``step``.

        Parameters
        ----------
        step : str
            The step that failed (``state``, ``ram-trial``, ..., ``reconnect``).
        error : BaseException or None
            The link's error behind it (:attr:`FlashError.error`); None when the board
            answered but not as the step expected.
        resumes : int
            Resumes made so far in this call.
        key_rejections : int
            Rejected keys resumed after so far.

        Returns
        -------
        Resume
        """
        if resumes >= self.resumes:
            return Resume(False, why=f"{resumes} resumes made already")
        if isinstance(error, XcpLinkLostError | XcpTransportError):
            return Resume(False, why="the board stopped answering, or its line went away")
        if isinstance(error, XcpResponseError):
            if error.code in _PERMANENT:
                return Resume(False, why="the board refuses it")
            if error.code == ErrorCode.ERR_ACCESS_LOCKED and error.command == Command.UNLOCK:
                if key_rejections >= self.key_rejections:
                    return Resume(False, why="the board rejected the key again (wrong key "
                                             "function?)")
                return Resume(True, self.lockout_wait_s, "the board rejected a (damaged?) "
                              "key", key_rejected=True)
            if error.code == ErrorCode.ERR_RESOURCE_TEMPORARY_NOT_ACCESSIBLE:
                return Resume(True, self.lockout_wait_s, "the board refuses seeds for now")
        return Resume(True, why=f"resuming after a fault in {step}")


# ------------------------------------------------------------------------------------------
# the executor: runs a plan's steps over the master


class _Run:
    """Events, step bookkeeping and error translation shared by flash and rollback."""

    def __init__(self, master: Any, on_event: EventHook | None,
                 reconnect: Callable[[], None] | None) -> None:
        self.master = master
        self.on_event = on_event
        self.steps: list[str] = []
        self._reconnect = reconnect

    def event(self, kind: str, message: str, **data: Any) -> None:
        log.info("flash %s: %s", kind, message)
        if self.on_event is not None:
            self.on_event(f"flash.{kind}", message, data)

    @contextmanager
    def step(self, name: str) -> Iterator[None]:
        try:
            yield
        except FlashError:
            raise
        except (XcpError, LinkError) as exc:   # LinkError: e.g. a seek test's capture
            self.event("error", f"{name} failed: {exc}", step=name)
            raise FlashError(name, str(exc), exc) from exc
        self.steps.append(name)

    def reconnect(self, attempts: int = 50, pause_s: float = 0.05) -> None:
        """Connect again after PROGRAM_RESET (the board takes a moment to boot)."""
        if self._reconnect is not None:
            self._reconnect()
            return
        last: Exception | None = None
        for _ in range(attempts):
            try:
                self.master.connect()
                return
            except XcpError as exc:
                last = exc
                time.sleep(pause_s)
        raise FlashError("reconnect", f"the board does not answer CONNECT: {last}", last)

    # -- PGM building blocks --------------------------------------------------------------
    def start_programming(self) -> None:
        with self.step("unlock"):
            self.master.unlock(Resource.PGM)
            self.master.program_start()
        self.event("unlock", "PGM unlocked by seed and key, programming started")

    def write_boot_record(self, bank: int, sequence: int) -> None:
        seg = self.master.memory_map.segment("BOOT")
        record = boot_record(bank, sequence)
        with self.step("commit"):
            self.master.program_clear(seg.address, seg.size)
            self.master.program(seg.address, record)
            back = self.master.verified_upload(seg.address, len(record))
        if parse_boot_record(back) != (bank, sequence & 0xFFFFFFFF):
            raise FlashError("commit", f"the boot record reads back as {back.hex()}")
        self.event("commit", f"boot record selects bank {BANK_LETTER[bank]} "
                             f"(sequence {sequence})", bank=bank, sequence=sequence)

    def reset(self) -> None:
        with self.step("reset"):
            self.master.program_reset()
            self.reconnect()
        self.event("reset", "PROGRAM_RESET: the board rebooted and answered CONNECT")


def _expect_running(run: _Run, bank: int, crc32: int, ident: BoardIdentity) -> BoardState:
    with run.step("reverify"):
        state = read_state(run.master, ident)
    problems = []
    if state.boot_source != bank:
        problems.append(f"booted {_SOURCE_NAME.get(state.boot_source, state.boot_source)}, "
                        f"not bank {BANK_LETTER[bank]}")
    if state.running_crc != crc32:
        problems.append(f"runs CRC 0x{state.running_crc:08X}, not 0x{crc32:08X}")
    if state.selected_bank != bank:
        problems.append("the boot record does not select it")
    if problems:
        run.event("reverify", "; ".join(problems), state=state.as_dict())
        raise FlashError("reverify", "; ".join(problems))
    run.event("reverify", f"bank {BANK_LETTER[bank]} boots and runs CRC 0x{crc32:08X}",
              state=state.as_dict())
    return state


def _seek(run: _Run, seek_test: SeekTest, step: str) -> SeekVerdict:
    with run.step(step):
        verdict = seek_test(run.master)
    if not isinstance(verdict, SeekVerdict):
        raise TypeError(f"seek_test returned {type(verdict).__name__}, not a SeekVerdict")
    run.event(step, f"seek test {'passed' if verdict.passed else 'FAILED'}"
                    f"{': ' + verdict.message if verdict.message else ''}",
              passed=verdict.passed, **dict(verdict.data))
    return verdict


class _Executor:
    """Carries a :class:`FlashPlan` out over the master; the decisions are the plan's and the
    :class:`ResumePolicy`'s."""

    def __init__(self, run: _Run, result: FlashResult, ident: BoardIdentity,
                 data: bytes = b"", seek_test: SeekTest | None = None,
                 policy: ResumePolicy | None = None) -> None:
        self.run = run
        self.result = result
        self.ident = ident
        self.data = data
        self.seek_test = seek_test
        self.policy = policy or ResumePolicy()
        self.trial_passed = False
        self.resumes = 0
        self.key_rejections = 0
        self._plan = FlashPlan((), 0, 0)       # the plan being carried out

    def execute(self, plan: FlashPlan) -> None:
        """Run every step of ``plan`` in order, then report it done."""
        outer, self._plan = self._plan, plan
        for step in plan.steps:
            getattr(self, "_" + step.action.replace("-", "_"))(step)
        self._plan = outer
        if plan.resumed != "revert":
            self.run.event("done", plan.done, bank=plan.bank, crc32=plan.crc32)

    def carry_out(self, plan: FlashPlan,
                  replan: Callable[[BoardState, FlashPlan], FlashPlan]) -> None:
        """Execute ``plan``; after a fault, resume as the policy says: connect again, read the
        board's state and execute ``replan(state, interrupted plan)``, until a plan completes
        or the policy gives up (the fault's error is raised then)."""
        resume = False
        while True:
            try:
                if resume:
                    plan = replan(self.resume_state(), plan)
                self.execute(plan)
                return
            except LinkError as exc:               # FlashError, or a failed reconnect
                self.recover(exc)
                resume = True

    def recover(self, exc: LinkError) -> None:
        """Ask the policy about ``exc``: raise it (give up) or get ready to resume."""
        step = getattr(exc, "step", "reconnect")
        cause = getattr(exc, "error", exc)
        decision = self.policy.decide(step, cause, self.resumes, self.key_rejections)
        if not decision.resume:
            self.run.event("give-up", f"{exc} ({decision.why})", step=step)
            raise exc
        self.resumes += 1
        self.key_rejections += decision.key_rejected
        self.result.recoveries.append(str(exc))
        self.run.event("retry", f"{exc}: {decision.why} ({self.resumes} of "
                                f"{self.policy.resumes})", step=step, attempt=self.resumes)
        if decision.wait_s > 0:
            time.sleep(decision.wait_s)

    def resume_state(self) -> BoardState:
        """Connect again and read what the board holds now."""
        self.run.reconnect()
        with self.run.step("state"):
            state = read_state(self.run.master, self.ident)
        self.run.event("state", state.describe(), state=state.as_dict())
        return state

    def _note(self, step: FlashStep) -> None:
        plan = self._plan
        kind = plan.resumed if plan.resumed in ("rollback", "revert") else "resume"
        data = {} if step.bank is None else {"bank": step.bank}
        if kind == "resume" and step.bank is not None:
            data["resumed"] = plan.resumed
        self.run.event(kind, plan.note, **data)

    def _ram_trial(self, step: FlashStep) -> None:
        master = self.run.master
        cal = master.memory_map.segment("CAL")
        with self.run.step("ram-trial"):
            master.set_cal_page(CalPageMode.ECU | CalPageMode.XCP, cal.cal_segment or 0, 0)
            master.verified_download(cal.address, self.data)
        self.run.event("ram-trial", f"image downloaded to the working page "
                       f"(0x{cal.address:08X}) and verified", address=cal.address,
                       size=len(self.data))

    def _ram_seek(self, step: FlashStep) -> None:
        assert self.seek_test is not None
        verdict = _seek(self.run, self.seek_test, "ram-seek")
        self.result.seeks.append(verdict)
        if verdict.passed:
            return
        with self.run.step("ram-restore"):
            seg = self.run.master.memory_map.segment("CAL").cal_segment or 0
            self.run.master.copy_cal_page(seg, 1, seg, 0)
        self.run.event("ram-restore", "working page restored from the flash reference")
        raise CheckFailed(f"RAM trial: seek test failed ({verdict.message}); flash untouched")

    def _ram_check(self, step: FlashStep) -> None:
        with self.run.step("ram-check"):
            loaded_crc = int(self.run.master.read("controller_crc"))
            source = int(self.run.master.read("controller_source"))
        if loaded_crc != step.crc32 or source != 0:
            raise FlashError("ram-check", f"the board ran CRC 0x{loaded_crc:08X} from "
                             f"{_SOURCE_NAME.get(source, source)}, not the trial image")
        self.trial_passed = True
        if self._plan.bank == 0:                   # a RAM-only trial ends verified here
            self.result.verified = True

    def _unlock(self, step: FlashStep) -> None:
        self.run.start_programming()

    def _program(self, step: FlashStep) -> None:
        assert step.bank is not None
        if step.erase:
            _program_bank(self.run, step.bank, self.data)
        _verify_bank(self.run, step.bank, self.data)

    def _erase(self, step: FlashStep) -> None:
        assert step.bank is not None
        seg = self.run.master.memory_map.segment(_SEGMENT[step.bank])
        with self.run.step("erase"):
            self.run.master.program_clear(seg.address, seg.size)
        self.run.event("erase", f"torn bank {BANK_LETTER[step.bank]} erased", bank=step.bank)

    def _commit(self, step: FlashStep) -> None:
        assert step.bank is not None and step.sequence is not None
        self.run.write_boot_record(step.bank, step.sequence)

    def _reset(self, step: FlashStep) -> None:
        self.run.reset()

    def _reverify(self, step: FlashStep) -> None:
        assert step.bank is not None and step.crc32 is not None
        self.result.final = _expect_running(self.run, step.bank, step.crc32, self.ident)
        self.result.bank, self.result.crc32, self.result.verified = step.bank, step.crc32, True

    def _health(self, step: FlashStep) -> None:
        assert self.seek_test is not None and self.result.final is not None
        verdict = _seek(self.run, self.seek_test, "health")
        self.result.seeks.append(verdict)
        if verdict.passed:
            return
        if self.result.resumed == "already-flashed":
            raise CheckFailed(f"health check failed on the flashed image: {verdict.message}")
        raise _HealthFailed(verdict, step.bank)


def _begin(master: Any, on_event: EventHook | None, reconnect: Callable[[], None] | None,
           policy: ResumePolicy, ident: BoardIdentity | None = None
           ) -> tuple[_Run, BoardIdentity, BoardState, int]:
    """Read the board's identification (unless the connection did) and state, resuming after
    faults as ``policy`` says; returns the run, the identification, the state and the
    resumes it took."""
    run = _Run(master, on_event, reconnect)
    resumes = 0
    while True:
        try:
            if resumes:
                run.reconnect()
            with run.step("state"):
                ident = ident or read_identity(master.read)
                found = read_state(master, ident)
            break
        except LinkError as exc:
            decision = policy.decide(getattr(exc, "step", "reconnect"),
                                     getattr(exc, "error", exc), resumes)
            if not decision.resume:
                raise
            resumes += 1
            run.event("retry", f"{exc}: {decision.why}", step="state", attempt=resumes)
    run.event("state", found.describe(), state=found.as_dict())
    return run, ident, found, resumes


def flash(master: Any, data: bytes, seek_test: SeekTest, *, ram_only: bool = False,
          plant: Any = None, seek: Any = None, on_event: EventHook | None = None,
          reconnect: Callable[[], None] | None = None,
          ident: BoardIdentity | None = None,
          policy: ResumePolicy | None = None) -> FlashResult:
    """Trial ``data`` on the RAM page and, if the seek test passes, commit it to flash.

    Reads the board's state, checks the image (interlocks), plans the steps
    (:func:`plan_flash`) and carries them out. After a link fault in any step the procedure
    resumes as ``policy`` says: it connects again, reads the board's state and carries out
    the plan :func:`plan_flash` makes of it (without repeating a RAM trial that passed), so a
    lost GET_SEED, a broken PROGRAM block or a commit cut short continue from what the flash
    really holds. Every guarantee holds through a resume: only the inactive bank is
    erased, the boot record is written last, and a power cut anywhere leaves a bootable
    board.

    Parameters
    ----------
    master : protocol.Master
        Connected to the board, with its memory map.
    data : bytes
        The coefficient image (:func:`protocol.image.pack`).
    seek_test : callable
        ``seek_test(master) -> SeekVerdict`` on the controller the board runs now; run on the
        RAM trial and as the health check after the reset.
    ram_only : bool
        Stop after the RAM trial (the image stays on the working page until the next reset).
    plant : design.plant.Plant, optional
        The designer's plant, scaled by K_c: enables the stability and current interlocks
        (without it only the image and format checks run, and the event says so).
    seek : bench.interlocks.SeekSpec, optional
        The seek the current interlock simulates (default: the board's defaults).
    on_event : callable, optional
        ``on_event(kind, message, data)`` for every step.
    reconnect : callable, optional
        Connect again after the reset (default: ``master.connect()``, retried for ~2.5 s).
    ident : boardspec.BoardIdentity, optional
        The board's identification as the connection read it (read here if not given).
    policy : ResumePolicy, optional
        When to resume after a fault (default: :class:`ResumePolicy` ()).

    Returns
    -------
    FlashResult

    Raises
    ------
    InterlockError
        The image was refused before anything was sent (exit 1).
    CheckFailed
        The RAM trial's seek test failed (flash untouched), or the health check failed (the
        board was reverted to the old bank).
    FlashError
        The board failed or refused a step and the policy gave up (exit 3); the message names
        the step.
    """
    from bench.interlocks import run_interlocks

    data = bytes(data)
    policy = policy or ResumePolicy()
    run, ident, found, resumes = _begin(master, on_event, reconnect, policy, ident)
    fmt = ident.format
    checks = ("image", "stability", "current") if plant is not None else ("image",)
    _, report = run_interlocks(data, fmt, plant, seek, checks)
    crc = image.unpack(data).crc32
    run.steps.append("check")
    run.event("check", f"image CRC 0x{crc:08X} passes the interlocks ({', '.join(checks)})"
              + ("" if plant is not None else "; no plant given: stability and current "
                 "interlocks not run"), crc32=crc, checks=list(checks), **report.as_dict())
    plan = plan_flash(found, crc, ram_only=ram_only)
    result = FlashResult(bank=0, crc32=crc, verified=False, found=found, steps=run.steps,
                         resumed=plan.resumed)
    ex = _Executor(run, result, ident, data, seek_test, policy)
    ex.resumes = resumes
    try:
        ex.carry_out(plan, lambda state, prev: plan_flash(
            state, crc, ram_only=ram_only, trial_passed=ex.trial_passed, previous=prev))
    except _HealthFailed as failed:
        _revert(ex, failed)
    return result


def _revert(ex: _Executor, failed: _HealthFailed) -> None:
    """After a failed health check: back to the old bank (resuming after faults), then raise
    CheckFailed saying so."""
    message = failed.verdict.message
    result = ex.result
    assert result.final is not None
    back = plan_revert(result.final, failed.bank)
    if back is None:
        raise CheckFailed(f"health check failed ({message}) and there is no earlier bank to "
                          f"revert to: the board runs the new image from bank "
                          f"{BANK_LETTER[result.bank]}")

    def replan(state: BoardState, prev: FlashPlan) -> FlashPlan:
        again = plan_revert(state, failed.bank, prev)
        if again is None:
            raise CheckFailed(f"health check failed ({message}); bank "
                              f"{BANK_LETTER[prev.bank]} is no longer valid to revert to")
        return again

    ex.carry_out(back, replan)
    result.reverted = True
    raise CheckFailed(f"health check failed after the reset ({message}); reverted to bank "
                      f"{BANK_LETTER[back.bank]} (CRC 0x{back.crc32:08X})")


def _program_bank(run: _Run, bank: int, data: bytes) -> None:
    seg = run.master.memory_map.segment(_SEGMENT[bank])
    with run.step("program"):
        run.master.program_clear(seg.address, seg.size)
        run.master.program(seg.address, data, verify=False)
    run.event("program", f"bank {BANK_LETTER[bank]} erased and programmed ({len(data)} bytes)",
              bank=bank, address=seg.address, size=len(data))


def _verify_bank(run: _Run, bank: int, data: bytes) -> None:
    seg = run.master.memory_map.segment(_SEGMENT[bank])
    with run.step("verify"):
        kind, board = run.master.build_checksum(seg.address, len(data))
        back = run.master.upload(seg.address, len(data))   # verified: a faulty link must
        # not make a good bank read back "differently"
    try:
        host = checksum.compute(kind, data)
    except XcpArgumentError as exc:   # a user-defined type, or a word sum of a ragged block
        raise FlashError("verify", f"bank {BANK_LETTER[bank]}: {exc}") from None
    name = checksum.checksum_name(kind)
    if board != host:
        raise FlashError("verify", f"bank {BANK_LETTER[bank]}: board {name} 0x{board:08X}, "
                                   f"host 0x{host:08X}")
    if back != data or image.validate(back) is not None:
        raise FlashError("verify", f"bank {BANK_LETTER[bank]} reads back differently")
    run.event("verify", f"bank {BANK_LETTER[bank]}: board BUILD_CHECKSUM = host {name} = "
                        f"0x{host:08X}", bank=bank, crc32=zlib.crc32(data))


def rollback(master: Any, *, on_event: EventHook | None = None,
             reconnect: Callable[[], None] | None = None,
             ident: BoardIdentity | None = None,
             policy: ResumePolicy | None = None) -> FlashResult:
    """Undo the last change to the board's flash (:func:`plan_rollback` says how), resuming
    after link faults as ``policy`` says (towards the bank chosen from the first state).

    Raises
    ------
    UsageError
        Nothing to roll back to (the other bank is not valid, or the board runs its factory
        controller with no valid bank).
    FlashError
        The board failed or refused a step and the policy gave up.
    """
    policy = policy or ResumePolicy()
    run, ident, found, resumes = _begin(master, on_event, reconnect, policy, ident)
    plan = plan_rollback(found)
    result = FlashResult(bank=plan.bank, crc32=plan.crc32, verified=False, found=found,
                         steps=run.steps, resumed=plan.resumed)
    ex = _Executor(run, result, ident, policy=policy)
    ex.resumes = resumes
    ex.carry_out(plan, lambda state, prev: plan_rollback(state, prev.bank, prev))
    return result

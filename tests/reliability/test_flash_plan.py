"""The flash procedure's decisions without a board: what the planner makes of a board's state.
Each plan must keep the guarantees of docs/flashing.md: the RAM trial first, only the
inactive bank programmed (the active one never erased), the commit marker the last write,
a reset and re-verification after it, a health check with the old bank to revert to."""

from __future__ import annotations

import pytest

from bench.errors import UsageError
from bench.flashing import (
    BANK_A,
    BANK_B,
    BankState,
    BoardState,
    FlashPlan,
    ResumePolicy,
    plan_flash,
    plan_revert,
    plan_rollback,
)
from protocol.constants import Command, ErrorCode
from protocol.errors import (
    XcpLinkLostError,
    XcpPacketError,
    XcpResponseError,
    XcpTimeoutError,
    XcpTransportError,
    XcpVerifyError,
)

FACTORY, RAM = 3, 0
NEW, OLD, OTHER = 0x11111111, 0x22222222, 0x33333333


def bank(number: int, crc: int | None = None, *, erased: bool = False,
         problem: str | None = None) -> BankState:
    if erased:
        return BankState(number, True, False, None, None)
    if problem is not None:
        return BankState(number, False, False, None, problem)
    return BankState(number, False, True, crc, None)


def board(a: BankState, b: BankState, *, booted: int, running: int, selected: int | None,
          sequence: int | None = None, interrupted: tuple[str, ...] = ()) -> BoardState:
    return BoardState("FS-DVD-EMU", "fineseek-emu 1.0", booted, RAM, running, selected,
                      sequence, {BANK_A: a, BANK_B: b}, interrupted)


FRESH = board(bank(1, erased=True), bank(2, erased=True), booted=FACTORY, running=0x0F0F0F0F,
              selected=None)
ON_A = board(bank(1, OLD), bank(2, erased=True), booted=BANK_A, running=OLD, selected=BANK_A,
             sequence=1)
ON_A_B_OLDER = board(bank(1, OLD), bank(2, OTHER), booted=BANK_A, running=OLD,
                     selected=BANK_A, sequence=4)


def actions(plan: FlashPlan) -> list[str]:
    return [s.action for s in plan.steps]


def assert_guarantees(plan: FlashPlan, found: BoardState, trial_passed: bool = False) -> None:
    names = actions(plan)
    if "unlock" in names and plan.resumed != "rollback" and not trial_passed:
        assert names.index("ram-check") < names.index("unlock")        # RAM trial first
    if trial_passed:
        assert "ram-trial" not in names                                 # not repeated
    writes = [i for i, s in enumerate(plan.steps) if s.action in ("program", "erase", "commit")]
    if "commit" in names:
        assert plan.steps[writes[-1]].action == "commit"                # the marker is last
        assert names[names.index("commit") + 1:][:2] == ["reset", "reverify"]
    for s in plan.steps:
        if s.action in ("program", "erase") and s.bank == found.active_bank:
            assert not s.erase and not s.may_erase                      # active never erased
    if plan.bank:
        assert names[-2:] == ["reverify", "health"] or plan.resumed == "rollback"


def test_a_fresh_board_gets_bank_a_after_the_ram_trial():
    plan = plan_flash(FRESH, NEW)
    assert actions(plan) == ["ram-trial", "ram-seek", "ram-check", "unlock", "program",
                             "commit", "reset", "reverify", "health"]
    program, commit = plan.steps[4], plan.steps[5]
    assert (program.bank, program.erase, commit.bank, commit.sequence) == (BANK_A, True, 1, 1)
    assert plan.steps[-1].bank is None          # nothing to revert to on a factory board
    assert plan.bank == BANK_A and plan.resumed is None
    assert_guarantees(plan, FRESH)


def test_the_next_image_goes_to_the_inactive_bank_with_the_active_one_to_revert_to():
    plan = plan_flash(ON_A, NEW)
    program = plan.steps[actions(plan).index("program")]
    assert program.bank == BANK_B and program.erase
    assert plan.steps[actions(plan).index("commit")].sequence == 2
    assert plan.steps[-1].bank == BANK_A
    assert_guarantees(plan, ON_A)


def test_ram_only_stops_after_the_trial():
    plan = plan_flash(ON_A, NEW, ram_only=True)
    assert actions(plan) == ["ram-trial", "ram-seek", "ram-check"] and plan.bank == 0


def test_the_image_already_active_is_only_reverified_and_checked():
    plan = plan_flash(ON_A, OLD)
    assert actions(plan) == ["note", "reverify", "health"]
    assert plan.resumed == "already-flashed" and plan.bank == BANK_A
    assert "already holds and runs this image" in plan.note


@pytest.mark.parametrize("found, resumed, bank, program", [
    # B programmed, the boot record erased (cut in the commit): commit B, no reprogramming
    (board(bank(1, OLD), bank(2, NEW), booted=BANK_A, running=OLD, selected=None,
           interrupted=("no-boot-record",)), "programmed", BANK_B, "verify-first"),
    # B committed, the bench died before the reset: only reset
    (board(bank(1, OLD), bank(2, NEW), booted=BANK_A, running=OLD, selected=BANK_B,
           sequence=7, interrupted=("pending-reset",)), "pending-reset", BANK_B, None),
    # the board fell back onto the new image in A with no record: commit A, never erase it
    (board(bank(1, NEW), bank(2, OLD), booted=BANK_A, running=NEW, selected=None,
           interrupted=("no-boot-record",)), "booted-uncommitted", BANK_A, "verify-only"),
])
def test_an_interrupted_attempt_is_resumed_where_it_stopped(found, resumed, bank, program):
    plan = plan_flash(found, NEW)
    assert plan.resumed == resumed and plan.bank == bank
    assert f"({resumed}): next step" in plan.note
    steps = {s.action: s for s in plan.steps}
    if program is None:
        assert "program" not in steps and "commit" not in steps
        assert actions(plan)[-4:] == ["unlock", "reset", "reverify", "health"]
    else:
        assert not steps["program"].erase
        assert steps["program"].may_erase == (program == "verify-first")
    assert_guarantees(plan, found)


def test_a_torn_bank_is_erased_and_programmed_again_from_the_start():
    found = board(bank(1, OLD), bank(2, problem="CRC-32 mismatch: stored 0x1, computed 0x2"),
                  booted=BANK_A, running=OLD, selected=BANK_A, sequence=3,
                  interrupted=("torn-bank",))
    plan = plan_flash(found, NEW)
    program = plan.steps[actions(plan).index("program")]
    assert (program.bank, program.erase, plan.resumed) == (BANK_B, True, None)
    assert_guarantees(plan, found)


def test_a_selected_bank_whose_crc_fails_is_reprogrammed_not_the_one_that_booted():
    """The record selects B, B fails its CRC, the board fell back to A."""
    found = board(bank(1, OLD), bank(2, problem="CRC-32 mismatch"), booted=BANK_A,
                  running=OLD, selected=BANK_B, sequence=5, interrupted=("fell-back",))
    plan = plan_flash(found, NEW)
    program = plan.steps[actions(plan).index("program")]
    assert program.bank == BANK_B and program.erase and plan.steps[-1].bank == BANK_A
    assert_guarantees(plan, found)


def test_a_failed_health_check_reverts_to_the_old_bank_if_it_is_still_valid():
    final = board(bank(1, OLD), bank(2, NEW), booted=BANK_B, running=NEW, selected=BANK_B,
                  sequence=2)
    back = plan_revert(final, BANK_A)
    assert back is not None and back.bank == BANK_A and back.crc32 == OLD
    assert actions(back) == ["note", "unlock", "commit", "reset", "reverify"]
    assert back.steps[2].sequence == 3
    assert plan_revert(final, None) is None
    torn_a = board(bank(1, problem="torn"), bank(2, NEW), booted=BANK_B, running=NEW,
                   selected=BANK_B)
    assert plan_revert(torn_a, BANK_A) is None


def test_rollback_switches_to_the_other_valid_bank():
    plan = plan_rollback(ON_A_B_OLDER)
    assert actions(plan) == ["note", "unlock", "commit", "reset", "reverify"]
    assert (plan.bank, plan.crc32, plan.steps[2].sequence) == (BANK_B, OTHER, 5)
    assert plan.note == "switching back to bank B"


def test_rollback_of_an_interrupted_attempt_keeps_the_running_bank_and_erases_the_torn_one():
    found = board(bank(1, OLD), bank(2, problem="torn"), booted=BANK_A, running=OLD,
                  selected=None, interrupted=("torn-bank", "no-boot-record"))
    plan = plan_rollback(found)
    assert actions(plan) == ["note", "unlock", "erase", "commit", "reset", "reverify"]
    assert plan.steps[2].bank == BANK_B and plan.bank == BANK_A
    assert_guarantees(plan, found)


def test_rollback_refuses_when_there_is_nothing_to_go_back_to():
    with pytest.raises(UsageError, match="factory controller"):
        plan_rollback(FRESH)
    with pytest.raises(UsageError, match="bank B erased: nothing to roll back to"):
        plan_rollback(ON_A)


# -- resuming after a fault: the same planners, the state read again -------------------------
def test_a_resume_skips_the_ram_trial_that_passed_and_keeps_the_guarantees():
    first = plan_flash(ON_A, NEW)
    torn_b = board(bank(1, OLD), bank(2, problem="torn"), booted=BANK_A, running=NEW,
                   selected=BANK_A, sequence=1, interrupted=("torn-bank",))
    plan = plan_flash(torn_b, NEW, trial_passed=True, previous=first)
    assert actions(plan) == ["unlock", "program", "commit", "reset", "reverify", "health"]
    program = plan.steps[1]
    assert (program.bank, program.erase, program.may_erase) == (BANK_B, True, True)
    assert plan.steps[-1].bank == BANK_A
    assert_guarantees(plan, torn_b, trial_passed=True)


def test_a_commit_cut_short_reads_the_record_again_and_never_reuses_its_sequence():
    first = plan_flash(ON_A, NEW)                       # commits B with sequence 2
    # the record erased (cut between the erase and the program): commit again, sequence 2
    erased = board(bank(1, OLD), bank(2, NEW), booted=BANK_A, running=NEW, selected=None,
                   interrupted=("no-boot-record",))
    plan = plan_flash(erased, NEW, trial_passed=True, previous=first)
    steps = {s.action: s for s in plan.steps}
    assert plan.resumed == "programmed" and not steps["program"].erase
    assert steps["commit"].bank == BANK_B and steps["commit"].sequence == 2
    # the record written (only its answer lost): reset, no second commit
    written = board(bank(1, OLD), bank(2, NEW), booted=BANK_A, running=NEW, selected=BANK_B,
                    sequence=2, interrupted=("pending-reset",))
    plan = plan_flash(written, NEW, trial_passed=True, previous=first)
    assert actions(plan) == ["note", "unlock", "reset", "reverify", "health"]
    assert plan.steps[-1].bank == BANK_A
    # the old record still there (the erase never arrived): commit, sequence 2
    old_record = board(bank(1, OLD), bank(2, NEW), booted=BANK_A, running=NEW,
                       selected=BANK_A, sequence=1)
    plan = plan_flash(old_record, NEW, trial_passed=True, previous=first)
    assert plan.steps[actions(plan).index("commit")].sequence == 2


def test_a_factory_board_committed_but_not_reset_is_only_reset_into_that_bank():
    committed = board(bank(1, NEW), bank(2, erased=True), booted=FACTORY, running=NEW,
                      selected=BANK_A, sequence=1, interrupted=("pending-reset",))
    plan = plan_flash(committed, NEW, trial_passed=True, previous=plan_flash(FRESH, NEW))
    assert plan.resumed == "pending-reset" and plan.bank == BANK_A
    assert "program" not in actions(plan) and "commit" not in actions(plan)


def test_a_health_check_cut_by_a_fault_is_rerun_with_the_bank_to_revert_to():
    first = plan_flash(ON_A, NEW)
    booted_new = board(bank(1, OLD), bank(2, NEW), booted=BANK_B, running=NEW,
                       selected=BANK_B, sequence=2)
    plan = plan_flash(booted_new, NEW, trial_passed=True, previous=first)
    assert actions(plan) == ["note", "reverify", "health"] and plan.steps[-1].bank == BANK_A


def test_a_revert_or_rollback_cut_by_a_fault_goes_on_towards_the_same_bank():
    reverting = board(bank(1, OLD), bank(2, NEW), booted=BANK_B, running=NEW,
                      selected=BANK_A, sequence=3, interrupted=("pending-reset",))
    back = plan_revert(reverting, BANK_A)
    assert back is not None and actions(back) == ["note", "unlock", "reset", "reverify"]
    done = board(bank(1, OLD), bank(2, NEW), booted=BANK_A, running=OLD, selected=BANK_A,
                 sequence=3)
    assert actions(plan_revert(done, BANK_A)) == ["note", "reverify"]
    # a rollback to B: the first state chose B; after the commit the board boots... still A
    plan = plan_rollback(board(bank(1, OLD), bank(2, OTHER), booted=BANK_A, running=OLD,
                               selected=BANK_B, sequence=5), target=BANK_B)
    assert plan.bank == BANK_B and actions(plan) == ["note", "unlock", "reset", "reverify"]


def refused(code: int, command: int = Command.PROGRAM) -> XcpResponseError:
    return XcpResponseError(f"refused 0x{code:02X}", code, command)


def test_the_resume_policy():
    policy = ResumePolicy(resumes=8, key_rejections=1, lockout_wait_s=0.6)
    for error in (XcpTimeoutError("t"), XcpPacketError("p"), XcpVerifyError("v"),
                  refused(ErrorCode.ERR_SEQUENCE), refused(ErrorCode.ERR_ACCESS_LOCKED),
                  None):
        decision = policy.decide("program", error, 0)
        assert decision.resume and decision.wait_s == 0
    assert not policy.decide("program", XcpTimeoutError("t"), 8).resume      # budget spent
    for gone in (XcpLinkLostError("SYNCH unanswered"), XcpTransportError("port gone")):
        assert not policy.decide("commit", gone, 0).resume
    for code in (ErrorCode.ERR_ACCESS_DENIED, ErrorCode.ERR_WRITE_PROTECTED,
                 ErrorCode.ERR_CMD_UNKNOWN):
        assert not policy.decide("program", refused(code), 0).resume
    rejected = refused(ErrorCode.ERR_ACCESS_LOCKED, Command.UNLOCK)
    first = policy.decide("unlock", rejected, 0, key_rejections=0)
    assert first.resume and first.key_rejected and first.wait_s == 0.6
    assert not policy.decide("unlock", rejected, 1, key_rejections=1).resume
    locked_out = refused(ErrorCode.ERR_RESOURCE_TEMPORARY_NOT_ACCESSIBLE, Command.GET_SEED)
    assert policy.decide("unlock", locked_out, 1).wait_s == 0.6

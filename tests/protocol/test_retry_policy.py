"""The master's retry decisions as the pure function they are: no link, no board, no clock.
What the policy says here is what the master does on a lossy link (tests/reliability runs
the same rules against faults)."""

import pytest

from protocol.constants import Command, ErrorCode
from protocol.errors import (
    XcpError,
    XcpLinkLostError,
    XcpPacketError,
    XcpResponseError,
    XcpTimeoutError,
    XcpVerifyError,
)
from protocol.master import Master, Timeouts
from protocol.master_core import (
    Action,
    Operation,
    RetryPolicy,
    Scope,
    Step,
    exchange_operation,
)
from protocol.packets import CHECKSUM_LIMIT_ERROR

POLICY = RetryPolicy(retries=2, careful_attempts=8, busy_limit_s=2.0)

TIMEOUT = XcpTimeoutError("no response to UPLOAD within t1")
STALE = XcpPacketError("CONNECT response with reserved bits: a stale packet")
LOST = XcpLinkLostError("the slave does not answer SYNCH")
MISMATCH = XcpVerifyError("CRC-32: slave 0x1, host 0x2")


def refused(code: int, command: int = Command.UPLOAD, payload: bytes = b"") -> XcpResponseError:
    return XcpResponseError(f"refused 0x{code:02X}", code, command, payload)


CHUNK = Operation(Command.UPLOAD, Scope.EXCHANGE, idempotent=True, starts_with_mta=True)
PROGRAM = Operation(Command.PROGRAM, Scope.EXCHANGE, idempotent=False, starts_with_mta=True)
BEFORE_CONNECT = Operation(Command.CONNECT, Scope.EXCHANGE, idempotent=True, connected=False)


def decisions(op: Operation, error: XcpError, attempts: int = 4) -> list[Action]:
    return [POLICY.decide(op, error, attempt) for attempt in range(attempts)]


def exchange(*commands: Command) -> Operation:
    return exchange_operation(tuple(Step(c, (bytes([c]),), 1) for c in commands), True)


@pytest.mark.parametrize("commands, repeatable", [
    ((Command.SET_MTA, Command.UPLOAD), True),
    ((Command.SET_MTA, Command.DOWNLOAD), True),
    ((Command.SET_MTA, Command.DOWNLOAD_MAX, Command.DOWNLOAD), True),
    ((Command.SET_MTA, Command.BUILD_CHECKSUM), True),
    ((Command.SHORT_UPLOAD,), True),
    ((Command.SET_CAL_PAGE,), True),
    ((Command.UPLOAD,), False),                      # GET_ID's upload: no MTA of its own
    ((Command.SET_MTA, Command.PROGRAM), False),      # flash is programmed once per erase
    ((Command.SET_MTA, Command.PROGRAM_CLEAR), True),  # erasing twice = erasing once
    ((Command.GET_SEED,), False),
    ((Command.UNLOCK,), False),
    ((Command.PROGRAM_START,), False),
    ((Command.USER_CMD,), False),
    ((Command.DISCONNECT,), False),
])
def test_which_exchanges_may_be_repeated(commands, repeatable):
    op = exchange(*commands)
    assert op.idempotent == repeatable and op.command == commands[-1]
    assert (POLICY.decide(op, TIMEOUT, 0) == Action.RESYNC_RETRY) == repeatable


def test_a_timeout_resynchronizes_and_repeats_an_idempotent_exchange_twice():
    assert decisions(CHUNK, TIMEOUT) == [Action.RESYNC_RETRY, Action.RESYNC_RETRY,
                                         Action.RESYNC_GIVE_UP, Action.RESYNC_GIVE_UP]
    assert decisions(CHUNK, STALE)[:3] == [Action.RESYNC_RETRY] * 2 + [Action.RESYNC_GIVE_UP]


def test_a_programming_step_is_never_repeated_but_leaves_the_link_synchronized():
    assert set(decisions(PROGRAM, TIMEOUT)) == {Action.RESYNC_GIVE_UP}
    assert set(decisions(PROGRAM, refused(ErrorCode.ERR_SEQUENCE))) == {Action.GIVE_UP}


def test_before_connect_there_is_no_synch_to_send():
    assert decisions(BEFORE_CONNECT, TIMEOUT, 3) == [Action.RETRY, Action.RETRY, Action.GIVE_UP]


@pytest.mark.parametrize("scope", list(Scope))
def test_a_lost_link_ends_everything_at_once(scope):
    op = Operation(Command.UPLOAD, scope, idempotent=True, packets=36, length=4096)
    assert decisions(op, LOST) == [Action.GIVE_UP] * 4


def test_a_busy_slave_is_waited_out_for_t7_whatever_the_command():
    for op in (CHUNK, PROGRAM):
        busy = refused(ErrorCode.ERR_CMD_BUSY, op.command)
        assert POLICY.decide(op, busy, 0, waited_s=0.0) == Action.WAIT_RETRY
        assert POLICY.decide(op, busy, 0, waited_s=1.99) == Action.WAIT_RETRY
        assert POLICY.decide(op, busy, 0, waited_s=2.0) == Action.GIVE_UP


@pytest.mark.parametrize("code", [ErrorCode.ERR_SEQUENCE, ErrorCode.ERR_CMD_SYNTAX, 0x77,
                                  ErrorCode.ERR_CMD_SYNCH, ErrorCode.ERR_OUT_OF_RANGE])
def test_refusals_that_mark_a_lost_or_cut_frame_are_repeated(code):
    assert decisions(CHUNK, refused(code), 3) == [Action.RESYNC_RETRY] * 2 + [Action.GIVE_UP]


def test_refusals_no_repeat_can_change_are_given_up_at_once():
    for code in (ErrorCode.ERR_ACCESS_DENIED, ErrorCode.ERR_WRITE_PROTECTED,
                 ErrorCode.ERR_CMD_UNKNOWN, ErrorCode.ERR_ACCESS_LOCKED):
        assert POLICY.decide(CHUNK, refused(code), 0) == Action.GIVE_UP
    # out of range is only a cut address when the exchange sent one (SET_MTA, or the
    # address a SHORT_UPLOAD carries), not after GET_CAL_PAGE
    short_upload = Operation(Command.SHORT_UPLOAD, Scope.EXCHANGE, idempotent=True)
    assert POLICY.decide(short_upload, refused(ErrorCode.ERR_OUT_OF_RANGE), 0) == \
        Action.RESYNC_RETRY
    page = Operation(Command.GET_CAL_PAGE, Scope.EXCHANGE, idempotent=True)
    assert POLICY.decide(page, refused(ErrorCode.ERR_OUT_OF_RANGE), 0) == Action.GIVE_UP
    # ERR_CMD_SYNCH is the right answer to SYNCH itself
    synch = Operation(Command.SYNCH, Scope.EXCHANGE, idempotent=True)
    assert POLICY.decide(synch, refused(ErrorCode.ERR_CMD_SYNCH), 0) == Action.GIVE_UP


def test_an_upload_block_that_still_fails_is_split_down_to_one_packet():
    block = Operation(Command.UPLOAD, Scope.UPLOAD_BLOCK, packets=36)
    for error in (TIMEOUT, STALE, refused(ErrorCode.ERR_SEQUENCE)):
        assert POLICY.decide(block, error, 0) == Action.SPLIT
    one_packet = Operation(Command.UPLOAD, Scope.UPLOAD_BLOCK, packets=1)
    assert POLICY.decide(one_packet, TIMEOUT, 0) == Action.GIVE_UP
    assert POLICY.decide(block, refused(ErrorCode.ERR_ACCESS_DENIED), 0) == Action.GIVE_UP
    gone = Operation(Command.UPLOAD, Scope.UPLOAD_BLOCK, packets=36, connected=False)
    assert POLICY.decide(gone, TIMEOUT, 0) == Action.GIVE_UP


def test_a_download_block_that_still_fails_is_split_like_an_upload_block():
    block = Operation(Command.DOWNLOAD, Scope.DOWNLOAD_BLOCK, packets=26)
    for error in (TIMEOUT, STALE, refused(ErrorCode.ERR_SEQUENCE)):
        assert POLICY.decide(block, error, 0) == Action.SPLIT
    one = Operation(Command.DOWNLOAD, Scope.DOWNLOAD_BLOCK, packets=1)
    assert POLICY.decide(one, TIMEOUT, 0) == Action.GIVE_UP
    assert POLICY.decide(block, refused(ErrorCode.ERR_WRITE_PROTECTED), 0) == Action.GIVE_UP


def test_a_failed_program_block_is_checked_in_flash_before_anything_is_sent_again():
    block = Operation(Command.PROGRAM, Scope.PROGRAM_BLOCK, packets=26)
    for error in (TIMEOUT, STALE, refused(ErrorCode.ERR_SEQUENCE), MISMATCH):
        assert POLICY.decide(block, error, 0) == Action.CHECK
    for code in (ErrorCode.ERR_ACCESS_DENIED, ErrorCode.ERR_ACCESS_LOCKED):
        assert POLICY.decide(block, refused(code), 0) == Action.GIVE_UP
    gone = Operation(Command.PROGRAM, Scope.PROGRAM_BLOCK, packets=26, connected=False)
    assert POLICY.decide(gone, TIMEOUT, 0) == Action.GIVE_UP
    data, erased, other = 0x1111, 0xFFFF, 0x2222
    one = Operation(Command.PROGRAM, Scope.PROGRAM_BLOCK, packets=1)
    # the block is in flash: only its answer was lost
    assert POLICY.program_block(block, data, data, erased, 0) == Action.DONE
    # still erased: send it again, in halves, down to one packet with its own repeats
    assert POLICY.program_block(block, erased, data, erased, 0) == Action.SPLIT
    assert [POLICY.program_block(one, erased, data, erased, a) for a in range(3)] == \
        [Action.RETRY, Action.RETRY, Action.GIVE_UP]
    # anything else (torn, a stray write): only erasing again repairs it
    assert POLICY.program_block(block, other, data, erased, 0) == Action.GIVE_UP


def test_the_seed_and_key_exchange_is_repeated_from_a_new_seed():
    unlock = Operation(Command.UNLOCK, Scope.UNLOCK)
    for error in (TIMEOUT, STALE, refused(ErrorCode.ERR_SEQUENCE, Command.UNLOCK),
                  refused(ErrorCode.ERR_CMD_SYNTAX, Command.UNLOCK)):
        assert decisions(unlock, error, 3) == [Action.RETRY, Action.RETRY, Action.GIVE_UP]
    # a rejected key ended the session; a locked-out resource stays locked for a while
    for code in (ErrorCode.ERR_ACCESS_LOCKED, ErrorCode.ERR_RESOURCE_TEMPORARY_NOT_ACCESSIBLE):
        assert POLICY.decide(unlock, refused(code, Command.UNLOCK), 0) == Action.GIVE_UP


def test_a_checksum_that_disagrees_is_asked_again_before_it_is_believed():
    verify = Operation(Command.BUILD_CHECKSUM, Scope.VERIFY)
    assert decisions(verify, MISMATCH, 3) == [Action.RETRY, Action.RETRY, Action.GIVE_UP]
    assert POLICY.decide(verify, TIMEOUT, 0) == Action.GIVE_UP


def test_a_failed_verified_upload_is_redone_carefully():
    upload = Operation(Command.UPLOAD, Scope.UPLOAD)
    for error in (MISMATCH, TIMEOUT, STALE, refused(ErrorCode.ERR_SEQUENCE)):
        assert POLICY.decide(upload, error, 0) == Action.CAREFUL
    assert POLICY.decide(upload, refused(ErrorCode.ERR_ACCESS_DENIED), 0) == Action.GIVE_UP
    unverified = Operation(Command.UPLOAD, Scope.UPLOAD, verified=False)
    assert POLICY.decide(unverified, TIMEOUT, 0) == Action.GIVE_UP


def test_careful_mode_gives_up_after_8_failures_in_a_row():
    block = Operation(Command.UPLOAD, Scope.CAREFUL_BLOCK)
    assert [POLICY.decide(block, MISMATCH, failures) for failures in range(1, 10)] == \
        [Action.RETRY] * 7 + [Action.GIVE_UP] * 2
    assert POLICY.decide(block, refused(ErrorCode.ERR_ACCESS_DENIED), 1) == Action.GIVE_UP


def test_a_download_that_fails_its_check_is_repeated_once():
    download = Operation(Command.DOWNLOAD, Scope.DOWNLOAD)
    assert decisions(download, MISMATCH, 2) == [Action.RETRY, Action.GIVE_UP]
    assert POLICY.decide(download, TIMEOUT, 0) == Action.GIVE_UP


def test_a_checksum_block_too_large_for_the_slave_is_shrunk_to_its_maximum():
    op = Operation(Command.BUILD_CHECKSUM, Scope.CHECKSUM, length=4096)
    limit = CHECKSUM_LIMIT_ERROR.pack(code=ErrorCode.ERR_OUT_OF_RANGE, max_block=1024)
    too_big = refused(ErrorCode.ERR_OUT_OF_RANGE, Command.BUILD_CHECKSUM, limit[2:])
    assert POLICY.decide(op, too_big, 0) == Action.SHRINK
    fits = Operation(Command.BUILD_CHECKSUM, Scope.CHECKSUM, length=1024)
    assert POLICY.decide(fits, too_big, 0) == Action.GIVE_UP
    bare = refused(ErrorCode.ERR_OUT_OF_RANGE, Command.BUILD_CHECKSUM)
    assert POLICY.decide(op, bare, 0) == Action.GIVE_UP


def test_sequences_repeat_what_their_own_exchanges_cannot():
    connect = Operation(Command.CONNECT, Scope.SEQUENCE, connected=False)
    assert decisions(connect, STALE, 3) == [Action.RETRY, Action.RETRY, Action.GIVE_UP]
    assert POLICY.decide(connect, TIMEOUT, 0) == Action.GIVE_UP  # the exchange repeated it
    get_id = Operation(Command.GET_ID, Scope.SEQUENCE)
    assert decisions(get_id, TIMEOUT, 3) == [Action.RETRY, Action.RETRY, Action.GIVE_UP]


def test_more_retries_mean_more_repeats_and_none_means_none():
    assert RetryPolicy(retries=0).decide(CHUNK, TIMEOUT, 0) == Action.RESYNC_GIVE_UP
    assert RetryPolicy(retries=5).decide(CHUNK, TIMEOUT, 4) == Action.RESYNC_RETRY


class Recording:
    """A transport that never answers and keeps what was sent."""

    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def send(self, packet: bytes) -> None:
        self.sent.append(bytes(packet))

    def receive(self, timeout: float) -> None:
        return None

    def flush(self) -> int:
        return 0

    def close(self) -> None:
        pass


def test_the_master_only_carries_the_policy_out():
    """With a policy that gives up at once, a timeout before CONNECT is not repeated."""
    transport = Recording()
    master = Master(transport, timeouts=Timeouts(t1=0.001))
    with pytest.raises(XcpTimeoutError):
        master.connect()
    assert [p[0] for p in transport.sent] == [Command.CONNECT] * 3     # two repeats
    transport.sent.clear()
    master.policy = RetryPolicy(retries=0)
    with pytest.raises(XcpTimeoutError):
        master.connect()
    assert [p[0] for p in transport.sent] == [Command.CONNECT]
    # new timeouts bring their t7 to the policy (how long a busy slave is waited out)
    master.timeouts = Timeouts(t1=0.001, t7=0.5)
    assert master.policy == RetryPolicy(retries=0, busy_limit_s=0.5)

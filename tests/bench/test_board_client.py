"""The bench's capture on the embedded board: a START that arrives twice (a DOWNLOAD repeated
after a lost response) runs the capture twice, and the bench says so instead of passing the
second run off as the only one; a capture the link fails is run again whole, where a repeat
can help."""

from __future__ import annotations

import logging
import time

import pytest

from bench.board_client import BoardClient
from bench.cli import build_parser
from bench.connection import open_link
from bench.errors import UsageError
from protocol.constants import ErrorCode
from protocol.errors import XcpLinkLostError, XcpResponseError, XcpTimeoutError


@pytest.fixture
def board():
    args = build_parser().parse_args(["info", "--fast", "--flash-file", ":memory:"])
    with open_link(args) as link:
        yield BoardClient(link.master)


def _capture(board: BoardClient):
    return board.capture("regulate", 2000, channels=("vm", "uf"))


def test_a_single_start_runs_once_quietly(board, caplog):
    with caplog.at_level(logging.WARNING, logger="bench.board_client"):
        cap = _capture(board)
    assert cap.codes["vm"].size == 2000
    assert "times" not in caplog.text


def test_a_start_that_arrives_twice_is_reported(board, caplog, monkeypatch):
    master = board.master
    write = master.write

    def twice(name, value, *args, **kwargs):
        write(name, value, *args, **kwargs)
        if name == "capture_control":             # the repeated DOWNLOAD, after the first
            deadline = time.monotonic() + 10      # run is done: the second START lands
            while int(board.read_volatile("capture_count")) == count[0]:
                assert time.monotonic() < deadline, "the first run never finished"
            write(name, value, *args, **kwargs)

    count = [int(board.read_volatile("capture_count"))]
    monkeypatch.setattr(master, "write", twice)
    with caplog.at_level(logging.WARNING, logger="bench.board_client"):
        cap = _capture(board)
    assert cap.codes["vm"].size == 2000           # the last run's data, complete
    assert "ran this regulate capture 2 times" in caplog.text


def _failing(board: BoardClient, monkeypatch, error: Exception, times: int) -> list[int]:
    """Make the first ``times`` START writes fail with ``error`` (the link lost the frame or
    its answer); returns the START writes seen."""
    master = board.master
    write = master.write
    starts = [0]

    def flaky(name, value, *args, **kwargs):
        if name == "capture_control":
            starts[0] += 1
            if starts[0] <= times:
                raise error
        return write(name, value, *args, **kwargs)

    monkeypatch.setattr(master, "write", flaky)
    return starts


def test_a_capture_the_link_fails_is_run_again_whole(board, caplog, monkeypatch):
    """A timeout on START: the capture is set up and started again, and the data is that
    run's, complete."""
    starts = _failing(board, monkeypatch, XcpTimeoutError("no response to DOWNLOAD"), 2)
    with caplog.at_level(logging.WARNING, logger="bench.board_client"):
        cap = _capture(board)
    assert starts[0] == 3 and cap.codes["vm"].size == 2000
    assert caplog.text.count("running it again") == 2


def test_a_capture_gives_up_after_its_attempts(board, monkeypatch):
    starts = _failing(board, monkeypatch, XcpTimeoutError("no response to DOWNLOAD"), 5)
    with pytest.raises(XcpTimeoutError):
        board.capture("regulate", 2000, attempts=3)
    assert starts[0] == 3


@pytest.mark.parametrize("error", [
    XcpLinkLostError("the slave does not answer SYNCH"),
    XcpResponseError("the memory location is not accessible", ErrorCode.ERR_ACCESS_DENIED),
], ids=["link lost", "access denied"])
def test_a_capture_is_not_repeated_where_a_repeat_cannot_help(board, monkeypatch, error):
    """The board gone (SYNCH unanswered) or refusing the request itself: one attempt."""
    starts = _failing(board, monkeypatch, error, 5)
    with pytest.raises(type(error)):
        _capture(board)
    assert starts[0] == 1


def test_capture_attempts_must_be_positive(board):
    with pytest.raises(UsageError, match="attempts"):
        board.capture("regulate", 10, attempts=0)

"""The bench's capture on the embedded board: a START that arrives twice (a DOWNLOAD repeated
after a lost response) runs the capture twice, and the bench says so instead of passing the
second run off as the only one."""

from __future__ import annotations

import logging
import time

import pytest

from bench.board_client import BoardClient
from bench.cli import build_parser
from bench.connection import open_link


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

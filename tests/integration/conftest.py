"""The board link three ways: python-can's virtual bus with the board in-process, a serial pty
with the board as a ``fineseek emulate`` subprocess, and SocketCAN vcan0 (skipped, visibly,
where it does not exist)."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import uuid
from pathlib import Path

import can
import pytest

from emulator.board import serve_can_board
from protocol.can_transport import CanTransport
from protocol.master import Master, Timeouts
from protocol.memory_map import BOARD_MAP
from protocol.sxi import SerialTransport


def _vcan_available() -> bool:
    return Path("/sys/class/net/vcan0").exists()


def _fineseek() -> list[str]:
    exe = Path(sys.executable).with_name("fineseek")
    return [str(exe)] if exe.exists() else [shutil.which("fineseek") or "fineseek"]


class EmulateProcess:
    """``fineseek emulate ...`` as a subprocess; ``endpoint`` is its first stdout line."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen([*_fineseek(), "emulate", *args], stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True,
                                     env={**os.environ, "PYTHONUNBUFFERED": "1"})
        line = self.proc.stdout.readline()
        if not line.startswith("endpoint: "):
            self.proc.kill()
            raise RuntimeError(f"fineseek emulate printed {line!r}: {self.proc.stderr.read()}")
        self.endpoint = line.removeprefix("endpoint: ").strip()

    def stop(self) -> int:
        self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(20)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()


@pytest.fixture(scope="module")
def pty_board():
    board = EmulateProcess("--serial", "pty", "--fast")
    yield board
    assert board.stop() == 0, "fineseek emulate did not stop cleanly on SIGTERM"


@pytest.fixture(params=["virtual", "pty", "vcan"])
def link(request):
    """A connected Master on a fresh link to an emulated board; yields (master, board or None)."""
    kind = request.param
    timeouts = Timeouts(t1=2.0, t7=2.0)
    if kind == "virtual":
        channel = f"fineseek-{uuid.uuid4().hex[:8]}"
        board_bus = can.Bus(interface="virtual", channel=channel)
        master_bus = can.Bus(interface="virtual", channel=channel)
        board = serve_can_board(board_bus)
        master = Master(CanTransport(master_bus), memory_map=BOARD_MAP, timeouts=timeouts)
        master.connect()
        yield master, board
        master.disconnect()
        board.stop()
        board_bus.shutdown()
        master_bus.shutdown()
    elif kind == "pty":
        proc = request.getfixturevalue("pty_board")
        path = proc.endpoint.removeprefix("--serial ").strip()
        transport = SerialTransport(path)
        master = Master(transport, memory_map=BOARD_MAP, timeouts=timeouts)
        master.connect()
        yield master, None
        master.disconnect()
        transport.close()
    else:
        if not _vcan_available():
            pytest.skip("SocketCAN vcan0 does not exist on this machine")
        proc = EmulateProcess("--can", "socketcan:vcan0", "--fast")
        bus = can.Bus(interface="socketcan", channel="vcan0")
        master = Master(CanTransport(bus), memory_map=BOARD_MAP, timeouts=timeouts)
        master.connect()
        yield master, None
        master.disconnect()
        bus.shutdown()
        assert proc.stop() == 0

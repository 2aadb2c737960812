"""A flash that outlives the process: the board's flash file (``Firmware(flash_file=...)``,
``fineseek emulate --flash-file``). What was written stays, what was cut stays cut, and a
``fineseek emulate`` killed with SIGKILL in the middle of ``fineseek flash`` comes back
booting what a real board would boot, after which flashing again completes."""

from __future__ import annotations

import json
import os
import queue
import random
import signal
import subprocess
import sys
import threading
import time
import uuid
import zlib
from pathlib import Path

import can
import pytest

from emulator.board import serve_can_board
from emulator.firmware import Firmware
from emulator.firmware_flash import FlashFileBusy, FlashFileError
from protocol.can_transport import CanTransport
from protocol.constants import Command, Resource
from protocol.master import Master
from protocol.memory_map import BOARD_MAP, ControllerSource
from tests.reliability.campaigns import scaled_image
from tests.reliability.faults import Rig, board_seek_test

from .conftest import _fineseek

BANK_A = BOARD_MAP.segment("FLASH_A")


def image_crc(data: bytes) -> int:
    return zlib.crc32(data[:-4])


def test_the_board_boots_what_its_flash_file_holds(tmp_path):
    path = tmp_path / "board.flash"
    from bench.flashing import flash

    with Rig("canfd", firmware=Firmware(flash_file=path)) as rig:
        data = scaled_image(rig.firmware, 1.1)
        rig.master.connect()
        flash(rig.master, data, board_seek_test())
        with pytest.raises(FlashFileBusy, match="in use by another board"):
            Firmware(flash_file=path)                 # one board per flash
    again = Firmware(flash_file=path)                 # the next "power on"
    try:
        assert again.boot_source == ControllerSource.BANK_A
        assert again.get("controller_crc") == image_crc(data)
        assert bytes(again._memory["FLASH_A"][:len(data)]) == data
    finally:
        again.close()


def test_a_foreign_or_damaged_flash_file_is_refused_with_one_line(tmp_path):
    foreign = tmp_path / "notes.txt"
    foreign.write_text("not a flash file\n" * 400)
    with pytest.raises(FlashFileError, match="not a fineseek flash file"):
        Firmware(flash_file=foreign)
    short = tmp_path / "short.flash"
    Firmware(flash_file=short).close()
    short.write_bytes(short.read_bytes()[:-100])
    with pytest.raises(FlashFileError, match="made for another memory map or damaged"):
        Firmware(flash_file=short)


def test_a_program_block_cut_in_the_middle_stays_torn_in_the_file(tmp_path):
    path = tmp_path / "board.flash"
    channel = f"torn-{uuid.uuid4().hex[:8]}"
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(2)]
    board = serve_can_board(buses[0], flash_file=path)
    try:
        master = Master(CanTransport(buses[1]), memory_map=BOARD_MAP)
        master.connect()
        data = scaled_image(board.firmware, 1.3)
        master.unlock(Resource.PGM)
        master.program_start()
        master.program_clear(BANK_A.address, BANK_A.size)
        (chunk,) = master.core.program_chunks(BANK_A.address, data)
        master._send_step(chunk.steps[0])             # SET_MTA
        head, *rest = chunk.steps[1].packets
        assert head[0] == Command.PROGRAM and rest and rest[0][0] == Command.PROGRAM_NEXT
        room = master.max_cto - 2
        master.transport.send(head)                   # the block's first two packets ...
        master.transport.send(rest[0])
        time.sleep(0.2)
    finally:
        board.stop()                                  # ... then the power goes
        for bus in buses:
            bus.shutdown()
    after = Firmware(flash_file=path)
    try:
        bank = bytes(after._memory["FLASH_A"][:len(data)])
        assert bank[:2 * room] == data[:2 * room]            # what arrived is written
        assert bank[2 * room:] == b"\xff" * (len(data) - 2 * room)
        assert after.boot_source == ControllerSource.FACTORY  # a torn bank never boots
    finally:
        after.close()


# -- fineseek emulate --flash-file, killed with SIGKILL in the middle of fineseek flash ------
class EmulatorProcess:
    """``fineseek -v emulate --serial pty --fast --flash-file PATH``; its log lines are read
    as they come (``wait_for``), so a test can kill it at a point of the flash."""

    def __init__(self, flash_file: Path) -> None:
        self.proc = subprocess.Popen(
            [*_fineseek(), "-v", "emulate", "--serial", "pty", "--fast", "--flash-file",
             str(flash_file)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"})
        line = self.proc.stdout.readline()
        if not line.startswith("endpoint: "):
            self.proc.kill()
            raise RuntimeError(f"fineseek emulate printed {line!r}: {self.proc.stderr.read()}")
        self.endpoint = line.removeprefix("endpoint: ").split()
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: dict[str, int] = {}
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stderr:
            self.lines.put(line)

    def wait_for(self, text: str, occurrence: int = 1, timeout_s: float = 240.0) -> bool:
        """Wait until the board has logged ``text`` for the ``occurrence``-th time since it
        started (the log is read in order, so an earlier flash's lines count first)."""
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            try:
                line = self.lines.get(timeout=left)
            except queue.Empty:
                break
            if text in line:
                self.seen[text] = self.seen.get(text, 0) + 1
                if self.seen[text] >= occurrence:
                    return True
        return False

    def kill(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(20)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(20)
            finally:
                if self.proc.poll() is None:
                    self.proc.kill()


def fineseek(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([*_fineseek(), *args], capture_output=True, text=True,
                          timeout=timeout)


def state(board: EmulatorProcess) -> dict:
    done = fineseek("flash", "--state", "--json", *board.endpoint)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


#: (what the board logs, its occurrence since the board started -- the first flash, onto a
#: factory board, logs each once but "erased FLASH_B" --, then a random extra delay up to
#: this, s): points of the second flash's programming sequence
_ANCHORS = [("programming session started", 2, 0.004), ("erased FLASH_B", 1, 0.002),
            ("erased BOOT", 2, 0.002), ("PROGRAM_RESET", 2, 0.003)]


def _loose_config(tmp_path: Path) -> Path:
    """The default design configuration with a 3 mm/s seek tolerance: the seek verdict is not
    what these tests are about (its margin moves with the disk's phase at the seek)."""
    import design

    text = (Path(design.__file__).with_name("default_design.toml")).read_text()
    assert "tolerance_mm_s = 1.0" in text
    path = tmp_path / "loose.toml"
    path.write_text(text.replace("tolerance_mm_s = 1.0", "tolerance_mm_s = 3.0", 1))
    return path


def _kill_and_recover(tmp_path: Path, anchor: str, occurrence: int, jitter_s: float,
                      seed: int) -> str:
    flash_file = tmp_path / f"board-{seed}.flash"
    fw = Firmware()
    old, new = scaled_image(fw, 3.5), scaled_image(fw, 3.0)
    fw.close()
    (tmp_path / "old.img").write_bytes(old)
    (tmp_path / "new.img").write_bytes(new)
    config = ("--config", str(_loose_config(tmp_path)), "--k-c", "1.6")
    crcs = {image_crc(old): "old", image_crc(new): "new"}
    board = EmulatorProcess(flash_file)
    try:
        first = fineseek("flash", str(tmp_path / "old.img"), *config, *board.endpoint)
        assert first.returncode == 0, first.stderr
        bench = subprocess.Popen([*_fineseek(), "flash", str(tmp_path / "new.img"), *config,
                                  *board.endpoint], stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True)
        reached = board.wait_for(anchor, occurrence)
        time.sleep(random.Random(seed).uniform(0, jitter_s))
        board.kill()                                   # the board's power goes
        _, err = bench.communicate(timeout=300)
        # the interrupted flash says so in one line (exit 3), or it had finished (exit 0)
        assert bench.returncode in (0, 3), err
        assert "Traceback" not in err, err
        if bench.returncode == 3:
            assert len([ln for ln in err.splitlines() if ln.startswith("fineseek: error: ")]) \
                == 1, err
        assert reached or bench.returncode == 0, f"{anchor!r} never logged"
    finally:
        board.stop()
    board = EmulatorProcess(flash_file)                # power on: the same flash file
    try:
        found = state(board)
        booted = found["boot_source"]
        assert booted in (1, 2), f"{anchor}: booted {booted}, not a bank"
        bank = found["banks"]["AB"[booted - 1]]
        assert bank["valid"] and bank["crc32"] == found["running_crc"]
        assert found["running_crc"] in crcs, f"{anchor}: runs neither image"
        assert found["banks"]["A"]["crc32"] == image_crc(old)   # the old bank untouched
        again = fineseek("flash", str(tmp_path / "new.img"), *config, *board.endpoint)
        assert again.returncode == 0, again.stderr
        after = state(board)
        assert after["running_crc"] == image_crc(new) and after["interrupted"] == []
    finally:
        board.stop()
    return f"{crcs[found['running_crc']]}/{','.join(found['interrupted']) or 'clean'}"


@pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs POSIX pseudo-terminals")
def test_sigkill_of_the_board_mid_flash_is_a_power_cut(tmp_path):
    """Killed while programming the inactive bank; the slow campaign covers the unlock, the
    commit and the reset too."""
    _kill_and_recover(tmp_path, *_ANCHORS[1], seed=1)


@pytest.mark.slow
@pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs POSIX pseudo-terminals")
def test_sigkill_at_random_points_of_the_programming_sequence(tmp_path):
    seen = [_kill_and_recover(tmp_path, *_ANCHORS[k % len(_ANCHORS)], seed=k)
            for k in range(8)]
    print("after the cut:", seen, file=sys.stderr)


@pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs POSIX pseudo-terminals")
def test_emulate_json_says_where_the_flash_is_and_what_booted(tmp_path):
    flash_file = tmp_path / "board.flash"
    for expected_file in (None, str(flash_file)):
        extra = ["--flash-file", str(flash_file)] if expected_file else []
        proc = subprocess.Popen([*_fineseek(), "emulate", "--serial", "pty", "--fast", "--json",
                                 *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
        try:
            told = json.loads(proc.stdout.readline())
        finally:
            proc.send_signal(signal.SIGTERM)
            proc.wait(30)
        assert proc.returncode == 0
        assert told["flash_file"] == expected_file and told["booted"] == "FACTORY"
        assert told["endpoint"].startswith("--serial ")
    assert flash_file.exists()

"""Fault-injecting rigs for the reliability tests and benchmarks.

* :class:`LinkFaults` wraps a transport (either end) and, per packet, drops it (``loss``),
  sends it twice (``dup``), holds it back for a random time (``delay``) or truncates it;
* :class:`LineNoise` tampers with the bytes of a serial line: bit errors and truncated writes;
* :class:`PowerCutSlave` stands between the transport and the XCP slave and removes the
  board's power without warning when a planned packet arrives: the flash keeps what was
  written (including the bytes of the PROGRAM packets of a block already received), the board
  boots by its boot rule, and the XCP session is gone;
* :class:`Rig` is an emulated board behind those, reachable over a private virtual CAN bus
  (classic or FD) or an in-memory serial line, with a connected :class:`protocol.Master`;
* :func:`board_seek_test` is a simple seek test on the board's own seek mode (the bench's
  real seek test is the lead's; this one only has to tell a sane loop from a broken one).
"""

from __future__ import annotations

import itertools
import random
import threading
import time
import zlib
from collections import deque
from collections.abc import Callable

import can
import numpy as np

from bench.board_client import BoardClient
from bench.flashing import SeekVerdict
from emulator.board import slave_config
from emulator.firmware import Firmware
from protocol.can_transport import CanTransport
from protocol.constants import Command
from protocol.master import Master, Timeouts
from protocol.memory_map import BOARD_MAP, Channel, Mode, Status
from protocol.slave_core import XcpSlave
from protocol.sxi import SerialTransport
from protocol.transport import SlaveServer
from tests.protocol.links import PipePort

_channels = itertools.count()

#: short response timeouts so a fault costs milliseconds, not the standard's seconds; t7 (how
#: long BUSY is waited out, and PROGRAM_RESET) stays long: a loaded host runs captures slowly
FAST_TIMEOUTS = Timeouts(t1=0.05, t2=0.2, t3=0.2, t4=0.2, t5=0.1, t7=2.0)


class LinkFaults:
    """Wrap a transport; each packet sent is independently lost, duplicated, delayed or
    truncated with the given probabilities (seeded).

    Parameters
    ----------
    inner : Transport
    seed : int
    loss, dup, delay, trunc : float
        Probability per packet of each fault.
    max_delay_s : float
        A delayed packet is held for a uniform random time up to this, s (it is sent late,
        possibly after packets sent after it).
    """

    def __init__(self, inner, seed: int, loss: float = 0.0, dup: float = 0.0,
                 delay: float = 0.0, trunc: float = 0.0, max_delay_s: float = 0.03) -> None:
        self.inner = inner
        self.rng = random.Random(seed)
        self.p = {"loss": loss, "dup": dup, "delay": delay, "trunc": trunc}
        self.max_delay_s = max_delay_s
        self.injected = {k: 0 for k in self.p}
        self.enabled = True
        self._held: deque[tuple[float, bytes]] = deque()
        self._lock = threading.Lock()
        self.max_packet = getattr(inner, "max_packet", 255)

    def _release(self) -> None:
        now = time.monotonic()
        with self._lock:
            due = [p for t, p in self._held if t <= now]
            self._held = deque((t, p) for t, p in self._held if t > now)
        for packet in due:
            self.inner.send(packet)

    def send(self, packet: bytes) -> None:
        self._release()
        if not self.enabled:
            self.inner.send(packet)
            return
        r, edge, fault = self.rng.random(), 0.0, None
        for name, p in self.p.items():
            edge += p
            if r < edge:
                fault = name
                break
        if fault is None:
            self.inner.send(packet)
            return
        self.injected[fault] += 1
        if fault == "loss":
            return
        if fault == "dup":
            self.inner.send(packet)
            self.inner.send(packet)
        elif fault == "delay":
            with self._lock:
                self._held.append((time.monotonic() + self.rng.uniform(0, self.max_delay_s),
                                   packet))
        else:
            self.inner.send(packet[: self.rng.randrange(1, max(2, len(packet)))])

    def receive(self, timeout: float) -> bytes | None:
        self._release()
        return self.inner.receive(timeout)

    def flush(self) -> int:
        return self.inner.flush()

    def close(self) -> None:
        self.inner.close()


class LineNoise:
    """Tamper with serial writes: flip one bit of a byte with probability ``ber_byte``, and
    cut a write short with probability ``trunc`` (the rest of it never arrives)."""

    def __init__(self, seed: int, ber_byte: float = 0.0, trunc: float = 0.0) -> None:
        self.rng = random.Random(seed)
        self.ber_byte, self.trunc = ber_byte, trunc
        self.injected = {"bit": 0, "trunc": 0}
        self.enabled = True

    def __call__(self, data: bytes) -> bytes:
        if not self.enabled or not data:
            return data
        out = bytearray(data)
        for i in range(len(out)):
            if self.rng.random() < self.ber_byte:
                out[i] ^= 1 << self.rng.randrange(8)
                self.injected["bit"] += 1
        if self.rng.random() < self.trunc:
            self.injected["trunc"] += 1
            del out[self.rng.randrange(len(out)):]
        return bytes(out)


class PowerCutSlave:
    """The board's XCP slave with a power switch.

    ``plan(packet, index) -> "before" | "after" | "during" | None`` is asked for every packet
    once armed (``index`` counts packets since arming): ``before`` cuts the power as the
    packet arrives (it is never processed); ``after`` processes it and cuts before the
    response leaves; ``during`` is for PROGRAM_RESET: the reboot starts and the power dies
    again in it (a second boot, no response).
    """

    def __init__(self, firmware: Firmware, kind: str) -> None:
        self.firmware = firmware
        self.config = slave_config(kind)
        self.slave = XcpSlave(firmware, self.config)
        self.plan: Callable[[bytes, int], str | None] | None = None
        self.armed = False
        self.index = 0
        self.cuts = 0
        self.log: list[int] = []   # command codes seen since arming

    def arm(self, plan: Callable[[bytes, int], str | None] | None) -> None:
        self.plan, self.armed, self.index, self.log = plan, True, 0, []

    def disarm(self) -> None:
        self.armed = False

    def power_cycle(self) -> None:
        """Cut the power now and let the board boot."""
        block = self.slave._block
        if block is not None and block.next_command == Command.PROGRAM_NEXT and block.data:
            # flash cells written by the PROGRAM packets already received stay written
            try:
                self.firmware.program(block.address, bytes(block.data))
            except Exception:  # noqa: BLE001 - a refused write simply did not happen
                pass
        self.firmware.boot()
        self.slave = XcpSlave(self.firmware, self.config)
        self.cuts += 1

    def handle(self, packet: bytes) -> list[bytes]:
        if not (self.armed and packet):
            return self.slave.handle(packet)
        decision = self.plan(packet, self.index) if self.plan is not None else None
        self.index += 1
        self.log.append(packet[0])
        if decision == "before":
            self.power_cycle()
            return []
        responses = self.slave.handle(packet)
        if decision in ("after", "during"):
            if decision == "during":
                self.firmware.boot()
            self.power_cycle()
            return []
        return responses


class Rig:
    """An emulated board behind fault injectors, and a Master connected to it.

    Parameters
    ----------
    transport : str
        ``"can"``, ``"canfd"`` or ``"sxi"``.
    firmware : Firmware, optional
        The board (default: a new one on the default scenario).
    master_faults, slave_faults : dict, optional
        :class:`LinkFaults` probabilities for what the master / the board sends.
    line_noise : dict, optional
        :class:`LineNoise` parameters for both directions of a serial line.
    seed : int
    timeouts : Timeouts, optional
        The master's (default: the standard's; the trials switch to :data:`FAST_TIMEOUTS`
        while faults or power cuts are on, so that each costs milliseconds).
    """

    def __init__(self, transport: str = "canfd", firmware: Firmware | None = None,
                 master_faults: dict | None = None, slave_faults: dict | None = None,
                 line_noise: dict | None = None, seed: int = 0,
                 timeouts: Timeouts | None = None) -> None:
        self.kind = transport
        self.firmware = firmware or Firmware()
        self.power = PowerCutSlave(self.firmware, "sxi" if transport == "sxi" else transport)
        self._closers: list[Callable[[], None]] = []
        if transport in ("can", "canfd"):
            fd = transport == "canfd"
            channel = f"rel-{next(_channels)}-{time.monotonic_ns()}"
            buses = [can.Bus(interface="virtual", channel=channel, fd=fd) for _ in range(2)]
            self._closers += [b.shutdown for b in buses]
            slave_t = CanTransport(buses[0], role="slave", fd=fd)
            master_t = CanTransport(buses[1], role="master", fd=fd)
        elif transport == "sxi":
            m_port, s_port = PipePort.pair()
            self.noise = [LineNoise(seed * 2 + i, **(line_noise or {})) for i in range(2)]
            m_port.tamper, s_port.tamper = self.noise
            slave_t, master_t = SerialTransport(s_port), SerialTransport(m_port)
        else:
            raise ValueError(f"unknown transport {transport!r}")
        self.master_faults = LinkFaults(master_t, seed * 2 + 1, **(master_faults or {}))
        self.slave_faults = LinkFaults(slave_t, seed * 2 + 2, **(slave_faults or {}))
        self.server = SlaveServer(self.slave_faults, self.power, name="rig-board").start()
        self.master = Master(self.master_faults, memory_map=BOARD_MAP,
                             timeouts=timeouts or Timeouts())

    def faults(self, enabled: bool) -> None:
        """Switch every injector on or off (off also drops the packets still held back: the
        clean link starts empty, as after reconnecting a cable)."""
        self.master_faults.enabled = self.slave_faults.enabled = enabled
        if not enabled:
            for f in (self.master_faults, self.slave_faults):
                with f._lock:
                    f._held.clear()
        for n in getattr(self, "noise", []):
            n.enabled = enabled

    def injected(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for src in (self.master_faults.injected, self.slave_faults.injected,
                    *(n.injected for n in getattr(self, "noise", []))):
            for k, v in src.items():
                out[k] = out.get(k, 0) + v
        return out

    def clean_master(self) -> Master:
        """A Master on the same link with every fault switched off (for the judge)."""
        self.faults(False)
        self.master.timeouts = Timeouts(t1=0.5, t7=1.0)
        return self.master

    def close(self) -> None:
        self.server.stop()
        self.firmware.close()
        if self.server.error is not None:
            raise self.server.error
        for c in self._closers:
            c()

    def __enter__(self) -> Rig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def wait_capture(master: Master, timeout_s: float = 30.0) -> int:
    """Poll ``capture_status`` until the capture is DONE (or ERROR); returns the status."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        status = Status(int(master.read("capture_status")))
        if not status & Status.BUSY and status & (Status.DONE | Status.ERROR):
            return int(status)
        time.sleep(0.002)
    raise TimeoutError("capture did not finish")


def capture(master: Master, mode: Mode, samples: int, channels: int, decimation: int = 1,
            **registers: float) -> np.ndarray:
    """Run a capture and return the codes, shape (channels, samples); the setup goes through
    the bench's own guarded write (a duplicated CAN frame lands one register further)."""
    BoardClient(master).write_setup({**registers, "mode": mode, "capture_channels": channels,
                                     "capture_decimation": decimation,
                                     "capture_samples": samples})
    # START is a command, not a value: a verify-and-repeat could start a second capture
    master.write("capture_control", 1, verify=False)
    status = wait_capture(master)
    if status & Status.ERROR:
        raise RuntimeError(f"capture failed (capture_error {master.read('capture_error')})")
    n_ch = bin(channels).count("1")
    raw = master.upload(BOARD_MAP.item("capture_buffer").address, 2 * n_ch * samples)
    return np.frombuffer(raw, dtype="<i2").reshape(n_ch, samples).copy()


def board_seek_test(max_error_m_s: float = 0.02, tracks: int = 200) -> Callable:
    """A seek test on the board's seek mode: passes when |v_r - v_m| stays below
    ``max_error_m_s`` over the profile and 2 ms after it (a stable loop that follows)."""

    def seek_test(master: Master) -> SeekVerdict:
        lsb = float(master.read("id_vm_full_scale")) / 2 ** (int(master.read("id_adc_bits")) - 1)
        d = 10
        codes = capture(master, Mode.SEEK, 700, int(Channel.VM | Channel.VR), d,
                        seek_tracks=tracks)
        err = (codes[1].astype(float) - codes[0]) * lsb
        worst = float(np.max(np.abs(err)))
        passed = worst < max_error_m_s
        return SeekVerdict(passed, f"max |v_r - v_m| {worst * 1e3:.2f} mm/s "
                                   f"(limit {max_error_m_s * 1e3:g})",
                           {"max_error_mm_s": worst * 1e3})

    return seek_test


def image_crc(data: bytes) -> int:
    """The CRC-32 word an image carries (of everything before it)."""
    return zlib.crc32(data[:-4])

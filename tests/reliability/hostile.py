"""Decoders fed hostile input: each target takes bytes and must return or raise only its typed
error (never crash, never hang). Shared by tests/reliability/test_hostile_input.py
(hypothesis) and ``python -m tests.benchmarks.fuzz`` (1e5 seeded mutations)."""

from __future__ import annotations

import functools
import random
import tempfile
from collections.abc import Callable
from pathlib import Path

from bench.errors import UsageError
from design.errors import DesignError
from emulator.errors import EmulatorError
from protocol import XcpError, image, packets
from protocol.constants import PID_ERROR, PID_RESPONSE, Command, ErrorCode
from protocol.sxi import SxiDeframer, SxiFramer

_TMP = Path(tempfile.mkdtemp(prefix="fineseek-fuzz-"))


def _file(name: str, data: bytes) -> Path:
    path = _TMP / name
    path.write_bytes(data)
    return path


# -- targets: (seed inputs, call, typed errors) ------------------------------------------------

def master_decoders(data: bytes) -> None:
    """Every response decoder of the master on one packet."""
    for decode in (packets.decode_connect, packets.decode_comm_mode_info,
                   packets.decode_status, packets.decode_get_id, packets.decode_seed,
                   packets.decode_unlock, packets.decode_checksum, packets.decode_cal_page,
                   packets.decode_program_start):
        try:
            decode(data)
        except XcpError:
            pass


@functools.cache
def _slave():
    from emulator.board import slave_config
    from emulator.firmware import Firmware
    from protocol.slave_core import XcpSlave

    return XcpSlave(Firmware(), slave_config("canfd"))


def slave_commands(data: bytes) -> None:
    """Packets cut from ``data`` into the board's slave: only standard answers come back."""
    slave = _slave()
    slave.handle(bytes([Command.CONNECT, 0]))
    i = 0
    while i < len(data):
        n = data[i] % 12
        packet = data[i + 1:i + 1 + n]
        i += 1 + n
        for r in slave.handle(packet):
            if not r or r[0] not in (PID_RESPONSE, PID_ERROR):
                raise AssertionError(f"non-standard response {r.hex()}")
            if r[0] == PID_ERROR and r[1] not in set(ErrorCode):
                raise AssertionError(f"non-standard error code 0x{r[1]:02X}")


def sxi_frames(data: bytes) -> None:
    """Bytes into the SxI deframer: packets or recorded framing errors, never an exception."""
    deframer = SxiDeframer()
    for p in deframer.feed(data, 0.0):
        assert isinstance(p, bytes)
    deframer.feed(b"", 1.0)            # the inter-byte timeout passes


def coefficient_image(data: bytes) -> None:
    try:
        image.unpack(data)
    except image.ImageError:
        pass


def scenario_toml(data: bytes) -> None:
    from emulator.scenario import Scenario

    try:
        Scenario.load(_file("scenario.toml", data))
    except EmulatorError:
        pass


def design_toml(data: bytes) -> None:
    from design.config import DesignConfig

    try:
        DesignConfig.load(_file("design.toml", data))
    except DesignError:
        pass


def disturbance_json(data: bytes) -> None:
    from bench.commands.design import _load_disturbance

    try:
        _load_disturbance(_file("disturbance.json", data))
    except UsageError:
        pass


def summary_json(data: bytes) -> None:
    from bench.summary import read_summary

    try:
        read_summary(_file("summary.json", data))
    except UsageError:
        pass


def mcap_recording(data: bytes) -> None:
    from bench.recording import read_recording

    try:
        read_recording(_file("capture.mcap", data))
    except UsageError:
        pass


# -- valid seeds to mutate -----------------------------------------------------------------------

@functools.cache
def seeds() -> dict[str, list[bytes]]:
    from design.config import DEFAULT_CONFIG_PATH
    from emulator.factory import factory_controller
    from emulator.scenario import Scenario

    sc = Scenario.default()
    img = image.pack(factory_controller(_slave().backend.fmt, sc), 500_000)
    framer = SxiFramer()
    frames = b"".join(framer.encode(bytes([Command.CONNECT, 0])) for _ in range(3))
    default_toml = (Path(__import__("emulator").__file__).with_name("default_scenario.toml")
                    .read_bytes())
    return {
        "master_decoders": [bytes([0xFF, 0x1D, 0xC0, 8, 0, 8, 1, 1]), bytes([0xFE, 0x20])],
        "slave_commands": [bytes([2, 0xF6, 0, 3, 1, 0xF5, 4])],
        "sxi_frames": [frames],
        "coefficient_image": [img],
        "scenario_toml": [default_toml],
        "design_toml": [Path(DEFAULT_CONFIG_PATH).read_bytes()],
        "disturbance_json": [b'{"frequency_hz": [120, 240], "amplitude_m_s": [1e-3, 5e-4], '
                             b'"k_c": 1.6}'],
        "summary_json": [_valid_summary()],
        "mcap_recording": [_valid_mcap()],
    }


def _valid_summary() -> bytes:
    import json

    from bench.summary import build_summary

    try:
        return json.dumps(build_summary(outcome="PASS", software_version="0.1.0")).encode()
    except Exception:  # noqa: BLE001 - the contract may want more; fall back to a minimal one
        return b'{"outcome": "PASS"}'


def _valid_mcap() -> bytes:
    from bench.recording import Recording

    path = _TMP / "seed.mcap"
    with Recording(path) as rec:
        rec.add_metadata("board", {"board": "FS-DVD-EMU"})
        rec.add_log("flash.commit: boot record selects bank A")
        rec.add_attachment("coefficients.img", seeds_image())
    return path.read_bytes()


def seeds_image() -> bytes:
    from emulator.factory import factory_controller
    from emulator.scenario import Scenario

    return image.pack(factory_controller(_slave().backend.fmt, Scenario.default()), 500_000)


TARGETS: dict[str, Callable[[bytes], None]] = {
    "master_decoders": master_decoders,
    "slave_commands": slave_commands,
    "sxi_frames": sxi_frames,
    "coefficient_image": coefficient_image,
    "scenario_toml": scenario_toml,
    "design_toml": design_toml,
    "disturbance_json": disturbance_json,
    "summary_json": summary_json,
    "mcap_recording": mcap_recording,
}


def mutate(rng: random.Random, seed: bytes) -> bytes:
    """1-8 random edits of ``seed`` (flip, replace, insert, delete, truncate, splice)."""
    data = bytearray(seed)
    for _ in range(rng.randint(1, 8)):
        op = rng.randrange(6)
        pos = rng.randrange(len(data) + 1)
        if op == 0 and data:
            data[min(pos, len(data) - 1)] ^= 1 << rng.randrange(8)
        elif op == 1 and data:
            data[min(pos, len(data) - 1)] = rng.randrange(256)
        elif op == 2:
            data[pos:pos] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 8)))
        elif op == 3:
            del data[pos:pos + rng.randint(1, 16)]
        elif op == 4:
            del data[pos:]
        else:
            i = rng.randrange(len(data) + 1)
            data[pos:pos] = data[i:i + rng.randint(1, 32)]
    return bytes(data)


def random_case(rng: random.Random, target: str) -> bytes:
    if rng.random() < 0.2:
        return bytes(rng.randrange(256) for _ in range(rng.randint(0, 64)))
    return mutate(rng, rng.choice(seeds()[target]))


__all__ = ["TARGETS", "mutate", "random_case", "seeds"]

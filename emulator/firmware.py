"""The emulated board's firmware: an XCP slave backend serving the memory map
(:data:`protocol.memory_map.BOARD_MAP`) over the physics kernel (:class:`emulator.Drive`).

What it models (docs/board.md has the user's view):

* the identification block (board, firmware, converters, loop rate, DSP format, buffer size);
* control registers: ``mode``, ``rpm``, ``disk``, ``gain``, injection, seek, capture set-up;
  a capture starts when ``capture_control`` is written with START and runs in a worker thread
  in virtual time (N samples at decimation D simulate ``delay + 3(D-1) + (N-1)D + 1`` ticks),
  optionally paced to wall time; while it runs the board is busy: setup writes, calibration
  writes, page switches, programming and reads of the capture buffer answer ERR_CMD_BUSY,
  status reads are served;
* the calibration segment 0 with page 0 (RAM, the working coefficient image) and page 1 (the
  reference image the board booted, read only); the ECU page selects what the loop runs.
  At every capture start the loop (re)loads the ECU page's image if it changed; loading sets
  ``gain`` to the image's gain; an invalid image fails the capture (``capture_error`` =
  IMAGE_INVALID), the loop never runs a torn or corrupt image;
* flash banks A and B and the boot record (the commit marker), written only with the PGM
  commands after seed/key; sector erase, programming only of erased bytes, the banks in use
  cannot be erased; optionally kept in a file (``flash_file``,
  :class:`emulator.firmware_flash.FlashFile`) so that they outlive the process; the bytes of
  a PROGRAM block may be programmed as its packets arrive (:meth:`Firmware.stream_program`),
  so a cut in the middle of a block leaves it torn;
* boot: the bank the boot record selects if it holds a valid image, else the other valid
  bank, else the factory controller; PROGRAM_RESET reboots (the disk keeps turning).
"""

from __future__ import annotations

import hmac
import logging
import os
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from emulator.drive import Drive
from emulator.errors import EmulatorError
from emulator.factory import factory_controller
from emulator.firmware_capture import pack_buffer, warmup_ticks
from emulator.firmware_flash import FlashFile
from emulator.scenario import Scenario
from protocol import image
from protocol.constants import CalPageMode, Command, ErrorCode, IdType, Resource
from protocol.dsp_format import FixedPointController
from protocol.errors import XcpSlaveError
from protocol.memory_map import (
    BOARD_MAP,
    CAPTURE_WORDS,
    CaptureError,
    Control,
    ControllerSource,
    Item,
    MemoryMap,
    MemoryMapError,
    Mode,
    Segment,
    Status,
    parse_boot_record,
)
from protocol.seed_key import default_key_function
from protocol.slave_core import SlaveBackend

log = logging.getLogger(__name__)

BOARD_NAME = "FS-DVD-EMU"
FIRMWARE_VERSION = "fineseek-emu 1.0"
A2L_FILENAME = "fineseek_board"

#: physics chunk per kernel call while capturing (0.1 s virtual at 500 kHz); fixed, so the
#: noise realization of a capture does not depend on the host
CHUNK_TICKS = 50_000

_MODE_NAMES = {Mode.IDLE: "idle", Mode.REGULATE: "regulate", Mode.SEEK: "seek",
               Mode.INJECT: "inject", Mode.OPENLOOP: "openloop"}
_BUSY_COMMANDS = {Command.SET_CAL_PAGE, Command.COPY_CAL_PAGE, Command.PROGRAM_START,
                  Command.PROGRAM_RESET}


@dataclass(frozen=True)
class KeyPolicy:
    """Rate limiting of wrong keys.

    After a wrong key, GET_SEED for that resource answers
    ERR_RESOURCE_TEMPORARY_NOT_ACCESSIBLE for ``lockout_s * 2**(failures - 1)`` seconds
    (at most ``max_lockout_s``); a right key resets the count.
    """

    lockout_s: float = 0.5
    max_lockout_s: float = 60.0


def _slave_error(message: str, code: ErrorCode) -> XcpSlaveError:
    log.info("refused: %s (%s)", message, code.name)
    return XcpSlaveError(message, code)


class Firmware(SlaveBackend):
    """The board model behind :class:`protocol.slave_core.XcpSlave`.

    Parameters
    ----------
    scenario : Scenario, optional
        The drive (default: the built-in DVD 12X scenario).
    realtime : bool
        Pace captures to wall time (a capture of T virtual seconds takes T seconds).
    clock : callable, optional
        Monotonic wall clock, s (for key rate limiting and pacing; tests inject their own).
    key_policy : KeyPolicy, optional
        Wrong-key rate limiting.
    key_function : callable, optional
        ``(resource, seed) -> key``; default :data:`protocol.seed_key.default_key_function`
        (HMAC-SHA256 with the lab secret, 8 bytes), which the Master also uses by default.
    a2l_text : str, optional
        What GET_ID type 4 (ASAM-MC2 upload) returns; default: nothing (the type is refused).
    memory_map : MemoryMap, optional
        The layout to serve (default :data:`~protocol.memory_map.BOARD_MAP`; another one, e.g.
        read from an A2L file, must hold the same items and segments, the capture buffer as
        ``CAPTURE_WORDS`` int16 words).
    flash_file : str or Path, optional
        Keep the flash banks and the boot record in this file (created erased if missing):
        the board boots what it holds, and every erase and program reaches it at once.
        Default: flash in memory, erased at every start.

    Raises
    ------
    EmulatorError
        The scenario does not fit the board, or the flash file cannot be used
        (:class:`~emulator.firmware_flash.FlashFileError`).
    """

    def __init__(self, scenario: Scenario | None = None, *, realtime: bool = False,
                 clock: Callable[[], float] = time.monotonic,
                 key_policy: KeyPolicy | None = None,
                 key_function: Callable[[int, bytes], bytes] = default_key_function,
                 a2l_text: str | None = None, memory_map: MemoryMap | None = None,
                 flash_file: str | os.PathLike | None = None) -> None:
        self.scenario = scenario or Scenario.default()
        self.map: MemoryMap = memory_map or BOARD_MAP
        if self.map.item("capture_buffer").count != CAPTURE_WORDS:
            raise EmulatorError(f"the emulated board serves a capture buffer of {CAPTURE_WORDS} "
                                "int16 words only")
        self.cal_segment = int(self.map.segment("CAL").cal_segment or 0)
        self.realtime = realtime
        self._clock = clock
        self._key_policy = key_policy or KeyPolicy()
        self._key_function = key_function
        self._a2l = a2l_text
        self.drive = Drive(self.scenario)
        self.fmt = self.drive.fmt
        sc = self.scenario
        if float(sc.dsp.loop_rate_hz) != int(sc.dsp.loop_rate_hz):
            raise EmulatorError(f"loop rate {sc.dsp.loop_rate_hz} Hz is not a whole number")
        self.loop_rate_hz = int(sc.dsp.loop_rate_hz)
        self._lock = threading.RLock()
        self._memory: dict[str, bytearray | memoryview] = {
            s.name: bytearray(s.size) for s in self.map.segments}
        flash = [s for s in self.map.segments if s.kind == "FLASH"]
        self._flash = (FlashFile(flash_file, flash, self.map.version)
                       if flash_file is not None else None)
        for s in flash:
            if self._flash is not None:
                self._memory[s.name] = self._flash.view(s.name)
            else:
                self._memory[s.name][:] = b"\xff" * s.size
        self._pending: tuple[int, int] | None = None   # a PROGRAM block streamed so far
        self._factory_image = image.pack(factory_controller(self.fmt, sc), self.loop_rate_hz)
        self._seeds: dict[int, bytes] = {}
        self._failures: dict[int, int] = {}
        self._locked_until: dict[int, float] = {}
        self._worker: threading.Thread | None = None
        self._abort = threading.Event()
        self.boot_count = 0
        self._write_identification()
        self.boot()

    # ------------------------------------------------------------------------------------
    # registers

    def _seg_and_offset(self, item: Item) -> tuple[bytearray, int]:
        seg = self.map.segment(item.page)
        return self._memory[seg.name], item.address - seg.address

    def get(self, name: str) -> object:
        """The value of item ``name`` as the board holds it."""
        it = self.map.item(name)
        mem, off = self._seg_and_offset(it)
        return it.decode(bytes(mem[off:off + it.size]))

    def _set(self, name: str, value: object) -> None:
        """Set a register the board itself owns, by the same encoder (and rules) the master
        writes with: a value the map does not allow is a firmware bug, raised here."""
        it = self.map.item(name)
        mem, off = self._seg_and_offset(it)
        mem[off:off + it.size] = it.encode(value)

    def _set_from_scenario(self, values: dict[str, object]) -> None:
        """Set registers whose values come from the scenario; one the board's map does not
        allow (e.g. a disk speed outside the rpm register's limits) is the scenario's fault."""
        for name, value in values.items():
            try:
                self._set(name, value)
            except MemoryMapError as exc:
                raise EmulatorError(f"the scenario does not fit the board's registers: "
                                    f"{exc}") from None

    def _write_identification(self) -> None:
        sc, f = self.scenario, self.fmt
        values = {
            "id_board": BOARD_NAME, "id_firmware": FIRMWARE_VERSION,
            "id_layout_version": self.map.version, "id_image_version": image.IMAGE_VERSION,
            "id_adc_bits": sc.adc.bits, "id_dac_bits": f.dac_bits,
            "id_delay_ticks": sc.dsp.delay_ticks, "id_vm_full_scale": sc.adc.vm_full_scale_m_s,
            "id_uf_full_scale": sc.adc.uf_full_scale_v, "id_loop_rate": self.loop_rate_hz,
            "id_track_pitch": sc.track_pitch_m, "id_capture_words": CAPTURE_WORDS,
            "id_format_name": f.name, "id_coef_bits": f.coef_bits, "id_coef_frac": f.coef_frac,
            "id_shift_min": f.shift_min, "id_shift_max": f.shift_max,
            "id_max_sections": f.max_sections, "id_gain_frac": f.gain_frac,
            "id_signal_frac": f.signal_frac, "id_acc_bits": f.acc_bits,
        }
        self._set_from_scenario(values)

    def _reset_parameters(self) -> None:
        sc = self.scenario
        defaults = {
            "mode": Mode.IDLE, "disk": self.drive.disk, "rpm": round(self.drive.rpm),
            "injection_frequency": 0.0, "injection_amplitude": 0.0, "openloop_amplitude": 0.0,
            "seek_tracks": sc.seek.tracks,
            "seek_peak_velocity": sc.seek.peak_velocity_mm_s * 1e-3,
            "capture_channels": 0b0011, "capture_decimation": 1, "capture_samples": 1000,
            "capture_delay": 0, "capture_control": Control.NONE,
        }
        self._memory["PARAM"][:] = bytes(len(self._memory["PARAM"]))
        self._memory["STATUS"][:] = bytes(len(self._memory["STATUS"]))
        self._set_from_scenario(defaults)

    # ------------------------------------------------------------------------------------
    # boot, images, calibration pages

    def _bank_image(self, bank: int) -> bytes:
        name = "FLASH_A" if bank == ControllerSource.BANK_A else "FLASH_B"
        return bytes(self._memory[name])

    def _valid(self, data: bytes) -> image.CoefficientImage | None:
        try:
            return image.unpack(data, self.fmt, self.loop_rate_hz)
        except image.ImageError:
            return None

    def selected_bank(self) -> int | None:
        """The bank the boot record selects, or None if the record is erased or corrupt."""
        rec = parse_boot_record(bytes(self._memory["BOOT"][:16]))
        return None if rec is None else rec[0]

    def boot(self) -> None:
        """Boot: choose the reference image by the boot rule, reset registers and pages."""
        with self._lock:
            self._abort.set()
            if self._worker is not None:
                self._worker.join()
            self._abort.clear()
            self.boot_count += 1
            preferred = ControllerSource(self.selected_bank() or ControllerSource.BANK_A)
            other = (ControllerSource.BANK_B if preferred == ControllerSource.BANK_A
                     else ControllerSource.BANK_A)
            source, ref = ControllerSource.FACTORY, self._factory_image
            for bank in (preferred, other):
                data = self._bank_image(bank)
                if self._valid(data) is not None:
                    source, ref = ControllerSource(bank), data[:image.image_size(self.fmt)]
                    break
                if bank == preferred and self.selected_bank() is not None:
                    log.warning("boot: bank %s selected but invalid, falling back", bank.name)
            self.boot_source = source
            self._reference = ref
            cal = self._memory["CAL"]
            cal[:] = bytes(len(cal))
            cal[:len(ref)] = ref
            self._ecu_page = 0
            self._xcp_page = 0
            self._reset_parameters()
            loaded = self._valid(ref)
            assert loaded is not None  # the factory image is valid by construction
            self._load(loaded, ControllerSource.RAM, ref)  # the loop runs page 0, a copy
            self._set("boot_source", source)
            self._set("boot_count", self.boot_count)
            log.info("boot #%d from %s (image CRC 0x%08X)", self.boot_count, source.name,
                     loaded.crc32)

    def _load(self, img: image.CoefficientImage, source: ControllerSource, data: bytes) -> None:
        self.drive.set_controller(img.controller)
        self._loaded_bytes = bytes(data[:image.image_size(self.fmt)])
        self._set("gain", img.controller.gain)
        self._set("controller_source", source)
        self._set("controller_crc", img.crc32)

    def _ecu_image(self) -> tuple[bytes, ControllerSource]:
        if self._ecu_page == 1:
            return self._reference, self.boot_source
        return bytes(self._memory["CAL"]), ControllerSource.RAM

    def _reload_controller(self) -> bool:
        """Load the ECU page's image if it changed; False if it is not valid."""
        data, source = self._ecu_image()
        size = image.image_size(self.fmt)
        if data[:size] == self._loaded_bytes and self.get("controller_source") == source:
            self.drive.set_gain(int(self.get("gain")))
            return True
        img = self._valid(data)
        if img is None:
            log.warning("capture refused: %s", image.validate(data, self.fmt, self.loop_rate_hz))
            return False
        self._load(img, source, data)
        log.info("loaded controller from %s (CRC 0x%08X, gain %d)", source.name, img.crc32,
                 img.controller.gain)
        return True

    @property
    def busy_capturing(self) -> bool:
        return self._worker is not None and self._worker.is_alive()

    def _require_idle(self, what: str) -> None:
        if self.busy_capturing:
            raise _slave_error(f"{what}: a capture is running", ErrorCode.ERR_CMD_BUSY)

    # ------------------------------------------------------------------------------------
    # SlaveBackend: memory

    def _segment(self, address: int, n: int) -> Segment:
        seg = self.map.segment_at(address, max(n, 1))
        if seg is None:
            raise _slave_error(f"0x{address:08X}+{n} is outside every segment",
                               ErrorCode.ERR_OUT_OF_RANGE)
        return seg

    def read(self, address: int, n: int) -> bytes:
        seg = self._segment(address, n)
        off = address - seg.address
        with self._lock:
            if seg.name == "CAPTURE":
                self._require_idle("capture buffer read")
            if seg.name == "STATUS":
                self._refresh_status()
            if seg.name == "CAL" and self._xcp_page == 1:
                ref = self._reference.ljust(seg.size, b"\xff")
                return ref[off:off + n]
            return bytes(self._memory[seg.name][off:off + n])

    def _refresh_status(self) -> None:
        self._set("board_time", self.drive.time_s)
        status = Status(int(self.get("capture_status")))
        if self.busy_capturing:
            status |= Status.BUSY
        self._set("capture_status", status)

    def write(self, address: int, data: bytes) -> None:
        seg = self._segment(address, len(data))
        if seg.access != "RW":
            how = "only through PROGRAM" if seg.kind == "FLASH" else "read only"
            raise _slave_error(f"{seg.name} is {how}", ErrorCode.ERR_WRITE_PROTECTED)
        with self._lock:
            if seg.name == "CAL":
                self._require_idle("calibration write")
                if self._xcp_page == 1:
                    raise _slave_error("calibration page 1 (reference) is read only",
                                       ErrorCode.ERR_WRITE_PROTECTED)
                off = address - seg.address
                self._memory["CAL"][off:off + len(data)] = data
                return
            self._write_parameters(seg, address, bytes(data))

    def _write_parameters(self, seg: Segment, address: int, data: bytes) -> None:
        self._require_idle("parameter write")
        items = self.map.items_in(address, len(data))
        if not items:
            raise _slave_error(f"0x{address:08X}+{len(data)} holds no parameter",
                               ErrorCode.ERR_OUT_OF_RANGE)
        mem = bytearray(self._memory[seg.name])
        off = address - seg.address
        mem[off:off + len(data)] = data
        new: dict[str, object] = {}
        for it in items:
            if it.address < address or it.end > address + len(data):
                raise _slave_error(f"write covers part of {it.name}; write whole items",
                                   ErrorCode.ERR_OUT_OF_RANGE)
            a = it.address - seg.address
            value = it.decode(bytes(mem[a:a + it.size]))
            try:
                it.check(value)
            except MemoryMapError as exc:  # limits, enumeration, NaN
                raise _slave_error(str(exc), ErrorCode.ERR_OUT_OF_RANGE) from None
            new[it.name] = value
        # everything checked: apply the side effects, then commit the bytes
        if "rpm" in new:
            self.drive.set_rpm(float(new["rpm"]))
        if "disk" in new:
            self.drive.set_disk(int(new["disk"]))
        if "gain" in new:
            self.drive.set_gain(int(new["gain"]))
        start = new.pop("capture_control", None) == Control.START
        self._memory[seg.name][:] = mem  # capture_control keeps the last command (read back)
        if start:
            self._start_capture()

    # ------------------------------------------------------------------------------------
    # captures

    def _capture_setup(self) -> dict | str:
        """The capture's parameters, or why it cannot start."""
        mask = int(self.get("capture_channels"))
        n = int(self.get("capture_samples"))
        d = int(self.get("capture_decimation"))
        channels = bin(mask).count("1")
        if channels * n > CAPTURE_WORDS:
            return f"{channels} channels x {n} samples exceed the {CAPTURE_WORDS}-word buffer"
        mode = Mode(int(self.get("mode")))
        kw: dict = {}
        nyquist = self.loop_rate_hz / 2
        if mode in (Mode.INJECT, Mode.OPENLOOP):
            f = float(self.get("injection_frequency"))
            if not 0 < f < nyquist:
                return f"injection_frequency {f:g} Hz must be in (0, {nyquist:g})"
            kw["injection_hz"] = f
            if mode == Mode.INJECT:
                kw["injection_m_s"] = float(self.get("injection_amplitude"))
            else:
                kw["injection_v"] = float(self.get("openloop_amplitude"))
        if mode == Mode.SEEK:
            tracks = int(self.get("seek_tracks"))
            peak = float(self.get("seek_peak_velocity"))
            if tracks == 0:
                return "seek_tracks is 0"
            if peak < 0 or (0 < peak < 1e-4):
                return f"seek_peak_velocity {peak:g} m/s is below 0.1 mm/s"
            kw["tracks"] = tracks
            kw["peak"] = peak
        total = int(self.get("capture_delay")) + warmup_ticks(d) + (n - 1) * d + 1
        return {"mode": mode, "mask": mask, "samples": n, "decimation": d, "kw": kw,
                "delay": int(self.get("capture_delay")), "total": total}

    def _fail(self, error: CaptureError) -> None:
        self._set("capture_error", error)
        self._set("capture_status", Status.ERROR)
        self._set("capture_valid", 0)

    def _start_capture(self) -> None:
        setup = self._capture_setup()
        if isinstance(setup, str):
            log.warning("capture set-up refused: %s", setup)
            self._fail(CaptureError.SETUP)
            return
        if not self._reload_controller():
            self._fail(CaptureError.IMAGE_INVALID)
            return
        self._set("capture_error", CaptureError.NONE)
        self._set("capture_status", Status.BUSY)
        self._set("capture_valid", 0)
        log.info("capture: %s, %d samples x D=%d, channels 0x%X, %d ticks", setup["mode"].name,
                 setup["samples"], setup["decimation"], setup["mask"], setup["total"])
        self._worker = threading.Thread(target=self._run_capture, args=(setup,),
                                        name="board-capture", daemon=True)
        self._worker.start()

    def _run_capture(self, setup: dict) -> None:
        try:
            buffer, t0 = self._simulate(setup)
        except Exception:
            log.exception("capture failed in the physics model")
            with self._lock:
                self._fail(CaptureError.INTERNAL)
            return
        if buffer is None:
            return  # aborted by a reboot
        with self._lock:
            self._memory["CAPTURE"][:len(buffer)] = buffer
            self._set("capture_valid", setup["samples"])
            self._set("capture_rate", self.loop_rate_hz / setup["decimation"])
            self._set("capture_time", t0)
            self._set("capture_count", int(self.get("capture_count")) + 1)
            self._set("capture_status", Status.DONE)
        log.info("capture done: %d samples at t = %.6f s", setup["samples"], t0)

    def _simulate(self, setup: dict) -> tuple[bytes | None, float]:
        drive, mode = self.drive, _MODE_NAMES[setup["mode"]]
        kw = dict(setup["kw"])
        peak = kw.pop("peak", 0.0)
        if setup["mode"] == Mode.SEEK and peak > 0:
            # the board's profile generator: the scenario's raised cosine at this peak velocity
            drive.scenario = self.scenario.replace(seek={"peak_velocity_mm_s": peak * 1e3})
        wall0, tick0 = self._clock(), drive.ticks
        delay = setup["delay"]
        first = True
        # trigger delay: the loop runs unrecorded (a seek starts at the first recorded tick)
        for n in _chunks(delay):
            extra = {k: v for k, v in kw.items() if k != "tracks"}
            drive.run(n, mode if mode != "seek" else "regulate", record=False, **extra)
            if not self._pace(wall0, tick0):
                return None, 0.0
        parts: dict[str, list[np.ndarray]] = {"vm": [], "uf": [], "vr": [], "inj": []}
        start_s = drive.time_s
        for n in _chunks(setup["total"] - delay):
            args = dict(kw)
            if not first:
                args.pop("tracks", None)
            cap = drive.run(n, mode, **args)
            first = False
            for name in parts:
                parts[name].append(cap.codes[name])
            if not self._pace(wall0, tick0):
                return None, 0.0
        drive.scenario = self.scenario
        codes = {k: np.concatenate(v) for k, v in parts.items()}
        d = setup["decimation"]
        buffer = pack_buffer(codes, setup["mask"], d, setup["samples"], self.fmt.signal_frac)
        t0 = start_s + warmup_ticks(d) * self.scenario.tick_s
        return buffer, t0

    def _pace(self, wall0: float, tick0: int) -> bool:
        """Sleep until wall time catches up with virtual time (realtime); False if aborted."""
        if self._abort.is_set():
            return False
        if self.realtime:
            due = wall0 + (self.drive.ticks - tick0) * self.scenario.tick_s
            while (wait := due - self._clock()) > 0:
                if self._abort.wait(min(wait, 0.05)):
                    return False
        return True

    def wait_idle(self, timeout: float | None = None) -> bool:
        """Wait for a running capture to finish; True if the board is idle."""
        worker = self._worker
        if worker is not None:
            worker.join(timeout)
        return not self.busy_capturing

    def close(self) -> None:
        """Abort a running capture and wait for the worker; release the flash file (its
        contents stay readable here as a copy)."""
        self._abort.set()
        if self._worker is not None:
            self._worker.join()
        with self._lock:
            if self._flash is not None:
                self._memory.update(self._flash.close())
                self._flash = None

    @property
    def flash_file(self) -> str | None:
        """Where the flash is kept (None: in memory only)."""
        return str(self._flash.path) if self._flash is not None else None

    def _flash_written(self) -> None:
        if self._flash is not None:
            self._flash.flush()

    # ------------------------------------------------------------------------------------
    # SlaveBackend: seed and key

    def get_seed(self, resource: Resource) -> bytes:
        r = int(resource)
        now = self._clock()
        until = self._locked_until.get(r, 0.0)
        if now < until:
            raise _slave_error(f"{Resource(r).name}: wrong key, locked for {until - now:.2f} s",
                               ErrorCode.ERR_RESOURCE_TEMPORARY_NOT_ACCESSIBLE)
        seed = secrets.token_bytes(8)
        self._seeds[r] = seed
        return seed

    def unlock(self, resource: Resource, key: bytes) -> bool:
        r = int(resource)
        seed = self._seeds.pop(r, None)
        if seed is not None and hmac.compare_digest(bytes(key), self._key_function(r, seed)):
            self._failures[r] = 0
            log.info("%s unlocked", Resource(r).name)
            return True
        fails = self._failures.get(r, 0) + 1
        self._failures[r] = fails
        p = self._key_policy
        lock = min(p.lockout_s * 2 ** (fails - 1), p.max_lockout_s)
        self._locked_until[r] = self._clock() + lock
        log.warning("wrong key for %s (%d in a row): seeds refused for %.2f s",
                    Resource(r).name, fails, lock)
        return False

    # ------------------------------------------------------------------------------------
    # SlaveBackend: calibration pages

    def _check_page(self, segment: int, page: int) -> None:
        if segment != self.cal_segment:
            raise _slave_error(f"no calibration segment {segment}", ErrorCode.ERR_SEGMENT_NOT_VALID)
        if page not in (0, 1):
            raise _slave_error(f"segment {segment} has no page {page}",
                               ErrorCode.ERR_PAGE_NOT_VALID)

    def set_cal_page(self, mode: CalPageMode, segment: int, page: int) -> None:
        mode = CalPageMode(int(mode))
        if not mode & (CalPageMode.ECU | CalPageMode.XCP):
            raise _slave_error(f"SET_CAL_PAGE mode 0x{int(mode):02X}", ErrorCode.ERR_MODE_NOT_VALID)
        if mode & CalPageMode.ALL:
            segment = self.cal_segment
        self._check_page(segment, page)
        with self._lock:
            self._require_idle("SET_CAL_PAGE")
            if mode & CalPageMode.ECU:
                self._ecu_page = page
                self._reload_controller()
            if mode & CalPageMode.XCP:
                self._xcp_page = page
        log.info("calibration page %d selected for %s", page, mode)

    def get_cal_page(self, mode: CalPageMode, segment: int) -> int:
        self._check_page(segment, 0)
        mode = int(mode)
        if mode == CalPageMode.ECU:
            return self._ecu_page
        if mode == CalPageMode.XCP:
            return self._xcp_page
        raise _slave_error(f"GET_CAL_PAGE mode 0x{mode:02X}", ErrorCode.ERR_MODE_NOT_VALID)

    def copy_cal_page(self, source_segment: int, source_page: int, dest_segment: int,
                      dest_page: int) -> None:
        self._check_page(source_segment, source_page)
        self._check_page(dest_segment, dest_page)
        if dest_page == 1:
            raise _slave_error("page 1 is the flash reference: program a bank instead",
                               ErrorCode.ERR_WRITE_PROTECTED)
        with self._lock:
            self._require_idle("COPY_CAL_PAGE")
            if source_page == 1:
                cal = self._memory["CAL"]
                cal[:] = bytes(len(cal))
                cal[:len(self._reference)] = self._reference
        log.info("calibration page %d copied to page %d", source_page, dest_page)

    # ------------------------------------------------------------------------------------
    # SlaveBackend: programming

    def _protected_banks(self) -> set[str]:
        names = {ControllerSource.BANK_A: "FLASH_A", ControllerSource.BANK_B: "FLASH_B"}
        out = set()
        if self.boot_source in names:
            out.add(names[self.boot_source])
        sel = self.selected_bank()
        if sel in names and self._valid(self._bank_image(sel)) is not None:
            out.add(names[sel])
        return out

    def _flash_segment(self, address: int, length: int) -> Segment:
        seg = self.map.segment_at(address, max(length, 1))
        if seg is None or seg.kind != "FLASH":
            raise _slave_error(f"0x{address:08X}+{length} is not flash memory",
                               ErrorCode.ERR_OUT_OF_RANGE)
        return seg

    def program_start(self) -> None:
        with self._lock:
            self._require_idle("PROGRAM_START")
        log.info("programming session started")

    def program_clear(self, address: int, length: int) -> None:
        seg = self._flash_segment(address, length)
        off = address - seg.address
        if off % seg.sector_size or length % seg.sector_size or length == 0:
            raise _slave_error(f"erase 0x{address:08X}+{length}: whole {seg.sector_size}-byte "
                               "sectors only", ErrorCode.ERR_OUT_OF_RANGE)
        with self._lock:
            if seg.name in self._protected_banks():
                raise _slave_error(f"{seg.name} is the bank in use: it is never erased",
                                   ErrorCode.ERR_ACCESS_DENIED)
            self._pending = None
            self._memory[seg.name][off:off + length] = b"\xff" * length
            self._flash_written()
        log.info("erased %s (0x%08X, %d bytes)", seg.name, address, length)

    def _program_bytes(self, address: int, data: bytes, skip: int) -> None:
        """Program ``data`` at ``address``; its first ``skip`` bytes are in flash already
        (streamed as the block arrived) and must hold exactly those bytes."""
        seg = self._flash_segment(address, len(data))
        off = address - seg.address
        if seg.name in self._protected_banks():
            raise _slave_error(f"{seg.name} is the bank in use: it is never reprogrammed",
                               ErrorCode.ERR_ACCESS_DENIED)
        mem = self._memory[seg.name]
        if bytes(mem[off:off + skip]) != data[:skip]:
            raise _slave_error(f"{seg.name} 0x{address:08X}+{skip} does not hold the block's "
                               "first packets", ErrorCode.ERR_SEQUENCE)
        rest = slice(off + skip, off + len(data))
        if any(b != 0xFF for b in mem[rest]):
            raise _slave_error(f"{seg.name} 0x{address + skip:08X}+{len(data) - skip} is not "
                               "erased", ErrorCode.ERR_SEQUENCE)
        mem[rest] = data[skip:]
        self._flash_written()

    def program(self, address: int, data: bytes) -> None:
        with self._lock:
            pending, self._pending = self._pending, None
            skip = pending[1] if pending is not None and pending[0] == address else 0
            self._program_bytes(address, bytes(data), min(skip, len(data)))
        log.debug("programmed 0x%08X+%d", address, len(data))

    def stream_program(self, address: int, received: bytes) -> None:
        """Program the bytes of an open PROGRAM block received so far (``received``, from
        ``address``), as a flash driver does as the packets arrive: a cut before the block
        ends leaves them written. The block's :meth:`program` call then writes the rest."""
        with self._lock:
            pending = self._pending
            done = pending[1] if pending is not None and pending[0] == address else 0
            self._pending = None
            self._program_bytes(address, bytes(received), min(done, len(received)))
            self._pending = (address, len(received))

    def end_stream(self) -> None:
        """The streamed block ended (completed or aborted): what it wrote stays."""
        self._pending = None

    def program_reset(self) -> None:
        log.info("PROGRAM_RESET: rebooting")
        self.boot()

    # ------------------------------------------------------------------------------------
    # SlaveBackend: status, identification

    def busy(self, command: Command) -> bool:
        return command in _BUSY_COMMANDS and self.busy_capturing

    def identification(self, id_type: int) -> bytes | None:
        if id_type == IdType.ASCII:
            return f"{BOARD_NAME} {FIRMWARE_VERSION} {self.fmt.name}".encode("ascii")
        if id_type == IdType.ASAM_MC2_FILENAME:
            return A2L_FILENAME.encode("ascii")
        if id_type == IdType.ASAM_MC2_UPLOAD and self._a2l is not None:
            return self._a2l.encode("ascii")
        return None

    # ------------------------------------------------------------------------------------
    # direct access for tests and tools (not over XCP)

    def controller(self) -> FixedPointController:
        """The controller the loop runs now."""
        return self.drive.controller


def _chunks(total: int) -> list[int]:
    full, rest = divmod(int(total), CHUNK_TICKS)
    return [CHUNK_TICKS] * full + ([rest] if rest else [])


__all__ = ["BOARD_NAME", "FIRMWARE_VERSION", "Firmware", "KeyPolicy"]

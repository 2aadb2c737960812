"""What the bench does to a board, expressed in the board's memory map: identify it, read back
the controller it runs, set the loop up, run a capture and upload it, load a working image.

Everything goes through :class:`protocol.Master` by item name; the same code drives the
embedded emulated board and a real board that serves the same map.
"""

from __future__ import annotations

import logging
import time
import zlib
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from bench.errors import LinkError, UsageError
from boardspec import BoardFormat, BoardIdentity

if TYPE_CHECKING:  # numpy is imported by the commands that need it, not by `--help`
    import numpy as np

log = logging.getLogger(__name__)

#: Registers whose writes are commands (START), not values: never read back and rewritten.
COMMAND_REGISTERS = frozenset({"capture_control"})

Progress = Callable[[int, int], None]


@contextmanager
def restoring(undo: Callable[[], None], what: str) -> Iterator[None]:
    """Run ``undo`` when the block ends. After an exception (a link fault, Ctrl-C) ``undo`` is
    still tried, but a failure of it is logged, never raised: the original exception is what
    the operator must see."""
    try:
        yield
    except BaseException:
        try:
            undo()
        except Exception as exc:  # the link may be what failed; keep the first error
            log.warning("could not %s after the interruption: %s", what, exc)
        raise
    undo()

CHANNELS = ("vm", "uf", "vr", "inj")
MODES = ("idle", "regulate", "seek", "inject", "openloop")

def capture_may_repeat(error: BaseException) -> bool:
    """Whether a capture that failed with ``error`` is worth running again from its set-up.

    Yes after a timeout, a damaged or unverifiable answer, a refusal a damaged frame explains
    (a frame of a block lost, duplicated or truncated, or its SET_MTA cut short so that it
    went to another address: ERR_SEQUENCE, ERR_CMD_SYNTAX, ERR_OUT_OF_RANGE), or the board's
    own capture failing or not finishing (a damaged set-up); no when the link is gone (SYNCH
    unanswered, the port closed) or the board refuses the request itself.
    """
    # imported here: the protocol package loads numpy, which `fineseek --help` does not need
    from protocol.constants import ErrorCode
    from protocol.errors import (
        XcpFramingError,
        XcpLinkLostError,
        XcpPacketError,
        XcpResponseError,
        XcpTimeoutError,
        XcpTransportError,
        XcpVerifyError,
    )

    if isinstance(error, XcpLinkLostError | XcpTransportError):
        return False
    if isinstance(error, XcpTimeoutError | XcpPacketError | XcpFramingError | XcpVerifyError):
        return True
    if isinstance(error, XcpResponseError):
        return error.code in (ErrorCode.ERR_SEQUENCE, ErrorCode.ERR_CMD_SYNTAX,
                              ErrorCode.ERR_OUT_OF_RANGE)
    return isinstance(error, LinkError)


def read_identity(read: Callable[[str], Any]) -> BoardIdentity:
    """Read the board's identification block (the ``id_*`` items of its memory map).

    :meth:`BoardClient.identify` reads it once and keeps it for the connection; the flash
    procedure is handed the same object.

    Parameters
    ----------
    read : callable
        ``read(item_name) -> value``, e.g. a connected ``protocol.Master.read``.

    Returns
    -------
    boardspec.BoardIdentity
    """
    r = read
    fmt = BoardFormat(
        name=str(r("id_format_name")), coef_bits=int(r("id_coef_bits")),
        coef_frac=int(r("id_coef_frac")), shift_min=int(r("id_shift_min")),
        shift_max=int(r("id_shift_max")), max_sections=int(r("id_max_sections")),
        gain_frac=int(r("id_gain_frac")), signal_frac=int(r("id_signal_frac")),
        acc_bits=int(r("id_acc_bits")), dac_bits=int(r("id_dac_bits")),
        adc_bits=int(r("id_adc_bits")), vm_full_scale_m_s=float(r("id_vm_full_scale")),
        uf_full_scale_v=float(r("id_uf_full_scale")), loop_rate_hz=float(r("id_loop_rate")),
        delay_ticks=int(r("id_delay_ticks")))
    ident = BoardIdentity(
        board=str(r("id_board")), firmware=str(r("id_firmware")),
        track_pitch_m=float(r("id_track_pitch")), capture_words=int(r("id_capture_words")),
        layout_version=int(r("id_layout_version")), image_version=int(r("id_image_version")),
        format=fmt)
    log.info("board %s, firmware %s, %s at %.0f Hz", ident.board, ident.firmware, fmt.name,
             fmt.loop_rate_hz)
    return ident


@dataclass
class BoardCapture:
    """One capture uploaded from the board.

    Attributes
    ----------
    codes : dict of str to ndarray of int16
        Raw codes per channel (``vm``, ``uf``, ``vr``, ``inj``), exactly as uploaded.
    lsb : dict of str to float
        Scaling per channel: m/s per code (vm, vr, inj), V per code (uf).
    units : dict of str to str
    rate_hz : float
        Sample rate after the board's decimation.
    settings : dict
        Mode, rpm, disk, decimation, delay, injection and seek set-up of the capture.
    board_time_s : float
        Board time of the first sample.
    crc32 : int
        CRC-32 of the uploaded buffer (for the recording; the upload itself is verified with
        the board's BUILD_CHECKSUM).
    """

    codes: dict[str, np.ndarray]
    lsb: dict[str, float]
    units: dict[str, str]
    rate_hz: float
    settings: dict[str, Any]
    board_time_s: float
    crc32: int
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def start_s(self) -> float:
        """Board time of the first sample, s (for recordings)."""
        return self.board_time_s

    @property
    def mode(self) -> str:
        return str(self.settings.get("mode", ""))

    @property
    def meta(self) -> dict[str, Any]:
        return {**self.settings, "crc32": self.crc32, **self.extra}

    def si(self, channel: str) -> np.ndarray:
        """Channel in SI units (m/s or V)."""
        return self.codes[channel].astype(float) * self.lsb[channel]

    @property
    def vm(self) -> np.ndarray:
        return self.si("vm")

    @property
    def uf(self) -> np.ndarray:
        return self.si("uf")

    @property
    def n_samples(self) -> int:
        return int(next(iter(self.codes.values())).shape[0])


@dataclass(frozen=True)
class RunningController:
    """The controller read back from the board."""

    controller: Any          # protocol.dsp_format.FixedPointController, in the board's format
    image: bytes
    crc32: int               # the image's own CRC-32 field (what controller_crc reports)
    source: str              # FACTORY, RAM, BANK_A, BANK_B
    ecu_page: int
    loop_rate_hz: float


class BoardClient:
    """High-level board operations over a connected :class:`protocol.Master`.

    Parameters
    ----------
    master : protocol.Master
        Connected, with the board's memory map.
    capture_timeout_s : float
        Extra wall time allowed for a capture beyond its board time.
    """

    def __init__(self, master, capture_timeout_s: float = 30.0) -> None:
        self.master = master
        self.capture_timeout_s = capture_timeout_s
        self._identity: BoardIdentity | None = None
        #: the board time last seen, s: the board_time register at identification, then the
        #: end of each capture (None before); recordings are stamped with it
        self.board_time_s: float | None = None

    @property
    def memory_map(self):
        """The connected board's memory map (the master's; the emulated board's when the
        master was given none)."""
        from protocol.memory_map import BOARD_MAP

        return self.master.memory_map if self.master.memory_map is not None else BOARD_MAP

    # -- reading -----------------------------------------------------------------------------
    def read_volatile(self, name: str) -> Any:
        """Read a status item that the board may change at any moment (a capture's status,
        counters): two unverified reads that agree. A checksum over a value that changes
        between the upload and BUILD_CHECKSUM cannot verify it; two identical reads in a row
        can, against a corrupted frame, while a real change only costs another pair."""
        item = self.memory_map.item(name)
        for _ in range(8):
            a = self.master.upload(item.address, item.size, verify=False)
            b = self.master.upload(item.address, item.size, verify=False)
            if a == b:
                return item.decode(a)
        raise LinkError(f"{name} does not read back the same twice in a row")

    # -- identification --------------------------------------------------------------------
    def identify(self) -> BoardIdentity:
        """The board's identification (:func:`read_identity`), read once for the connection."""
        if self._identity is None:
            self._identity = read_identity(self.master.read)
            self.board_time_s = float(self.read_volatile("board_time"))
        return self._identity

    def status(self) -> dict[str, Any]:
        """Status registers, with enumerations by name."""
        from protocol.memory_map import ControllerSource, Status

        names = ["capture_status", "capture_error", "controller_source", "boot_source",
                 "capture_count", "controller_crc", "boot_count", "board_time"]
        values = {n: self.read_volatile(n) for n in names}
        values["controller_source"] = ControllerSource(values["controller_source"]).name
        values["boot_source"] = ControllerSource(values["boot_source"]).name
        values["capture_status"] = str(Status(values["capture_status"]))
        values["active_bank"] = self.selected_bank()
        return values

    def selected_bank(self) -> str | None:
        """The bank the boot record selects (``BANK_A``/``BANK_B``), None if it is erased."""
        from protocol.memory_map import BOOT_RECORD_SIZE, parse_boot_record

        seg = self.memory_map.segment("BOOT")
        rec = parse_boot_record(self.master.upload(seg.address, BOOT_RECORD_SIZE))
        return None if rec is None else ("BANK_A" if rec[0] == 1 else "BANK_B")

    # -- controller ------------------------------------------------------------------------
    def read_image(self, page: int | None = None) -> bytes:
        """Upload the coefficient image on calibration page ``page`` (default: the page the
        loop runs), verified with BUILD_CHECKSUM."""
        from protocol import CalPageMode, image

        m = self.master
        fmt = self.identify().format
        seg = self.memory_map.segment("CAL")
        if page is None:
            page = m.get_cal_page(CalPageMode.ECU, seg.cal_segment)
        xcp_page = m.get_cal_page(CalPageMode.XCP, seg.cal_segment)
        if xcp_page == page:
            return m.verified_upload(seg.address, image.image_size(fmt))
        m.set_cal_page(CalPageMode.XCP, seg.cal_segment, page)
        with restoring(lambda: m.set_cal_page(CalPageMode.XCP, seg.cal_segment, xcp_page),
                       "restore the XCP calibration page"):
            return m.verified_upload(seg.address, image.image_size(fmt))

    def running_controller(self) -> RunningController:
        """Read the controller the loop runs back from the board and decode it (never
        assumed): the ECU page's image, checked against the board's ``controller_crc``."""
        from protocol import CalPageMode, image
        from protocol.memory_map import ControllerSource

        ident = self.identify()
        seg = self.memory_map.segment("CAL")
        page = self.master.get_cal_page(CalPageMode.ECU, seg.cal_segment)
        data = self.read_image(page)
        try:
            img = image.unpack(data, expected_format=ident.format,
                               expected_loop_rate_hz=ident.loop_rate_hz)
        except image.ImageError as exc:  # the data came from the board: a board error
            raise LinkError(f"the board's calibration page {page} holds no valid image: "
                            f"{exc}") from None
        crc = int(img.crc32)
        running = int(self.master.read("controller_crc"))
        if running != crc:
            log.warning("page %d image CRC %08X differs from the running controller's %08X "
                        "(loaded at the next capture)", page, crc, running)
        source = ControllerSource(self.master.read("controller_source")).name
        return RunningController(img.controller, data, crc, source, page,
                                 float(img.loop_rate_hz))

    def load_working_image(self, data: bytes, progress: Progress | None = None) -> None:
        """Download an image to the RAM working page (page 0) and make the loop run it.

        The download is verified end to end (BUILD_CHECKSUM against zlib's CRC-32); the loop
        loads it at the next capture start.
        """
        from protocol import CalPageMode

        m = self.master
        seg = self.memory_map.segment("CAL")
        if m.get_cal_page(CalPageMode.XCP, seg.cal_segment) != 0:
            m.set_cal_page(CalPageMode.XCP, seg.cal_segment, 0)
        m.verified_download(seg.address, data, progress=progress)
        m.set_cal_page(CalPageMode.ECU, seg.cal_segment, 0)
        log.info("working page loaded (%d bytes, CRC-32 %08X)", len(data), zlib.crc32(data))

    def restore_reference_page(self) -> None:
        """Copy the booted reference image back onto the working page (undo a RAM trial)."""
        from protocol import CalPageMode

        s = self.memory_map.segment("CAL").cal_segment
        self.master.copy_cal_page(s, 1, s, 0)
        self.master.set_cal_page(CalPageMode.ECU, s, 0)

    # -- loop set-up -----------------------------------------------------------------------
    @property
    def gain_register(self) -> int:
        return int(self.master.read("gain"))

    def set_gain_register(self, value: int) -> None:
        self.master.write("gain", int(value))

    def set_idle(self) -> None:
        """Safe mode: loop open, u_f = 0 (the next capture, and the board's parked state)."""
        from protocol.memory_map import Mode

        self.master.write("mode", int(Mode.IDLE))

    # -- captures --------------------------------------------------------------------------
    def write_setup(self, writes: dict[str, Any], attempts: int = 3) -> None:
        """Write setup registers and prove that they, and the registers right after each,
        hold what they should.

        XCP on CAN has no sequence counter: a duplicated DOWNLOAD frame is executed twice,
        the second time at the address the first left the MTA at, so it writes the same
        bytes into the next register (seen in the fault campaign: ``seek_tracks`` 200 copied
        into ``seek_peak_velocity``). Each write's own checksum cannot see that. The
        writable registers a repeated write would land on are read before, every register
        is read back after, and whatever differs is written again.

        Raises
        ------
        LinkError
            The registers still differ after ``attempts`` rounds.
        """
        m, mm = self.master, self.memory_map
        watch = {}
        for name in writes:
            it = mm.item(name)
            watch[name] = it
            for nb in mm.items_in(it.end, it.size):
                # a command register is never written back: its next write is the command
                if nb.access == "RW" and nb.name not in writes and \
                        nb.name not in COMMAND_REGISTERS:
                    watch[nb.name] = nb
        want = {n: (it.encode(writes[n]) if n in writes else m.upload(it.address, it.size))
                for n, it in watch.items()}
        for name, value in writes.items():
            m.write(name, value)
        for _ in range(attempts):
            bad = [n for n, it in watch.items() if m.upload(it.address, it.size) != want[n]]
            if not bad:
                return
            log.warning("capture setup: %s did not hold what was written (a repeated frame?); "
                        "writing again", ", ".join(bad))
            for n in bad:
                m.download(watch[n].address, want[n])
        raise LinkError(f"capture setup: {', '.join(bad)} do not hold what was written after "
                        f"{attempts} attempts")

    def capture(self, mode: str, samples: int, *, decimation: int = 1,
                channels: tuple[str, ...] = ("vm", "uf"), delay_ticks: int = 0,
                rpm: float | None = None, disk: int | None = None,
                injection_hz: float | None = None, injection_m_s: float | None = None,
                openloop_v: float | None = None, seek_tracks: int | None = None,
                seek_peak_m_s: float | None = None,
                progress: Progress | None = None, attempts: int = 3) -> BoardCapture:
        """Set the loop up, run one capture on the board and upload it.

        A capture that fails on the link (:func:`capture_may_repeat`) is run again from its
        set-up, at most ``attempts`` times in all: the set-up is written again and START
        records afresh, so the data is always one whole run's.

        Parameters
        ----------
        mode : {"idle", "regulate", "seek", "inject", "openloop"}
        samples : int
            Samples per channel (after decimation).
        decimation : int
            On-board decimation factor (CIC anti-alias filter on the board).
        channels : tuple of str
            Any of ``vm``, ``uf``, ``vr``, ``inj``.
        delay_ticks : int
            Loop ticks run before the first recorded sample (settling).
        rpm, disk : optional
            Spindle speed (rev/min) and disk select; unchanged when None.
        injection_hz, injection_m_s : float, optional
            Injection sine (inject mode), Hz and m/s.
        openloop_v : float, optional
            u_f sine amplitude in openloop mode, V.
        seek_tracks, seek_peak_m_s : optional
            Seek length and peak velocity (m/s; None or 0: the board's default).
        progress : callable, optional
            ``progress(done_bytes, total_bytes)`` during the upload.
        attempts : int
            Runs of the whole capture at most (>= 1).

        Raises
        ------
        UsageError
            Bad arguments (unknown mode or channel, buffer too small, ``attempts`` < 1).
        LinkError
            The capture failed on the board or did not finish in time, ``attempts`` times.
        protocol.XcpError
            The link failed in a way a repeat cannot mend (the board is gone, or refuses),
            or still failed after ``attempts`` runs.
        """
        from protocol.errors import XcpError
        from protocol.memory_map import Channel, Mode

        if mode not in MODES:
            raise UsageError(f"unknown mode {mode!r}; one of {', '.join(MODES)}")
        if attempts < 1:
            raise UsageError(f"attempts must be at least 1, got {attempts}")
        unknown = [c for c in channels if c not in CHANNELS]
        if unknown or not channels:
            raise UsageError(f"unknown capture channel(s) {unknown}; any of {CHANNELS}")
        writes: dict[str, Any] = {"mode": int(Mode[mode.upper()])}
        if rpm is not None:
            writes["rpm"] = int(round(rpm))
        if disk is not None:
            writes["disk"] = int(disk)
        if injection_hz is not None:
            writes["injection_frequency"] = float(injection_hz)
        if injection_m_s is not None:
            writes["injection_amplitude"] = float(injection_m_s)
        if openloop_v is not None:
            writes["openloop_amplitude"] = float(openloop_v)
        if seek_tracks is not None:
            writes["seek_tracks"] = int(seek_tracks)
        if seek_peak_m_s is not None:
            writes["seek_peak_velocity"] = float(seek_peak_m_s)
        mask = 0
        for c in channels:
            mask |= int(Channel[c.upper()])
        writes.update(capture_channels=mask, capture_decimation=int(decimation),
                      capture_samples=int(samples), capture_delay=int(delay_ticks))
        for attempt in range(1, attempts + 1):
            try:
                ident = self.identify()        # read once, then remembered
                if samples < 1 or samples * len(channels) > ident.capture_words:
                    raise UsageError(f"{samples} samples x {len(channels)} channels do not "
                                     f"fit the board's {ident.capture_words}-word capture "
                                     "buffer")
                return self._run_capture(mode, samples, decimation, channels, delay_ticks,
                                         writes, ident, progress)
            except (XcpError, LinkError) as exc:
                if attempt == attempts or not capture_may_repeat(exc):
                    raise
                log.warning("the %s capture failed on the link (%s); running it again "
                            "(%d of %d)", mode, exc, attempt + 1, attempts)
        raise AssertionError("unreachable")   # the loop returns or raises

    def _run_capture(self, mode: str, samples: int, decimation: int,
                     channels: tuple[str, ...], delay_ticks: int, writes: dict[str, Any],
                     ident: BoardIdentity, progress: Progress | None) -> BoardCapture:
        """One run of :meth:`capture`: set-up, START, wait, upload."""
        from protocol.memory_map import Control, Status

        m = self.master
        self.write_setup(writes)
        count0 = int(self.read_volatile("capture_count"))
        m.write("capture_control", int(Control.START))
        board_s = (delay_ticks + samples * decimation) / ident.loop_rate_hz
        deadline = time.monotonic() + board_s + self.capture_timeout_s
        poll = min(0.05, max(0.002, board_s / 20))
        while True:
            st = Status(int(self.read_volatile("capture_status")))
            if st & Status.ERROR:
                from protocol.memory_map import CaptureError

                err = CaptureError(int(m.read("capture_error"))).name
                raise LinkError(f"capture failed on the board: {err}")
            if st & Status.DONE and not st & Status.BUSY and \
                    int(self.read_volatile("capture_count")) > count0:
                break
            if time.monotonic() > deadline:
                limit = board_s + self.capture_timeout_s
                raise LinkError(f"capture did not finish within {limit:.1f} s")
            time.sleep(poll)
        runs = int(self.read_volatile("capture_count")) - count0
        if runs > 1:
            # START is a command: a DOWNLOAD repeated after a lost response, or a duplicated
            # frame, runs the capture again; the buffer then holds the last run
            log.warning("the board ran this %s capture %d times (its START arrived %d times); "
                        "the data is the last run's", mode, runs, runs)
        valid = int(m.read("capture_valid"))
        if valid != samples:
            raise LinkError(f"board recorded {valid} samples, {samples} were asked for")
        rate = float(m.read("capture_rate"))
        t0 = float(m.read("capture_time"))
        self.board_time_s = t0 + samples * decimation / ident.loop_rate_hz
        buf = self.memory_map.item("capture_buffer")
        nbytes = 2 * samples * len(channels)
        raw = m.verified_upload(buf.address, nbytes, progress=progress)
        import numpy as np

        words = np.frombuffer(raw, dtype=buf.dtype).astype(np.int16)
        order = [c for c in CHANNELS if c in channels]
        codes = {c: words[i * samples:(i + 1) * samples].copy() for i, c in enumerate(order)}
        lsb = {c: ident.uf_lsb_v if c == "uf" else ident.vm_lsb_m_s for c in order}
        units = {c: "V" if c == "uf" else "m/s" for c in order}
        settings = {k: v for k, v in writes.items() if k != "capture_control"}
        settings["mode"] = mode
        settings["rpm"] = int(m.read("rpm"))
        settings["disk"] = int(m.read("disk"))
        return BoardCapture(codes, lsb, units, rate, settings, t0, zlib.crc32(raw))

"""The emulated drive: a stateful wrapper around the numba kernel, and :func:`simulate`.

A :class:`Drive` owns the physical state (driver current, actuator, disk angle), the DSP
state (section histories, DAC delay line) and the board's signal generators (seek profile,
injection sine). Each :meth:`Drive.run` call advances virtual time by whole loop ticks with one
kernel call; the disk keeps turning and the actuator keeps moving between calls.

Modes
-----
``idle``      loop open, DAC code 0.
``regulate``  loop closed, v_r = 0.
``seek``      loop closed, v_r = the integer raised-cosine profile of ``tracks`` tracks
              (emulator.profile); ``tracks=None`` continues the seek in progress (v_r = 0 after
              it ends), so a seek may span several calls.
``inject``    loop closed, v_r = 0, plus a sine of ``injection_hz`` and ``injection_m_s``
              added to the velocity error (paper Fig. 6).
``openloop``  loop open, the DAC plays a sine of ``injection_hz`` and ``injection_v``.

Entering a closed-loop mode from an open one clears the controller's section histories (the
board starts the loop from rest); between closed-loop modes the loop runs on undisturbed.
The injection and open-loop sines continue phase-coherently across consecutive calls with the
same mode, frequency and amplitude, and restart at phase 0 otherwise.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import logging
from typing import Any

import numpy as np

from emulator import kernel
from emulator.capture import Capture, Truth
from emulator.code_buffers import code_arrays
from emulator.disturbance import DiskHarmonics, disk_harmonics, revolution_table
from emulator.errors import EmulatorError
from emulator.factory import factory_controller
from emulator.plant import zoh_matrices
from emulator.profile import seek_profile
from emulator.scenario import Scenario
from protocol.dsp_format import DEFAULT_FORMAT, DspFormat, FixedPointController

log = logging.getLogger(__name__)

MODES = ("idle", "regulate", "seek", "inject", "openloop")
_CLOSED = {"regulate", "seek", "inject"}
_EMPTY_F64 = np.empty(0, dtype=np.float64)
_EMPTY_I32 = np.empty(0, dtype=np.int32)
_EMPTY_I64 = np.empty(0, dtype=np.int64)
_EMPTY_I16 = np.empty(0, dtype=np.int16)
_ZERO_I32 = np.zeros(1, dtype=np.int32)
_ZERO_I32.flags.writeable = False
_NOISE_GAUSS = kernel.noise_table(kernel.gauss_table())
_STAT_NAMES = kernel.SATURATION_NAMES


@functools.lru_cache(maxsize=32)
def _factory_controller(fmt: DspFormat, scenario: Scenario) -> FixedPointController:
    """The factory controller of a format and scenario, designed once (the filter design and
    its quantization cost as much as a millisecond of a run)."""
    return factory_controller(fmt, scenario)


#: the last (format, scenario, factory controller), one tuple (read and replaced whole, so
#: threads see a consistent triple): a fresh drive of the same scenario object skips hashing
#: the scenario for the cache (it costs more than the copy)
_LAST_FACTORY: list[tuple[Any, Any, Any]] = [(None, None, None)]


def _fresh_factory_controller(fmt: DspFormat, scenario: Scenario) -> FixedPointController:
    """A private copy of the memoized factory controller (a drive's controller is its own)."""
    last_fmt, last_scenario, c = _LAST_FACTORY[0]
    if last_fmt is not fmt or last_scenario is not scenario:
        c = _factory_controller(fmt, scenario)
        _LAST_FACTORY[0] = (fmt, scenario, c)
    mine = copy.copy(c)            # validated once, when designed: its arrays copied alone
    mine.sections = c.sections.copy()
    mine.shifts = c.shifts.copy()
    return mine


@functools.lru_cache(maxsize=8)
def _board_format(dac_bits: int) -> DspFormat:
    """The board's default format with the scenario's DAC width (one object per width)."""
    return dataclasses.replace(DEFAULT_FORMAT, dac_bits=dac_bits)


@functools.lru_cache(maxsize=256)
def _noise_seed(seed: int, disk: int) -> int:
    """The xorshift64* seed of a disk's converter noise (non-zero)."""
    state = np.random.SeedSequence([seed, disk, 0x5EED]).generate_state(1, np.uint64)[0]
    return int(state | np.uint64(1))


class Drive:
    """The emulated fine seek loop of one drive, advanced tick by tick in virtual time.

    Parameters
    ----------
    scenario : Scenario
        The true drive.
    disk : int
        Index of the disk in the tray (another seeded disk of the same kind per index).
    fmt : DspFormat, optional
        The board's controller format; default ``FSQ29-DF1`` with the scenario's DAC width.
    """

    def __init__(self, scenario: Scenario, disk: int = 0, fmt: DspFormat | None = None) -> None:
        self._scenario = scenario
        self.fmt = fmt or _board_format(scenario.dsp.dac_bits)
        if self.fmt.dac_bits != scenario.dsp.dac_bits:
            raise EmulatorError(
                f"format dac_bits {self.fmt.dac_bits} differs from the scenario's "
                f"[dsp] dac_bits {scenario.dsp.dac_bits}")
        self._plant = zoh_matrices(scenario)
        self._plant_seek = zoh_matrices(scenario, sled=True)
        self._x = np.zeros(3)
        self._theta = 0.0
        self._ticks = 0
        self._pipe = np.zeros(scenario.dsp.delay_ticks + 1, dtype=np.int64)
        self._pipe_pos = np.zeros(1, dtype=np.int64)
        self._stats = np.zeros(kernel.N_STATS, dtype=np.int64)
        self._last_mode = "idle"
        self._generator: tuple[str, float, float] | None = None
        self._generator_tick = 0
        self._seek: np.ndarray = _EMPTY_I32
        self._seek_pos = 0
        self._rpm = scenario.disk.rpm
        self._disk = -1
        self.set_disk(disk)
        self._controller = _fresh_factory_controller(self.fmt, scenario)
        self._hist = np.zeros((self._controller.n_sections, 4), dtype=np.int64)

    # -- configuration --------------------------------------------------------------------
    @property
    def scenario(self) -> Scenario:
        """The scenario the drive runs."""
        return self._scenario

    @scenario.setter
    def scenario(self, scenario: Scenario) -> None:
        """Swap the scenario while running (e.g. another seek peak velocity or actuator):
        the physical and DSP state, the disk in the tray and its speed are kept; a new
        ``delay_ticks`` restarts the DAC delay line from zero."""
        if scenario.dsp.dac_bits != self.fmt.dac_bits:
            raise EmulatorError("a running drive cannot change [dsp] dac_bits")
        self._scenario = scenario
        self._plant = zoh_matrices(scenario)
        self._plant_seek = zoh_matrices(scenario, sled=True)
        if self._pipe.size != scenario.dsp.delay_ticks + 1:
            self._pipe = np.zeros(scenario.dsp.delay_ticks + 1, dtype=np.int64)
            self._pipe_pos[:] = 0
        self._harmonics = disk_harmonics(scenario, self._disk, self._rpm)
        self._table = revolution_table(self._harmonics)

    @property
    def controller(self) -> FixedPointController:
        """The controller the DSP runs (including the current gain register)."""
        return self._controller

    def set_controller(self, controller: FixedPointController) -> None:
        """Load a controller (its gain register included); clears the section histories.

        Raises
        ------
        EmulatorError
            If the controller is in another format than the board's.
        """
        if not isinstance(controller, FixedPointController):
            raise EmulatorError(f"expected a FixedPointController, got {type(controller).__name__}")
        if controller.fmt != self.fmt:
            raise EmulatorError(f"controller format {controller.fmt} is not the board's {self.fmt}")
        controller.validate()
        self._controller = FixedPointController(controller.sections.copy(),
                                                controller.shifts.copy(), controller.gain,
                                                controller.fmt)
        self._hist = np.zeros((controller.n_sections, 4), dtype=np.int64)

    @property
    def gain(self) -> int:
        """The gain register (int, ``gain_frac`` fractional bits)."""
        return self._controller.gain

    def set_gain(self, gain: int) -> None:
        """Write the gain register (int32, Q15.16 by default); the loop state is kept."""
        if isinstance(gain, bool) or not isinstance(gain, int | np.integer):
            raise EmulatorError(f"the gain register takes an integer, got {gain!r}")
        f = self.fmt
        if not f.coef_min <= int(gain) <= f.coef_max:
            raise EmulatorError(f"gain register {gain} overflows its 32-bit word")
        self._controller = dataclasses.replace(self._controller, gain=int(gain))

    @property
    def rpm(self) -> float:
        """Disk speed (rev/min)."""
        return self._rpm

    def set_rpm(self, rpm: float) -> None:
        """Change the disk speed; the disk angle is continuous, amplitudes follow the rpm."""
        rpm = float(rpm)
        n_harmonics = max(len(self.scenario.disk.harmonics_mm_s), 1)
        max_rpm = 60.0 * (self.scenario.dsp.loop_rate_hz / 2) / n_harmonics
        if not np.isfinite(rpm) or not 0.0 <= rpm < max_rpm:
            raise EmulatorError(
                f"rpm {rpm} must be in [0, {max_rpm:.0f}) (harmonics stay below Nyquist)")
        self._rpm = rpm
        self._harmonics = disk_harmonics(self.scenario, self._disk, rpm)
        self._table = revolution_table(self._harmonics)

    @property
    def disk(self) -> int:
        """Index of the disk in the tray."""
        return self._disk

    def set_disk(self, index: int) -> None:
        """Put disk number ``index`` (another seeded disk of the same kind) in the tray."""
        if isinstance(index, bool) or not isinstance(index, int | np.integer) or index < 0:
            raise EmulatorError(f"disk index must be an integer >= 0, got {index!r}")
        self._disk = int(index)
        self._harmonics = disk_harmonics(self.scenario, self._disk, self._rpm)
        self._table = revolution_table(self._harmonics)
        self._rng_state = np.array([_noise_seed(self.scenario.disk.seed, self._disk)],
                                   np.uint64)

    @property
    def harmonics(self) -> DiskHarmonics:
        """The disturbance harmonics of the disk in the tray at the current speed."""
        return self._harmonics

    @property
    def time_s(self) -> float:
        """Virtual time (s) since the drive was created."""
        return self._ticks * self.scenario.tick_s

    @property
    def ticks(self) -> int:
        """Loop ticks run since the drive was created."""
        return self._ticks

    @property
    def saturation(self) -> dict[str, int]:
        """Saturation counters since the drive was created (ticks)."""
        return dict(zip(_STAT_NAMES, (int(v) for v in self._stats[:kernel.N_SATURATION]),
                        strict=True))

    # -- running ----------------------------------------------------------------------------
    def _sine(self, key: str, n: int, hz: float | None, amplitude: float | None,
              name: str, scale: float, dtype: type) -> np.ndarray:
        if hz is None or amplitude is None:
            raise EmulatorError(f"mode {key!r} needs injection_hz and {name}")
        hz, amplitude = float(hz), float(amplitude)
        if not 0.0 < hz < self.scenario.dsp.loop_rate_hz / 2:
            raise EmulatorError(f"injection_hz = {hz} must be in (0, Nyquist)")
        if not np.isfinite(amplitude) or amplitude < 0:
            raise EmulatorError(f"{name} = {amplitude} must be finite and >= 0")
        state = (key, hz, amplitude)
        if self._generator != state:
            self._generator = state
            self._generator_tick = 0
        k = self._generator_tick + np.arange(n)
        self._generator_tick += n
        rate = self.scenario.dsp.loop_rate_hz
        wave = np.round(amplitude * scale * np.sin(2.0 * np.pi * hz * k / rate))
        limit = 2**31 - 1
        if np.abs(wave).max(initial=0) > limit:
            raise EmulatorError(f"{name} = {amplitude} overflows the board's signal range")
        return wave.astype(dtype)

    def run(self, n_ticks: int, mode: str = "regulate", *, injection_hz: float | None = None,
            injection_m_s: float | None = None, injection_v: float | None = None,
            tracks: int | None = None, record: bool = True) -> Capture | None:
        """Advance the drive by ``n_ticks`` loop ticks.

        Parameters
        ----------
        n_ticks : int
            Ticks to run (>= 0).
        mode : str
            One of ``idle``, ``regulate``, ``seek``, ``inject``, ``openloop`` (module doc).
        injection_hz : float
            Sine frequency (Hz) for ``inject`` and ``openloop``.
        injection_m_s : float
            Injection amplitude (m/s) added to the velocity error in ``inject``.
        injection_v : float
            DAC sine amplitude (V) in ``openloop``.
        tracks : int, optional
            ``seek``: start a seek of this many tracks (sign = direction); None continues
            the seek in progress.
        record : bool
            Return a :class:`Capture` (False: run only, return None).

        Raises
        ------
        EmulatorError
            For an unknown mode or missing/invalid mode parameters.
        """
        if mode not in MODES:
            raise EmulatorError(f"unknown mode {mode!r} (modes: {', '.join(MODES)})")
        if isinstance(n_ticks, bool) or not isinstance(n_ticks, int | np.integer) or n_ticks < 0:
            raise EmulatorError(f"n_ticks must be an integer >= 0, got {n_ticks!r}")
        n = int(n_ticks)
        sc = self.scenario
        vm_code16 = (1 << self.fmt.signal_frac) / sc.vm_lsb_m_s   # v_m LSB<<16 per m/s
        ref, inj, ol = _EMPTY_I32, _EMPTY_I32, _EMPTY_I64
        meta: dict[str, Any] = {"mode": mode, "gain": self.gain, "disk": self._disk,
                                "rpm": self._rpm}
        if mode == "inject":
            inj = self._sine(mode, n, injection_hz, injection_m_s, "injection_m_s",
                             vm_code16, np.int32)
            meta.update(injection_hz=float(injection_hz), injection_m_s=float(injection_m_s))
        elif mode == "openloop":
            ol = self._sine(mode, n, injection_hz, injection_v, "injection_v",
                            1.0 / sc.dac_lsb_v, np.int64)
            meta.update(injection_hz=float(injection_hz), injection_v=float(injection_v))
        else:
            self._generator = None
        if mode == "seek":
            if tracks is not None:
                self._seek = seek_profile(sc, tracks, self.fmt.signal_frac)
                self._seek_pos = 0
                meta["tracks"] = int(tracks)
            ref = np.zeros(n, dtype=np.int32)
            part = self._seek[self._seek_pos:self._seek_pos + n]
            ref[:part.size] = part
            self._seek_pos += part.size
        if mode in _CLOSED and self._last_mode not in _CLOSED:
            self._hist[:] = 0
        self._last_mode = mode

        d = sc.disk
        if record:
            out_vm, out_uf, out_dac = code_arrays(n)   # recycled from dropped captures
        else:
            out_vm = out_uf = out_dac = _EMPTY_I16
        mode_code = (kernel.MODE_CLOSED if mode in _CLOSED else
                     kernel.MODE_OPENLOOP if mode == "openloop" else kernel.MODE_IDLE)
        h = self._harmonics
        p = self._plant_seek if mode == "seek" else self._plant
        c = self._controller
        theta0 = self._theta
        n_table = self._table.size - 1
        start_s = self.time_s
        if record:     # what the truth arrays are replayed from
            x0 = self._x.copy()
            size = self._pipe.size      # the ring from the oldest pending code on
            pending = self._pipe[(int(self._pipe_pos[0]) + 1 + np.arange(size - 1)) % size]
        stats_before = self._stats.copy()
        pos0 = theta0 / (2.0 * np.pi) * n_table
        dpos = h.rotation_hz * sc.tick_s * n_table
        pos_end = kernel.run_kernel(
            n, mode_code,
            p.ad3, p.bd3, p.ad2, p.bd2, p.k, p.current_limit_a,
            self._x,
            self._table, pos0, dpos, d.bias_mm_s * 1e-3,
            _NOISE_GAUSS, self._rng_state, d.noise_mm_s * 1e-3,
            sc.adc.uf_noise_v,
            sc.vm_lsb_m_s, sc.uf_lsb_v, sc.dac_lsb_v, sc.adc.bits, self.fmt.dac_bits,
            c.sections, c.shifts, c.gain, self._hist, self.fmt.coef_frac,
            self.fmt.gain_frac + self.fmt.signal_frac,
            self._pipe, self._pipe_pos,
            ref, inj, ol,
            record, out_vm, out_uf, out_dac,
            self._stats)
        self._theta = pos_end / n_table * 2.0 * np.pi
        self._ticks += n
        new_stats = self._stats[:kernel.N_SATURATION] - stats_before[:kernel.N_SATURATION]
        if new_stats.any():
            log.info("saturation during %s run: %s", mode,
                     dict(zip(_STAT_NAMES, new_stats.tolist(), strict=True)))
        misses = int(self._stats[kernel.STAT_PREDICTION_MISS]
                     - stats_before[kernel.STAT_PREDICTION_MISS])
        if misses:
            log.debug("%d v_m code predictions corrected during %s run", misses, mode)
        rechecked = int(self._stats[kernel.STAT_RECHECKED]
                        - stats_before[kernel.STAT_RECHECKED])
        if rechecked:
            log.debug("%d blocks run again with every check during %s run", rechecked, mode)
        if not record:
            return None
        lsb16 = sc.vm_lsb_m_s / (1 << self.fmt.signal_frac)
        codes = {
            "vm": out_vm, "uf": out_uf,
            "vr": ref if ref.size else np.broadcast_to(_ZERO_I32, (n,)),   # read-only,
            "inj": inj if inj.size else np.broadcast_to(_ZERO_I32, (n,)),  # no memory
            "dac": out_dac,
        }
        plant = functools.partial(_replay_plant, x0, pending, out_dac, p, sc.dac_lsb_v)
        disk = functools.partial(_replay_disturbance, self._table, pos0, dpos, n)
        truth = Truth({
            "vd_harmonics": {
                "order": h.order.copy(),
                "frequency_hz": h.frequency_hz,
                "amplitude_m_s": h.amplitude_m_s.copy(),
                "phase_rad": np.mod(h.order * theta0 + h.phase_rad, 2.0 * np.pi),
            },
            "rpm": self._rpm, "disk": self._disk,
            "bias_m_s": d.bias_mm_s * 1e-3, "noise_m_s": d.noise_mm_s * 1e-3,
            "saturation": dict(zip(_STAT_NAMES, new_stats.tolist(), strict=True)),
        }, {"vd": disk, "vf": plant, "current": plant, "xf": plant})
        lsb = {"vm": sc.vm_lsb_m_s, "uf": sc.uf_lsb_v, "vr": lsb16, "inj": lsb16,
               "dac": sc.dac_lsb_v}
        return Capture(rate_hz=sc.dsp.loop_rate_hz, codes=codes, lsb=lsb, truth=truth,
                       start_s=start_s, mode=mode, meta=meta)


def _replay_plant(x0: np.ndarray, pending: np.ndarray, dac: np.ndarray, p: Any,
                  dac_lsb_v: float) -> dict[str, np.ndarray]:
    """The per-tick physics truth of a run: ``vf`` (m/s), ``current`` (A), ``xf`` (m)."""
    vf, current, xf = (np.empty(dac.size) for _ in range(3))
    kernel.replay_plant(x0, pending, dac, p.ad3, p.bd3, p.ad2, p.bd2, p.k, p.current_limit_a,
                        dac_lsb_v, vf, current, xf)
    return {"vf": vf, "current": current, "xf": xf}


def _replay_disturbance(table: np.ndarray, pos0: float, dpos: float,
                        n: int) -> dict[str, np.ndarray]:
    """The per-tick disturbance truth of a run: ``vd`` (m/s)."""
    vd = np.empty(n)
    kernel.disturbance(table, pos0, dpos, vd)
    return {"vd": vd}


def simulate(scenario: Scenario, seconds: float, mode: str = "regulate", *, disk: int = 0,
             controller: FixedPointController | None = None, rpm: float | None = None,
             settle_s: float = 0.0, **kwargs: Any) -> Capture:
    """Run a fresh drive offline and return the capture.

    Parameters
    ----------
    scenario : Scenario
        The true drive.
    seconds : float
        Captured duration (s), rounded to whole ticks.
    mode : str
        As :meth:`Drive.run`; ``seek`` defaults ``tracks`` to ``[seek] tracks``.
    disk : int
        Disk index.
    controller : FixedPointController, optional
        Loaded before the run (default: the factory controller).
    rpm : float, optional
        Disk speed (default ``[disk] rpm``).
    settle_s : float
        Unrecorded run in the same mode before the capture (s), to let transients decay.
    **kwargs
        ``injection_hz``, ``injection_m_s``, ``injection_v``, ``tracks`` (see :meth:`Drive.run`).
    """
    if not np.isfinite(seconds) or seconds <= 0:
        raise EmulatorError(f"seconds must be > 0, got {seconds!r}")
    if not np.isfinite(settle_s) or settle_s < 0:
        raise EmulatorError(f"settle_s must be >= 0, got {settle_s!r}")
    drive = Drive(scenario, disk=disk)
    if controller is not None:
        drive.set_controller(controller)
    if rpm is not None:
        drive.set_rpm(rpm)
    rate = scenario.dsp.loop_rate_hz
    if mode == "seek" and kwargs.get("tracks") is None:
        kwargs["tracks"] = scenario.seek.tracks
    if settle_s > 0:
        settle_kwargs = {k: v for k, v in kwargs.items() if k != "tracks"}
        drive.run(round(settle_s * rate), "regulate" if mode == "seek" else mode,
                  record=False, **settle_kwargs)
    cap = drive.run(max(round(seconds * rate), 1), mode, **kwargs)
    assert cap is not None
    return cap

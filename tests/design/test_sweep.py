"""Stepped-sine numerics (design/sweep.py): the plan, the demodulation and its uncertainty, and
the loop's FRDs, scored against the exact discrete loop the synthetic board runs.

The synthetic board (:func:`simulate_sweep`) closes the exact discrete loop of design/loop.py
(ZOH, 50 kHz driver pole, one tick of computation delay, the board's controller) tick by tick
at 500 kHz, with what the emulated board adds: white v_m noise of 0.2 mm/s rms, the disk's
eight rotation harmonics and a DC bias at v_m, the 12-bit v_m and u_f converters (u_f with
60 uV of noise), the injection generated in v_m LSB with 16 fractional bits and captured
rounded to whole LSB, and the board's CIC decimation. The loop is linear: the v_m
converter's rounding, which sits inside the loop, enters as the white uniform noise of
LSB / sqrt(12) (0.03 mm/s rms) that it is with 2 LSB rms of noise in front of the converter;
the u_f converter and the inj channel, outside the loop, round the recorded codes exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import control
import numpy as np
import pytest
from scipy.signal import lfilter

from design.fixedpoint import BoardFormat, QuantizedController
from design.loop import DiscreteLoop, controller_ss, discrete_plant
from design.plant import Actuator
from design.sweep import (
    SweepBudgetError,
    SweepError,
    SweepPoint,
    analyze_sweep,
    controller_response,
    demodulate,
    plan_sweep,
)

FMT = BoardFormat()
FS = FMT.loop_rate_hz
#: the board's factory controller (emulator/factory.py), integers as the board holds them
FACTORY = QuantizedController([[1625823362, 2041787, -1623781575, -1010130088, 473275128]],
                              [-6], 3670016, FMT)
NOMINAL = Actuator(574.0, 420.0, 179000.0)
TRUE = Actuator(918.4, 420.0, 179000.0)          # the emulator's default truth (1.6 x k)
HARMONICS_M_S = (0.90e-3, 0.53e-3, 0.37e-3, 0.28e-3, 0.22e-3, 0.19e-3, 0.16e-3, 0.14e-3)


def plant_tf(actuator: Actuator, kv: float = 2.5, cutoff_hz: float | None = 50e3,
             mode: tuple[float, float, float] | None = None) -> control.TransferFunction:
    """``K_v V_f (P + g s / (s^2 + w/Q s + w^2))``, V -> m/s."""
    p = actuator.tf()
    if mode is not None:
        g, f2, q = mode
        w = 2 * np.pi * f2
        p = p + control.tf([g, 0.0], [1.0, w / q, w * w])
    drv = control.tf([kv], [1.0])
    if cutoff_hz is not None:
        wc = 2 * np.pi * cutoff_hz
        drv = control.tf([kv * wc], [1.0, wc])
    return drv * p


def nominal_loop(controller=FACTORY) -> DiscreteLoop:
    return DiscreteLoop(plant_tf(NOMINAL), controller, FMT)


@dataclass
class SyntheticBoard:
    """The loop the synthetic captures come from (module docstring)."""

    actuator: Actuator = TRUE
    mode: tuple[float, float, float] | None = None
    controller: object = field(default_factory=lambda: FACTORY)
    noise_m_s: float = 2e-4
    uf_noise_v: float = 6e-5
    bias_m_s: float = 8e-4
    harmonics_m_s: tuple[float, ...] = HARMONICS_M_S
    quantize: bool = True
    fmt: BoardFormat = field(default_factory=BoardFormat)

    @property
    def tf(self) -> control.TransferFunction:
        return plant_tf(self.actuator, mode=self.mode)

    def loop(self) -> DiscreteLoop:
        return DiscreteLoop(self.tf, self.controller, self.fmt)


class _Modal:
    """The closed loop, inputs (injection, v_m disturbance), outputs (v_m, DAC value), as
    first-order modes run by lfilter with the state carried from call to call."""

    def __init__(self, board: SyntheticBoard):
        fmt = board.fmt
        g = discrete_plant(board.tf, fmt)
        c = controller_ss(board.controller, fmt.sample_time_s)
        ap, bp, cp = g.A, g.B, g.C
        ac, bc, cc, dc = c.A, c.B, c.C, float(c.D[0, 0])
        one = np.array([[1.0, -1.0]])
        a = np.block([[ap - dc * bp @ cp, bp @ cc], [-bc @ cp, ac]])
        b = np.vstack([dc * bp @ one, bc @ one])
        self.c_out = np.vstack([np.hstack([cp, np.zeros((1, ac.shape[0]))]),
                                np.hstack([-dc * cp, cc])])
        self.d_out = np.array([[0.0, 1.0], [dc, -dc]])
        lam, vec = np.linalg.eig(a)
        self.lam = lam
        self.b_m = np.linalg.solve(vec, b)
        self.c_m = self.c_out @ vec
        self.xi = np.zeros(lam.size, complex)

    def run(self, u: np.ndarray) -> np.ndarray:
        """u: (n, 2) -> y: (n, 2)."""
        w = u @ self.b_m.T                          # (n, modes)
        y = u @ self.d_out.T
        for i, li in enumerate(self.lam):
            # x[n] = li x[n-1] + w[n-1], x[0] = xi (lfilter's zi), final state returned
            x, zf = lfilter([0.0, 1.0], [1.0, -li], w[:, i], zi=[self.xi[i]])
            self.xi[i] = zf[0]
            y[:, 0] += np.real(x * self.c_m[0, i])
            y[:, 1] += np.real(x * self.c_m[1, i])
        return y


def _cic(codes: np.ndarray, d: int, samples: int, shift: int = 0) -> np.ndarray:
    """The board's decimation (docs/board.md): three moving sums of d, every d-th kept,
    divided by d^3 (and 2^shift) with rounding half up. Integer codes are filtered exactly;
    float "codes" (v_m with its in-loop quantization as noise) are rounded at the output only,
    like the board's output rounding."""
    y = np.asarray(codes)
    y = y.astype(np.int64) if np.issubdtype(y.dtype, np.integer) else y.astype(float)
    if d > 1:
        for _ in range(3):
            c = np.concatenate(([0], np.cumsum(y)))
            y = c[d:] - c[:-d]
    y = y[::d][:samples]
    den = d ** 3 << shift
    if y.dtype == float:
        return np.floor(y / den + 0.5) if d > 1 else y
    return (y + den // 2) // den if den > 1 else y


def simulate_sweep(plan, board: SyntheticBoard, seed: int = 0,
                   preroll_s: float = 0.05) -> list[dict[str, np.ndarray]]:
    """One capture per plan point (channels of the plan, SI units), from one continuous run
    of the synthetic board: each point restarts the injection sine at phase 0 (as the
    emulated board does on a new frequency), waits ``settle_ticks`` and records."""
    fmt = board.fmt
    rng = np.random.default_rng(seed)
    sim = _Modal(board)
    loop = board.loop()
    lsb, uf_lsb = fmt.vm_lsb_m_s, fmt.uf_lsb_v
    rot = plan.rotation_hz
    h_f = np.arange(1, len(board.harmonics_m_s) + 1) * rot if rot else np.zeros(0)
    h_ph = rng.uniform(0, 2 * np.pi, h_f.size)
    h_a = np.asarray(board.harmonics_m_s[:h_f.size]) * np.exp(1j * h_ph)
    s_h = loop.sensitivity(h_f) if h_f.size else np.zeros(0)
    c_h = controller_response(board.controller, h_f, FS) if h_f.size else np.zeros(0)
    c_dc = controller_response(board.controller, np.array([0.0]), FS)[0].real
    tick = 0

    def disturbance(n: int) -> np.ndarray:
        """v_m noise, and the v_m converter's rounding as the white uniform noise it is with
        2 LSB rms of noise in front of it: the loop runs on the rounded v_m."""
        x = board.noise_m_s * rng.standard_normal(n)
        return x + lsb * rng.uniform(-0.5, 0.5, n) if board.quantize else x

    def steady(k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """v_m and DAC parts of the bias and the harmonics (steady state), ticks k."""
        vm = np.full(k.size, board.bias_m_s)
        dac = np.full(k.size, -c_dc * board.bias_m_s)
        t = k / FS
        for f, a, s, c in zip(h_f, h_a, s_h, c_h, strict=True):
            wt = 2 * np.pi * f * t
            vm += abs(s * a) * np.cos(wt + np.angle(s * a))
            dac += abs(c * s * a) * np.cos(wt + np.angle(-c * s * a))
        return vm, dac

    n0 = int(preroll_s * FS)
    sim.run(np.column_stack([np.zeros(n0), disturbance(n0)]))
    tick += n0
    amp_q16 = plan.amplitude_m_s / lsb * 65536.0
    out = []
    for p in plan.points:
        d = p.decimation
        n = p.board_ticks
        k = np.arange(n)
        inj_q16 = np.round(amp_q16 * np.sin(2 * np.pi * p.freq_hz * k / FS))
        u = np.column_stack([inj_q16 / 65536.0 * lsb, disturbance(n)])
        y = sim.run(u)
        vm_s, dac_s = steady(tick + k)
        vm = y[:, 0] + vm_s
        dac = y[:, 1] + dac_s
        uf = np.concatenate([np.zeros(fmt.delay_ticks), dac[:n - fmt.delay_ticks]])
        uf = uf + board.uf_noise_v * rng.standard_normal(n)
        tick += n
        sl = slice(p.settle_ticks, n)
        if board.quantize:
            codes = {"vm": vm[sl] / lsb,           # already rounded, in the loop (see above)
                     "uf": np.clip(np.floor(uf[sl] / uf_lsb + 0.5), -2048, 2047).astype(int),
                     "inj": inj_q16[sl].astype(np.int64)}
            cap = {"vm": _cic(codes["vm"], d, p.samples) * lsb,
                   "uf": _cic(codes["uf"], d, p.samples) * uf_lsb,
                   "inj": _cic(codes["inj"], d, p.samples, 16) * lsb}
        else:
            cap = {"vm": vm[sl][3 * (d - 1)::d][:p.samples],
                   "uf": uf[sl][3 * (d - 1)::d][:p.samples],
                   "inj": (inj_q16[sl] / 65536.0 * lsb)[3 * (d - 1)::d][:p.samples]}
        out.append({c: cap[c] for c in plan.channels})
    return out


def measure(plan, board: SyntheticBoard, seed: int = 0, reference: str = "auto",
            register: bool = False, caps=None):
    caps = simulate_sweep(plan, board, seed) if caps is None else caps
    amp = plan.amplitude_m_s if register else None
    ms = [demodulate(p, c, plan.rotation_hz, injection_amplitude_m_s=amp)
          for p, c in zip(plan.points, caps, strict=True)]
    return analyze_sweep(ms, board.controller, board.fmt, reference=reference), ms


# -- the plan ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def plan_12x():
    return plan_sweep(nominal_loop(), 120.0)


@pytest.mark.parametrize("rpm", [3600.0, 5000.0, 7200.0, 7193.4, 10000.0, None])
def test_default_plan_fits_the_budget_and_keeps_off_the_harmonics(rpm):
    rot = rpm / 60 if rpm else None
    plan = plan_sweep(nominal_loop(), rot)
    f = plan.freq_hz
    assert plan.board_time_s <= 10.0
    assert np.all(np.diff(f) > 0)
    assert f[0] == pytest.approx(20.0, rel=0.15) and f[-1] == pytest.approx(20e3, rel=0.15)
    assert len(f) >= 25                      # about 10 per decade after merging
    for p in plan.points:
        assert p.samples * len(plan.channels) <= 262_144       # the capture buffer
        # whole periods of the injection in every segment (to float32 rounding)
        assert p.freq_hz * p.segment_samples / p.rate_hz == pytest.approx(p.periods, abs=1e-4)
        assert p.freq_hz <= p.rate_hz / 8
        if rot:
            # whole rotations per segment (to half a sample) ...
            assert abs(p.rotations * p.rate_hz / rot - p.segment_samples) <= 0.5
            # ... and the tone one segment bin from every harmonic, but for how far the
            # harmonic h sits off the segment's grid when the rotation is not a whole number
            # of samples: h q |n_exact - n| / n_exact bins
            n_exact = p.rotations * p.rate_hz / rot
            h = round(p.freq_hz / rot)
            for m in (h - 1, h, h + 1):
                if m >= 1:
                    off = m * abs(n_exact - p.segment_samples) / n_exact * p.rotations
                    gap = abs(p.freq_hz - m * rot) * p.segment_samples / p.rate_hz
                    assert gap >= 1 - off - 1e-4          # 1e-4: the float32 register


def test_plan_is_what_the_board_can_hold(plan_12x):
    for p in plan_12x.points:
        assert float(np.float32(p.freq_hz)) == p.freq_hz      # the f4 register
        assert p.settle_ticks >= 0.002 * FS
    assert plan_12x.points[0].segments == 8                     # 12X fits with 8 segments


def test_settling_is_what_the_nominal_loop_needs():
    plan = plan_sweep(nominal_loop(), 120.0)
    # the factory loop's 1.5 ms mode (662 rad/s) dominates: ~7 time constants at 20 Hz
    assert 8e-3 <= plan.points[0].settle_ticks / FS <= 15e-3
    assert all(p.settle_ticks / FS <= 0.05 for p in plan.points)


def test_a_slow_disk_gets_fewer_segments_not_a_longer_sweep():
    plan = plan_sweep(nominal_loop(), 30.0)
    assert plan.board_time_s <= 10.0
    assert 4 <= plan.points[0].segments < 8


def test_over_budget_is_an_error_naming_the_time():
    with pytest.raises(SweepBudgetError, match=r"s of board time"):
        plan_sweep(nominal_loop(), 120.0, budget_s=1.0)


@pytest.mark.parametrize("kw, match", [
    (dict(channels=("uf", "inj")), "need vm"),
    (dict(f_min_hz=100.0, f_max_hz=50.0), "0 < f_min < f_max"),
    (dict(f_max_hz=200e3), "above 0.2 x"),
])
def test_bad_plan_arguments_are_one_line_errors(kw, match):
    with pytest.raises(SweepError, match=match):
        plan_sweep(nominal_loop(), 120.0, **kw)


# -- demodulation ------------------------------------------------------------------------------


def _point(f=1020.0, segments=8, n=8333, d=1, periods=17, rotations=2):
    return SweepPoint(f, d, n, segments, periods, rotations, 0, FS)


def test_demodulation_is_exact_on_whole_periods_with_harmonics_drift_and_dc():
    p = _point()
    t = np.arange(p.samples) / p.rate_hz
    x = 3e-3 * np.cos(2 * np.pi * 1020.0 * t + 0.7) + 1e-3                 # tone + DC
    x += sum(a * np.cos(2 * np.pi * 120.0 * h * t + h) for h, a in
             enumerate(HARMONICS_M_S, 1))                                  # 8 harmonics
    x += sum(1e-4 * np.cos(2 * np.pi * 120.0 * h * t) for h in (7, 8, 9, 10))  # near f
    x += 2e-4 * (t / t[-1]) ** 2                                           # slow drift
    m = demodulate(p, {"vm": x, "inj": np.cos(2 * np.pi * 1020.0 * t)}, 120.0)
    assert m.phasors["vm"].value == pytest.approx(3e-3 * np.exp(0.7j), abs=1e-12)
    assert m.phasors["vm"].variance < 1e-26
    assert m.coherence() == pytest.approx(1.0, abs=1e-12)


def test_uncertainty_matches_the_scatter_of_repeated_measurements():
    # a tone in white noise, 400 repetitions: the reported std is the std of the estimate
    rng = np.random.default_rng(1)
    p = _point(f=1000.0, n=2000, periods=4, rotations=0)
    t = np.arange(p.samples) / p.rate_hz
    truth = 1e-3 * np.exp(0.3j)
    est, var, coh = [], [], []
    for _ in range(400):
        x = np.real(truth * np.exp(2j * np.pi * 1000.0 * t)) + 2e-4 * rng.standard_normal(t.size)
        m = demodulate(p, {"vm": x, "inj": np.cos(2 * np.pi * 1000.0 * t)})
        est.append(m.phasors["vm"].value)
        var.append(m.phasors["vm"].variance)
        coh.append(m.coherence())
    err = np.array(est) - truth
    assert np.mean(np.abs(err) ** 2) == pytest.approx(np.mean(var), rel=0.15)
    # white noise of variance s^2 over N samples: E|err|^2 = 4 s^2 / N
    assert np.mean(var) == pytest.approx(4 * (2e-4) ** 2 / p.samples, rel=0.15)
    # per-segment SNR |X|^2 / E|dX_k|^2 = 1e-6 n_seg / (4 s^2) = 5.2e4: coherence
    # 1 - 1/SNR (Welch's estimate over K segments: 1 - (K - 1) / (K SNR) on average)
    snr = abs(truth) ** 2 * p.segment_samples / (4 * (2e-4) ** 2)
    assert (1 - np.mean(coh)) * snr == pytest.approx(7 / 8, rel=0.15)


def test_short_capture_and_missing_channel_are_errors():
    p = _point()
    with pytest.raises(SweepError, match="needs 66664"):
        demodulate(p, {"vm": np.zeros(100), "inj": np.zeros(100)}, 120.0)
    with pytest.raises(SweepError, match="no vm channel"):
        demodulate(p, {"inj": np.zeros(p.samples)}, 120.0)
    with pytest.raises(SweepError, match="differ in length"):
        demodulate(p, {"vm": np.zeros(p.samples), "inj": np.zeros(p.samples + 1)}, 120.0)


def test_register_amplitude_is_checked_against_the_inj_channel():
    p = _point()
    t = np.arange(p.samples) / p.rate_hz
    cap = {"vm": np.cos(2 * np.pi * 1020.0 * t), "inj": 4e-3 * np.cos(2 * np.pi * 1020.0 * t)}
    with pytest.raises(SweepError, match="register says"):
        demodulate(p, cap, 120.0, injection_amplitude_m_s=2e-3)


# -- the loop, measured ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def measured_12x(plan_12x):
    board = SyntheticBoard()
    return board, measure(plan_12x, board, seed=3)


def _z(res, truth):
    return np.abs(res - truth)


def test_measured_responses_match_the_exact_loop_within_their_uncertainty(measured_12x):
    board, (res, _) = measured_12x
    loop = board.loop()
    f = res.freq_hz
    exact = {"T": loop.complementary(f), "S": loop.sensitivity(f), "L": loop.loop(f),
             "G": loop.plant_response(f)}
    for q, truth in exact.items():
        err = np.abs(getattr(res, q) - truth)
        std = getattr(res, q + "_std")
        # complex errors, E|err|^2 = std^2: |err| < 3 std for all but a rare point
        assert np.mean(err < 3 * std) >= 0.93, q
        assert np.all(err < 6 * std), q
    # and the plant is good to a percent everywhere, a few 1e-4 at the low end
    rel = np.abs(res.G / exact["G"] - 1)
    assert rel.max() < 0.02
    assert np.all(rel[f < 300] < 2e-3)


def test_frds_are_python_control_objects_on_the_sweep_axis(measured_12x):
    _, (res, _) = measured_12x
    frds = res.frds()
    assert set(frds) == {"T", "S", "L", "G"}
    for name, sys in frds.items():
        assert isinstance(sys, control.FrequencyResponseData)
        np.testing.assert_allclose(sys.omega, 2 * np.pi * res.freq_hz)
        assert sys.dt == pytest.approx(1 / FS)
        np.testing.assert_allclose(sys.frdata[0, 0], getattr(res, name))
    np.testing.assert_allclose(res.S, 1 - res.T)
    np.testing.assert_allclose(res.L, res.T / (1 - res.T))
    np.testing.assert_allclose(res.G, res.L / res.C)


def test_coherence_is_high_where_the_response_is_large(measured_12x):
    _, (res, _) = measured_12x
    assert np.all(res.coherence[res.freq_hz < 2000] > 0.99)
    assert np.all((res.coherence > 0.3) & (res.coherence <= 1.0))


def test_both_references_agree_within_their_uncertainty(measured_12x):
    _, (res, _) = measured_12x
    assert res.reference == "uf"
    z = res.consistency()
    assert z is not None and np.median(z) < 2.0


def test_the_inj_channel_reference_overstates_the_plant_error_where_the_loop_gain_is_high(
        plan_12x):
    """The quantized inj channel biases T by ~5e-4; G = T / (S C) multiplies that by 1/|S|.
    An engineer sees it as a plant off by more than its error bars below ~200 Hz."""
    board = SyntheticBoard()
    caps = simulate_sweep(plan_12x, board, seed=3)
    res_inj, _ = measure(plan_12x, board, reference="inj", caps=caps)
    res_reg, _ = measure(plan_12x, board, reference="inj", register=True, caps=caps)
    res_uf, _ = measure(plan_12x, board, reference="uf", caps=caps)
    f = res_uf.freq_hz
    g = board.loop().plant_response(f)
    low = f < 200
    err = {k: np.abs(r.G[low] / g[low] - 1) for k, r in
           (("inj", res_inj), ("reg", res_reg), ("uf", res_uf))}
    assert err["inj"].max() > 5e-3                  # half a percent and more
    assert err["uf"].max() < 2e-3
    assert err["reg"].max() < err["inj"].max()      # the register's amplitude helps


def test_controller_response_accepts_the_board_forms():
    f = np.array([100.0, 1000.0])
    a = controller_response(FACTORY, f, FS)
    z, p, k = FACTORY.zpk_phys()
    np.testing.assert_allclose(controller_response((z, p, k), f, FS), a, rtol=1e-12)
    tf = controller_ss(FACTORY, 1 / FS)
    np.testing.assert_allclose(controller_response(tf, f, FS), a, rtol=1e-9)
    with pytest.raises(SweepError, match="discrete"):
        controller_response(control.tf([1], [1, 1]), f, FS)


def test_the_measurement_needs_no_disk_turning():
    plan = plan_sweep(nominal_loop(), None, points_per_decade=3)
    board = SyntheticBoard(harmonics_m_s=())
    res, _ = measure(plan, board, seed=5)
    g = board.loop().plant_response(res.freq_hz)
    assert np.all(np.abs(res.G - g) < 5 * res.G_std)
    assert math.isfinite(res.G_std.max())

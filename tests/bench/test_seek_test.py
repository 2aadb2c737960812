"""The seek test's scoring on synthetic captures with known errors: each of the three checks
(tracking error during the move, track-following error at a harmonic, residual at arrival)
fails on its own trace and is named; the declared limits reach summary.json and the report."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bench import seek_test
from bench.errors import UsageError
from bench.report import build_report
from bench.seek_test import SeekPlan, score_seek
from bench.steps import Session, Step
from bench.summary import SummaryError, read_summary, validate_section

RATE = 20_000.0        # capture rate after the board's decimation, Hz
ROT = 120.0            # 7200 rpm
BIAS = 0.7e-3          # DC bias of the velocity channel, m/s
PROFILE_S = 19.7e-3    # a 200-track move at 15 mm/s peak
PEAK = 15e-3
PLAN = SeekPlan()      # tolerance 1 mm/s, v_emx 1/3 mm/s, arrival window 1 ms


def follow(harmonics: dict[int, float] | None = None, rotations: int = 4) -> np.ndarray:
    """Track-following v_m: the bias plus sinusoids of the given amplitude (m/s) at the given
    rotation harmonics."""
    t = np.arange(int(round(rotations * RATE / ROT))) / RATE
    vm = np.full_like(t, BIAS)
    for k, amp in (harmonics or {1: 0.1e-3, 2: 0.05e-3}).items():
        vm += amp * np.cos(2 * np.pi * k * ROT * t + 0.3 * k)
    return vm


def seek(bump_m_s: float = 0.0, at_s: float = 10e-3, width_s: float = 1e-3,
         lag_m_s: float = 0.3e-3) -> tuple[np.ndarray, np.ndarray]:
    """A raised-cosine seek whose velocity error is a smooth lag of ``lag_m_s`` during the
    move plus a bump of ``bump_m_s`` centred at ``at_s``. Returns (v_m, v_r), m/s."""
    t = np.arange(int(30e-3 * RATE)) / RATE
    vr = np.where(t < PROFILE_S, PEAK / 2 * (1 - np.cos(2 * np.pi * t / PROFILE_S)), 0.0)
    error = lag_m_s * vr / PEAK + bump_m_s * np.exp(-0.5 * ((t - at_s) / (width_s / 4)) ** 2)
    return vr - error + BIAS, vr


def score(vm_vr=None, harmonics=None, plan: SeekPlan = PLAN):
    vm, vr = vm_vr if vm_vr is not None else seek()
    return score_seek(follow(harmonics), RATE, vm, vr, RATE, ROT, plan)


def failed(s) -> list[str]:
    return [c.key for c in s.failed]


def test_a_seek_within_every_limit_passes():
    s = score(seek(bump_m_s=0.6e-3))
    assert s.passed and s.verdict() == "pass"
    section = s.section()
    assert section["pass"] is True
    assert all(c["pass"] for c in section["checks"].values())


def test_a_1_5_mm_s_excursion_during_the_move_fails_the_tracking_check():
    s = score(seek(bump_m_s=1.5e-3, at_s=10e-3, lag_m_s=0.0))
    assert not s.passed
    assert failed(s) == ["tracking_error_mm_s"]
    assert s.tracking_error_m_s == pytest.approx(1.5e-3, rel=0.01)
    assert s.verdict() == "FAIL: tracking error during the move 1.5 mm/s > tolerance 1 mm/s"
    section = s.section()
    assert section["pass"] is False
    assert section["checks"]["tracking_error_mm_s"] == {
        "label": "tracking error during the move", "limit": "tolerance", "limit_mm_s": 1.0,
        "pass": False}
    assert section["checks"]["residual_mm_s"]["pass"] is True
    assert section["checks"]["max_error_mm_s"]["pass"] is True
    assert "tracking error during the move" in section["verdict"]


def test_the_dc_bias_does_not_count_as_error():
    """A 5 mm/s offset of the velocity channel (the paper removes it) changes nothing."""
    vm, vr = seek(bump_m_s=0.6e-3)
    big = 5e-3
    s = score_seek(follow() + big, RATE, vm + big, vr, RATE, ROT, PLAN)
    assert s.passed
    assert s.bias_m_s == pytest.approx(BIAS + big, rel=1e-6)


def test_a_residual_beyond_the_tolerance_at_arrival_is_named():
    """1.3 mm/s in the arrival window: the residual check fails and says so. The arrival
    window is part of the tracking window, so the tracking check fails too."""
    s = score(seek(bump_m_s=1.3e-3, at_s=PROFILE_S + 0.5e-3, width_s=0.8e-3))
    assert not s.passed
    assert "residual_mm_s" in failed(s) and "max_error_mm_s" not in failed(s)
    assert s.residual_m_s == pytest.approx(1.3e-3, rel=0.02)
    assert "residual at arrival 1.3 mm/s > tolerance 1 mm/s" in s.verdict()


def test_an_excursion_after_the_arrival_window_is_not_scored_in_time():
    """What follows the arrival window is track-following; the harmonics score it."""
    s = score(seek(bump_m_s=1.5e-3, at_s=26e-3))
    assert s.passed


def test_a_harmonic_above_v_emx_fails_on_its_own():
    """0.5 mm/s at the 3rd harmonic while following (eq. 12: each below 1/3 mm/s), with a
    clean seek: only the harmonic check fails."""
    s = score(harmonics={1: 0.1e-3, 3: 0.5e-3})
    assert failed(s) == ["max_error_mm_s"]
    assert s.max_error_m_s == pytest.approx(0.5e-3, rel=1e-6)
    assert s.harmonic_error_m_s[2] == pytest.approx(0.5e-3, rel=1e-6)
    assert "track-following error at a rotation harmonic 0.5 mm/s > v_emx 0.333 mm/s" in \
        s.verdict()


def test_harmonics_that_together_exceed_v_emx_but_each_stay_below_pass():
    """Eq. (12) is per frequency: three harmonics of 0.3 mm/s each pass, although their sum
    in the time domain reaches 0.9 mm/s."""
    s = score(harmonics={1: 0.3e-3, 2: 0.3e-3, 3: 0.3e-3})
    assert s.passed
    assert s.peak_error_m_s > 0.6e-3


def test_the_limits_come_from_the_plan():
    """With a 2 mm/s tolerance the 1.5 mm/s excursion passes; the declared measurements carry
    the same limits in mm/s."""
    loose = SeekPlan(tolerance_m_s=2e-3, design_limit_m_s=2e-3 / 3)
    assert score(seek(bump_m_s=1.5e-3), plan=loose).passed
    declared = {m.name: m for m in seek_test.measurements(loose)}
    assert declared["seek.tracking_error_mm_s"].high == pytest.approx(2.0)
    assert declared["seek.residual_mm_s"].high == pytest.approx(2.0)
    assert declared["seek.max_error_mm_s"].high == pytest.approx(2 / 3)
    assert all(m.unit == "mm/s" and m.low is None for m in declared.values())


def test_a_figure_exactly_at_its_limit_passes():
    """The limits are inclusive, and the verdict is the declared measurement's own check."""
    s0 = score(seek(bump_m_s=0.6e-3))
    at_limit = SeekPlan(tolerance_m_s=s0.tracking_error_m_s,
                        design_limit_m_s=s0.max_error_m_s)
    s = score(seek(bump_m_s=0.6e-3), plan=at_limit)
    assert s.passed
    for c, m in zip(s.checks, seek_test.measurements(at_limit), strict=True):
        assert c.passed is m.check(c.value_m_s * 1e3)


def test_a_capture_without_a_profile_or_arrival_window_is_a_usage_error():
    vm, vr = seek()
    with pytest.raises(UsageError, match="no reference profile"):
        score_seek(follow(), RATE, vm, np.zeros_like(vr), RATE, ROT, PLAN)
    cut = int(PROFILE_S * RATE) + 3
    with pytest.raises(UsageError, match="ends before the arrival window"):
        score_seek(follow(), RATE, vm[:cut], vr[:cut], RATE, ROT, PLAN)
    with pytest.raises(UsageError, match="too short"):
        score_seek(follow()[:50], RATE, vm, vr, RATE, ROT, PLAN)


def test_a_section_whose_verdict_disagrees_with_its_figure_is_refused():
    section = score(seek(bump_m_s=1.5e-3)).section()
    validate_section("seek", section)
    section["checks"]["tracking_error_mm_s"]["pass"] = True
    with pytest.raises(SummaryError, match="seek.checks.tracking_error_mm_s.pass"):
        validate_section("seek", section)
    section["checks"]["tracking_error_mm_s"]["pass"] = False
    section["pass"] = True
    with pytest.raises(SummaryError, match=r"key 'seek.pass'.*disagrees"):
        validate_section("seek", section)


# -- [seek] table ---------------------------------------------------------------------------
def test_the_seek_table_and_the_requirements_make_the_plan(tmp_path):
    from design.config import DesignConfig

    cfg = tmp_path / "design.toml"
    cfg.write_text("[requirements]\ntolerance_mm_s = 2.0\ndesign_fraction = 0.25\n"
                   "[seek]\ntracks = 50\narrival_ms = 2\npeak_velocity_mm_s = 0\n")
    plan = seek_test.plan_from_config(DesignConfig.load(cfg))
    assert plan.tolerance_m_s == pytest.approx(2e-3)
    assert plan.design_limit_m_s == pytest.approx(0.5e-3)
    assert plan.tracks == 50 and plan.arrival_s == pytest.approx(2e-3)
    assert plan.peak_velocity_m_s is None               # 0: the board's own profile


@pytest.mark.parametrize(("table", "message"), [
    ({"speed": 3}, "[seek] unknown key 'speed'"),
    ({"tracks": 2.5}, "[seek] tracks = 2.5: expected int"),
    ({"arrival_ms": "1"}, "[seek] arrival_ms = '1': expected float"),
    ({"tracks": 0}, "at least one track"),
])
def test_a_bad_seek_table_is_one_line_naming_the_key(table, message):
    with pytest.raises(UsageError) as info:
        SeekPlan.from_table(table, 1e-3, 1e-3 / 3)
    assert message in str(info.value) and "\n" not in str(info.value)


# -- the declared measurements in summary.json and the report --------------------------------
def _session(tmp_path, s):
    def final_seek(ctx):
        ctx.record_section("seek", s.section())
        seek_test.record_measurements(ctx, s)

    return Session([Step("final_seek", final_seek, seek_test.measurements(PLAN))],
                   out_dir=tmp_path / "run", scenario="synthetic",
                   software_version="0.1.0").run()


def test_a_failing_seek_fails_the_run_with_its_limits_in_summary_and_report(tmp_path):
    result = _session(tmp_path, score(seek(bump_m_s=1.5e-3)))
    assert result.exit_code == 1
    assert "seek.tracking_error_mm_s" in result.error and "<= 1 mm/s" in result.error
    summary = read_summary(tmp_path / "run" / "summary.json")
    assert summary["outcome"] == "FAIL"
    m = summary["measurements"]
    assert m["seek.tracking_error_mm_s"]["pass"] is False
    assert m["seek.residual_mm_s"]["pass"] is True and m["seek.max_error_mm_s"]["pass"] is True
    for name, high in (("seek.tracking_error_mm_s", 1.0), ("seek.residual_mm_s", 1.0),
                       ("seek.max_error_mm_s", 1 / 3)):
        assert m[name]["unit"] == "mm/s" and m[name]["low"] is None
        assert m[name]["high"] == pytest.approx(high)
    assert summary["seek"]["checks"]["tracking_error_mm_s"]["pass"] is False
    text = build_report(tmp_path / "run").read_text()
    assert "≥ 0" not in text
    assert "≤ 1 mm/s (tolerance)" in text and "≤ 0.3333 mm/s (v_emx)" in text
    assert "tracking error during the move" in text and "residual at arrival" in text
    assert "FAIL: tracking error during the move" in text


def test_a_passing_seek_passes_the_run(tmp_path):
    result = _session(tmp_path, score(seek(bump_m_s=0.6e-3)))
    assert result.exit_code == 0
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["seek"]["pass"] is True and summary["outcome"] == "PASS"

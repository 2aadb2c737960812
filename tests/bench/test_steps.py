"""The step framework: outcomes, exit codes, measurements, timing, events, files on Ctrl-C."""

from __future__ import annotations

import json
import math
import time

import pytest

from bench.errors import CheckFailed, LinkError, UsageError
from bench.steps import Measurement, Outcome, Plug, Session, Step, step
from bench.summary import OUTCOMES, read_summary
from design.errors import ConfigError, InfeasibleError
from protocol.errors import XcpError
from tests.bench.test_summary import SEEK_PASS

SEEK_OK = SEEK_PASS


def run(tmp_path, steps, teardown=(), **kw):
    session = Session(steps, teardown=teardown, out_dir=tmp_path / "run",
                      scenario="default", software_version="0.1.0", **kw)
    return session.run()


# --- Measurement ---------------------------------------------------------------------------

def test_limits_are_inclusive_and_nan_never_passes():
    m = Measurement("seek.max_error_mm_s", "mm/s", low=0.0, high=1 / 3)
    assert m.check(0.0) and m.check(1 / 3) and m.check(0.2)
    assert not m.check(0.34) and not m.check(-1e-9)
    assert not m.check(math.nan) and not m.check(math.inf)
    assert not m.check("0.2") and not m.check(True)


def test_validator_and_limits_text():
    crc_ok = Measurement("flash.verified", validator=lambda v: v is True)
    assert crc_ok.check(True) and not crc_ok.check(False) and not crc_ok.check(1)
    assert Measurement("k", "1", low=0.99, high=1.01).limits_text() == "[0.99, 1.01] 1"
    assert Measurement("e", "mm/s", high=0.5).limits_text() == "<= 0.5 mm/s"


def test_bad_declarations_are_refused():
    with pytest.raises(ValueError, match="low limit 2 is above high 1"):
        Measurement("k", low=2, high=1)
    with pytest.raises(ValueError, match="finite"):
        Measurement("k", high=math.nan)
    with pytest.raises(ValueError, match="non-empty name"):
        Measurement(" ")
    with pytest.raises(ValueError, match="declared twice"):
        Step("s", lambda ctx: None, (Measurement("a"), Measurement("a")))
    s = Step("s", lambda ctx: None)
    with pytest.raises(ValueError, match="repeated: s"):
        Session([s, s], out_dir=".", scenario="x", software_version="0")
    t = Step("t", lambda ctx: None, (Measurement("m"),))
    u = Step("u", lambda ctx: None, (Measurement("m"),))
    with pytest.raises(ValueError, match="'m' declared by steps 't' and 'u'"):
        Session([t, u], out_dir=".", scenario="x", software_version="0")


# --- outcomes --------------------------------------------------------------------------------

def test_all_pass_writes_a_valid_summary(tmp_path):
    @step("adjust", measurements=[Measurement("gain_adjustment.k_c", None, low=0.5, high=2.0)])
    def adjust(ctx):
        ctx.measure("gain_adjustment.k_c", 1.6)

    @step("seek")
    def seek(ctx):
        ctx.record_section("seek", SEEK_OK)

    result = run(tmp_path, [adjust, seek])
    assert result.outcome is Outcome.PASS and result.exit_code == 0 and result.error is None
    summary = read_summary(tmp_path / "run" / "summary.json")
    assert summary["outcome"] == "PASS"
    assert summary["seek"] == SEEK_OK
    assert summary["controller"] is None  # its step did not run: null, not missing
    assert summary["measurements"]["gain_adjustment.k_c"]["pass"] is True
    assert list(summary["durations_s"]) == ["adjust", "seek"]
    assert (tmp_path / "run" / "figures").is_dir()


def test_failed_measurement_stops_the_run_but_teardown_runs(tmp_path):
    ran = []

    @step("ram_trial", measurements=[Measurement("trial.max_error_mm_s", "mm/s", high=1 / 3)])
    def ram_trial(ctx):
        ctx.measure("trial.max_error_mm_s", 0.52)

    @step("flash", measurements=[Measurement("flash.verified", validator=bool)])
    def flash(ctx):
        ran.append("flash")

    @step("safe_mode")
    def safe_mode(ctx):
        ran.append("safe_mode")

    result = run(tmp_path, [ram_trial, flash], teardown=[safe_mode])
    assert result.outcome is Outcome.FAIL and result.exit_code == 1
    assert ran == ["safe_mode"]  # nothing flashed after a failed RAM trial
    assert "trial.max_error_mm_s = 0.52 mm/s outside limits <= 0.333333 mm/s" in result.error
    summary = read_summary(result.summary_path)
    assert summary["measurements"]["flash.verified"]["pass"] is None  # not taken
    assert summary["measurements"]["trial.max_error_mm_s"]["pass"] is False
    assert "flash" not in summary["durations_s"] and "safe_mode" in summary["durations_s"]


def test_declared_but_unrecorded_measurement_fails(tmp_path):
    lazy = Step("seek", lambda ctx: None, (Measurement("seek.residual_mm_s", "mm/s", high=1.0),))
    result = run(tmp_path, [lazy])
    assert result.outcome is Outcome.FAIL
    assert result.error == "seek: seek.residual_mm_s was declared but not recorded"


@pytest.mark.parametrize(
    ("exc", "outcome", "code"),
    [
        (CheckFailed("seek out of tolerance"), Outcome.FAIL, 1),
        (InfeasibleError("no controller meets ||W S|| < 1"), Outcome.FAIL, 1),
        (UsageError("bad scenario key"), Outcome.ERROR, 2),
        (ConfigError("plant.k missing"), Outcome.ERROR, 2),
        (LinkError("board did not answer"), Outcome.ERROR, 3),
        (XcpError("ERR_TIMEOUT on UPLOAD", code=0x10), Outcome.ERROR, 3),
        (KeyboardInterrupt(), Outcome.ABORTED, 130),
    ],
)
def test_exceptions_map_to_outcome_and_exit_code(tmp_path, exc, outcome, code):
    def boom(ctx):
        raise exc

    result = run(tmp_path, [Step("capture", boom)], teardown=[Step("safe", lambda ctx: None)])
    assert (result.outcome, result.exit_code) == (outcome, code)
    assert result.outcome.value in OUTCOMES
    assert result.error.startswith("capture: ")
    assert "\n" not in result.error
    # whatever happened, the files are consistent
    summary = read_summary(tmp_path / "run" / "summary.json")
    assert summary["outcome"] == outcome.value and summary["error"] == result.error
    assert "safe" in summary["durations_s"]


def test_ctrl_c_leaves_consistent_files_and_runs_teardown(tmp_path):
    calls = []

    def capture(ctx):
        ctx.event("calibration", "injection on", {"frequency_hz": 1200.0})
        raise KeyboardInterrupt

    result = run(tmp_path, [Step("capture", capture), Step("never", lambda c: calls.append(1))],
                 teardown=[Step("safe_mode", lambda c: calls.append("safe"))])
    assert result.outcome is Outcome.ABORTED and calls == ["safe"]
    events = json.loads((tmp_path / "run" / "events.json").read_text())
    assert [e["kind"] for e in events if e["kind"] == "calibration"] == ["calibration"]
    assert events[-1]["data"]["outcome"] == "ABORTED"
    assert not list((tmp_path / "run").glob(".*.tmp"))


def test_teardown_error_after_a_failure_is_reported_as_error(tmp_path):
    def fail(ctx):
        raise CheckFailed("seek out of tolerance")

    def unsafe(ctx):
        raise LinkError("no answer to SET_MODE safe")

    result = run(tmp_path, [Step("seek", fail)], teardown=[Step("safe_mode", unsafe)])
    assert result.outcome is Outcome.ERROR and result.exit_code == 3
    assert result.error == "safe_mode: no answer to SET_MODE safe"


def test_unexpected_exception_is_reraised_after_files_are_written(tmp_path):
    def bug(ctx):
        raise ZeroDivisionError("division by zero")

    with pytest.raises(ZeroDivisionError):
        run(tmp_path, [Step("estimate", bug)])
    summary = read_summary(tmp_path / "run" / "summary.json")
    assert summary["outcome"] == "ERROR"
    assert summary["error"] == "estimate: division by zero"


# --- context -------------------------------------------------------------------------------

def test_durations_follow_the_wall_clock(tmp_path):
    result = run(tmp_path, [Step("wait", lambda ctx: time.sleep(0.05)),
                            Step("quick", lambda ctx: None)])
    assert result.durations_s["wait"] >= 0.05
    assert result.durations_s["quick"] < result.durations_s["wait"]


def test_injected_clock_times_steps_and_events(tmp_path):
    now = [100.0]

    def tick(ctx):
        now[0] += 2.5
        ctx.event("flash", "bank 1 erased")

    result = run(tmp_path, [Step("erase", tick)], clock=lambda: now[0])
    assert result.durations_s == {"erase": 2.5}
    flash = [e for e in result.events if e.kind == "flash"][0]
    assert flash.t_s == 2.5 and flash.step == "erase"


def test_on_event_hook_sees_every_event_in_order(tmp_path):
    seen = []

    def flash(ctx):
        ctx.event("flash", "programming bank 1", {"bank": 1})
        ctx.event("flash", "CRC verified", {"crc32": 0xDEADBEEF})

    run(tmp_path, [Step("flash", flash)], on_event=lambda k, m, d: seen.append((k, m, d)))
    kinds = [k for k, _, _ in seen]
    assert kinds == ["step", "flash", "flash", "step", "session"]
    assert seen[1] == ("flash", "programming bank 1", {"bank": 1})
    assert seen[2][2] == {"crc32": 0xDEADBEEF}


def test_failing_hook_is_an_error_of_the_step(tmp_path):
    def hook(kind, message, data):
        if kind == "flash":
            raise LinkError("MCAP log channel closed")

    result = run(tmp_path, [Step("flash", lambda ctx: ctx.event("flash", "erase"))],
                 on_event=hook)
    assert result.outcome is Outcome.ERROR and "MCAP log channel closed" in result.error


def test_undeclared_measurement_and_unknown_plug_are_clear_errors(tmp_path):
    def sloppy(ctx):
        ctx.measure("not.declared", 1.0)

    with pytest.raises(ValueError, match="'not.declared' was not declared"):
        run(tmp_path, [Step("s", sloppy)])

    result = run(tmp_path, [Step("s", lambda ctx: ctx.plug("master"))], plugs={"board": 1})
    assert result.exit_code == 2 and "no plug named 'master' (plugs: board)" in result.error


def test_bad_section_is_reported_by_the_step_that_made_it(tmp_path):
    def seek(ctx):
        ctx.record_section("seek", {**SEEK_OK, "max_error_mm_s": float("nan")})

    result = run(tmp_path, [Step("seek", seek)])
    assert result.exit_code == 2
    assert "seek.max_error_mm_s" in result.error and "finite number" in result.error

    result = run(tmp_path, [Step("seek", lambda ctx: ctx.record_section("sek", SEEK_OK))])
    assert result.exit_code == 2 and "unknown section 'sek'" in result.error


def test_numpy_values_are_recorded_as_plain_json(tmp_path):
    np = pytest.importorskip("numpy")

    def adjust(ctx):
        ctx.measure("k_c", np.float64(1.6))
        ctx.write_json("history.json", {"gain": np.array([1.0, 1.5, 1.6])})

    result = run(tmp_path, [Step("adjust", adjust, (Measurement("k_c", low=1, high=2),))])
    assert result.outcome is Outcome.PASS
    assert json.loads((tmp_path / "run" / "history.json").read_text()) == {
        "gain": [1.0, 1.5, 1.6]}
    assert type(result.summary["measurements"]["k_c"]["value"]) is float


def test_board_identification_reaches_the_summary(tmp_path):
    result = run(tmp_path, [Step("identify", lambda ctx: ctx.set_board("FSB-1 sn 42", "1.0.3"))])
    assert (result.summary["board"], result.summary["firmware"]) == ("FSB-1 sn 42", "1.0.3")


# --- plugs -------------------------------------------------------------------------------------
class _Recorder(Plug):
    def __init__(self, name, log, fail_setup=False):
        self.name, self.log, self.fail_setup = name, log, fail_setup

    def setup(self):
        if self.fail_setup:
            raise LinkError(f"{self.name} does not answer")
        self.log.append(f"setup {self.name}")

    def teardown(self):
        self.log.append(f"teardown {self.name}")


def test_plugs_are_set_up_before_the_steps_and_torn_down_last_first_after_a_failure(tmp_path):
    log = []

    def failing(ctx):
        log.append("step")
        raise CheckFailed("out of tolerance")

    def summary_written(ctx):
        log.append("teardown step")

    result = run(tmp_path, [Step("s", failing)], teardown=[Step("t", summary_written)],
                 plugs={"link": _Recorder("link", log), "recording": _Recorder("rec", log)})
    assert result.exit_code == 1
    assert log == ["setup link", "setup rec", "step", "teardown step", "teardown rec",
                   "teardown link"]


def test_a_plug_that_cannot_be_set_up_runs_no_step_and_releases_the_others(tmp_path):
    log = []
    with pytest.raises(LinkError, match="rec does not answer"):
        run(tmp_path, [Step("s", lambda ctx: log.append("step"))],
            plugs={"link": _Recorder("link", log),
                   "recording": _Recorder("rec", log, fail_setup=True)})
    assert log == ["setup link", "teardown link"]
    assert not (tmp_path / "run" / "summary.json").exists()


def test_steps_see_the_options_and_hand_results_on_in_the_state(tmp_path):
    from types import SimpleNamespace

    def first(ctx):
        ctx.state.value = ctx.options.factor * 2

    def second(ctx):
        ctx.record_section("seek", {**SEEK_OK, "tracks": ctx.state.value})

    state = SimpleNamespace(value=None)
    result = run(tmp_path, [Step("a", first), Step("b", second)],
                 options=SimpleNamespace(factor=21), state=state)
    assert result.exit_code == 0 and state.value == 42
    assert result.summary["seek"]["tracks"] == 42

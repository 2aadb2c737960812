"""The bench's step framework: steps, declared measurements, a run context and a session.

The split follows OpenHTF: hardware sits behind *plugs* (:class:`Plug`: the board link, the
recording), set up before the first step and torn down after the last; the logic in *steps*
(a function of a :class:`RunContext`), which see the run's *options* and hand results to each
other in its *state* (both typed objects of the caller's); and the results are *declared
measurements* with units and limits, plus the summary sections of docs/summary.md. Output goes
through callbacks (``on_event``) and files in the run directory. No threads: steps run one
after the other in the caller's thread, so Ctrl-C arrives as :class:`KeyboardInterrupt` in the
step that was running.

A session ends with an :class:`Outcome`; the exit code of a step's exception comes from the
CLI's table, :data:`bench.errors.EXIT_CODES`:

========  =====  ==========================================================================
outcome   exit   when
========  =====  ==========================================================================
PASS      0      every step ran and every declared measurement is within its limits
FAIL      1      a measurement is outside its limits, a step raised
                 :class:`~bench.errors.CheckFailed`, or the design is infeasible
ERROR     3      the link or the board failed (:class:`~bench.errors.LinkError`,
                 :class:`protocol.XcpError`); 2 for a usage, configuration or data error
ABORTED   130    the operator pressed Ctrl-C
========  =====  ==========================================================================

After a failed or erroring step the remaining steps are skipped (so nothing is flashed after a
failed RAM trial); the *teardown* steps (safe mode, plots, report) always run. Whatever the
outcome, the session writes ``summary.json`` and ``events.json`` atomically.

Examples
--------
>>> from bench.steps import Measurement, Session, step
>>> @step("seek", measurements=[Measurement("seek.max_error_mm_s", "mm/s", high=1 / 3)])
... def seek(ctx):
...     ctx.measure("seek.max_error_mm_s", 0.21)
>>> result = Session([seek], out_dir=tmp_path, scenario="default",
...                  software_version="0.1.0").run()               # doctest: +SKIP
>>> result.outcome                                                 # doctest: +SKIP
<Outcome.PASS: 'PASS'>
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from enum import StrEnum
from pathlib import Path
from types import SimpleNamespace
from typing import Any

from bench.errors import EXIT_CHECK_FAILED, EXIT_INTERRUPTED, EXIT_LINK, exit_code_for
from bench.files import atomic_write
from bench.summary import (
    build_summary,
    to_jsonable,
    validate_section,
    write_summary,
)

__all__ = [
    "EXIT_ABORTED",
    "Event",
    "EventHook",
    "MeasuredValue",
    "Measurement",
    "Outcome",
    "Plug",
    "RunContext",
    "RunResult",
    "Session",
    "Step",
    "step",
]

log = logging.getLogger("fineseek.steps")

EXIT_ABORTED = EXIT_INTERRUPTED
"""Exit code of an aborted run (the shell's convention for SIGINT)."""

EventHook = Callable[[str, str, Mapping[str, Any]], None]
"""``on_event(kind, message, data)``: called for every event, in order, in the step's thread."""


class Outcome(StrEnum):
    """How a session ended."""

    PASS = "PASS"
    FAIL = "FAIL"
    ERROR = "ERROR"
    ABORTED = "ABORTED"


def _utc_now() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def _finite(name: str, value: float | None) -> float | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"measurement limit {name} must be a finite number, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class Measurement:
    """A declared measurement: what a step promises to record, with its unit and limits.

    Parameters
    ----------
    name : str
        Unique name within the session, dotted by area (``"seek.max_error_mm_s"``).
    unit : str, optional
        Unit of the value as shown to the operator (``"mm/s"``, ``"Hz"``, ``"1"``).
    low, high : float, optional
        Inclusive limits; a value passes when ``low <= value <= high``. Either may be omitted.
    validator : callable, optional
        ``validator(value) -> bool`` for checks limits cannot express (a boolean that must be
        true, a string that must match). Applied in addition to the limits.
    doc : str
        One sentence for the report: what is measured and why the limit is what it is.
    """

    name: str
    unit: str | None = None
    low: float | None = None
    high: float | None = None
    validator: Callable[[Any], bool] | None = None
    doc: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise ValueError("a measurement needs a non-empty name")
        object.__setattr__(self, "low", _finite(f"{self.name}.low", self.low))
        object.__setattr__(self, "high", _finite(f"{self.name}.high", self.high))
        if self.low is not None and self.high is not None and self.low > self.high:
            raise ValueError(
                f"measurement {self.name}: low limit {self.low:g} is above high {self.high:g}"
            )

    @property
    def has_limits(self) -> bool:
        return self.low is not None or self.high is not None

    def check(self, value: Any) -> bool:
        """Return True when ``value`` passes the limits and the validator.

        A value that is not a finite real number fails numeric limits (NaN never passes).
        """
        if self.has_limits:
            if isinstance(value, bool) or not isinstance(value, int | float):
                return False
            if not math.isfinite(value):
                return False
            if self.low is not None and value < self.low:
                return False
            if self.high is not None and value > self.high:
                return False
        if self.validator is not None:
            return bool(self.validator(value))
        return True

    def limits_text(self) -> str:
        """The limits as an operator reads them: ``"<= 0.3333 mm/s"``, ``"[0.99, 1.01]"``."""
        unit = f" {self.unit}" if self.unit else ""
        if self.low is not None and self.high is not None:
            return f"[{self.low:.6g}, {self.high:.6g}]{unit}"
        if self.low is not None:
            return f">= {self.low:.6g}{unit}"
        if self.high is not None:
            return f"<= {self.high:.6g}{unit}"
        if self.validator is not None:
            return getattr(self.validator, "__doc__", None) or "checked"
        return "recorded"


@dataclass(frozen=True)
class MeasuredValue:
    """The record of one declared measurement after the run.

    ``passed`` is None when the measurement was not taken because its step did not run.
    """

    measurement: Measurement
    step: str
    value: Any = None
    passed: bool | None = None

    def as_dict(self) -> dict[str, Any]:
        """The measurement as stored in ``summary.json['measurements']``."""
        m = self.measurement
        value = self.value
        if isinstance(value, float) and not math.isfinite(value):
            value = None  # JSON has no NaN; the failed check is in "pass"
        entry: dict[str, Any] = {
            "value": to_jsonable(value), "unit": m.unit, "low": m.low, "high": m.high,
            "pass": self.passed, "step": self.step, "doc": m.doc,
        }
        if m.validator is not None:
            entry["check"] = m.limits_text()
        return entry


@dataclass(frozen=True)
class Event:
    """One entry of the session's event log.

    Attributes
    ----------
    t_s : float
        Seconds since the session started.
    time_utc : str
        Wall-clock time, ISO 8601 UTC.
    step : str or None
        The step that was running, None outside steps.
    kind : str
        Category: ``"step"``, ``"measurement"``, ``"calibration"``, ``"flash"``, ...
    message : str
        One line for the operator.
    data : dict
        JSON-compatible details.
    """

    t_s: float
    time_utc: str
    step: str | None
    kind: str
    message: str
    data: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {"t_s": self.t_s, "time_utc": self.time_utc, "step": self.step,
                "kind": self.kind, "message": self.message, "data": self.data}


class Plug:
    """Hardware or a service the steps use, owning its lifetime (OpenHTF's plugs).

    The :class:`Session` calls :meth:`setup` on every plug, in the order given, before the
    first step, and :meth:`teardown` on every plug it set up, in reverse order, after the
    teardown steps and the summary, whatever happened. A plug that fails to set up ends the
    session before any step runs: the plugs already set up are torn down and the error
    propagates (no summary is written for a run that never started).
    """

    def setup(self) -> None:
        """Acquire the resource (open, connect)."""

    def teardown(self) -> None:
        """Release it (close, disconnect); called once, after a successful :meth:`setup`."""


@dataclass(frozen=True)
class Step:
    """One unit of work of a bench run.

    Parameters
    ----------
    name : str
        Unique within the session; the key of its entry in ``durations_s``.
    func : callable
        ``func(ctx: RunContext) -> None``. It records its declared measurements with
        :meth:`RunContext.measure` and its results with :meth:`RunContext.record_section`
        or in the typed :attr:`RunContext.state`.
    measurements : sequence of Measurement
        What the step promises to record. A declared measurement the step does not record
        counts as failed (a check that was not made has not passed).
    doc : str
        One line for the report; defaults to the function's docstring.
    """

    name: str
    func: Callable[[RunContext], None]
    measurements: tuple[Measurement, ...] = ()
    doc: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise ValueError("a step needs a non-empty name")
        if not callable(self.func):
            raise ValueError(f"step {self.name}: func must be callable")
        object.__setattr__(self, "measurements", tuple(self.measurements))
        names = [m.name for m in self.measurements]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ValueError(f"step {self.name}: measurement declared twice: {sorted(dup)}")
        if not self.doc:
            doc = (getattr(self.func, "__doc__", None) or "").strip().splitlines()
            object.__setattr__(self, "doc", doc[0] if doc else "")

    def __call__(self, ctx: RunContext) -> None:
        self.func(ctx)


def step(name: str | None = None, *,
         measurements: Iterable[Measurement] = ()) -> Callable[[Callable[..., None]], Step]:
    """Decorator turning ``func(ctx)`` into a :class:`Step` (name defaults to the function's).

    Examples
    --------
    >>> @step("adjust", measurements=[Measurement("gain_adjustment.k_c", "1", low=0.5, high=2)])
    ... def adjust(ctx):
    ...     ctx.measure("gain_adjustment.k_c", 1.6)
    """

    def wrap(func: Callable[..., None]) -> Step:
        return Step(name or func.__name__, func, tuple(measurements))

    return wrap


class RunContext:
    """What a running step sees: the run directory, plugs, shared state, and the recorders.

    Created by :class:`Session`; steps never build one.

    Attributes
    ----------
    out_dir : pathlib.Path
        The run directory (exists).
    figures_dir : pathlib.Path
        ``out_dir / "figures"`` (exists); the report embeds every PNG in it.
    options : object
        What the run was asked to do (the session's ``options``: the run's
        :class:`~bench.run_steps.RunOptions`).
    state : object
        Results handed from one step to the next (the session's ``state``: the run's
        :class:`~bench.run_steps.RunState`; a ``SimpleNamespace`` if none was given).
    step_name : str or None
        The step currently running.
    """

    def __init__(self, session: Session) -> None:
        self._session = session
        self.out_dir: Path = session.out_dir
        self.figures_dir: Path = session.out_dir / "figures"
        self.options: Any = session.options
        self.state: Any = session.state
        self.step_name: str | None = None
        self._declared: dict[str, Measurement] = {}

    # -- hardware and metadata ------------------------------------------------------------
    def plug(self, name: str) -> Any:
        """The plug (board link, emulator, instrument) registered under ``name``.

        Raises
        ------
        bench.errors.UsageError
            When the session has no such plug.
        """
        try:
            return self._session.plugs[name]
        except KeyError:
            from bench.errors import UsageError

            known = ", ".join(sorted(self._session.plugs)) or "none"
            raise UsageError(
                f"step {self.step_name}: no plug named {name!r} (plugs: {known})"
            ) from None

    def set_board(self, board: str | None = None, firmware: str | None = None) -> None:
        """Record the board's identification and firmware version for the summary/report."""
        if board is not None:
            self._session.board = str(board)
        if firmware is not None:
            self._session.firmware = str(firmware)

    @property
    def logger(self) -> logging.Logger:
        """A logger named after the running step (``fineseek.step.<name>``)."""
        return logging.getLogger(f"fineseek.step.{self.step_name or 'session'}")

    # -- recorders --------------------------------------------------------------------------
    def measure(self, name: str, value: Any) -> bool:
        """Record a declared measurement of the running step and check it.

        Parameters
        ----------
        name : str
            A measurement the running step declared.
        value : object
            The value in the declared unit (numbers, booleans, strings; numpy scalars are
            converted).

        Returns
        -------
        bool
            Whether the value is within limits (the session fails the run if not).

        Raises
        ------
        ValueError
            When the running step did not declare ``name`` (a programming error).
        """
        m = self._declared.get(name)
        if m is None:
            declared = ", ".join(self._declared) or "none"
            raise ValueError(
                f"step {self.step_name}: measurement {name!r} was not declared "
                f"(declared: {declared})"
            )
        value = to_jsonable(value)
        passed = m.check(value)
        self._session._measured[name] = MeasuredValue(m, self.step_name or "", value, passed)
        unit = f" {m.unit}" if m.unit else ""
        verdict = "pass" if passed else f"FAIL (limits {m.limits_text()})"
        self.event("measurement", f"{name} = {_fmt(value)}{unit}: {verdict}",
                   {"name": name, "value": value, "pass": passed})
        return passed

    def record_section(self, name: str, data: Mapping[str, Any]) -> None:
        """Store one summary section (``"seek"``, ``"controller"``, ...; docs/summary.md).

        The section is checked against the contract now, so a bad value is reported by the
        step that produced it.

        Raises
        ------
        bench.summary.SummaryError
            When ``name`` is unknown or ``data`` breaks the contract.
        """
        data = to_jsonable(data)
        validate_section(name, data)
        self._session.sections[name] = data

    def event(self, kind: str, message: str, data: Mapping[str, Any] | None = None) -> Event:
        """Log an event (calibration, flash, ...) and pass it to every ``on_event`` hook.

        Parameters
        ----------
        kind : str
            Category, e.g. ``"calibration"`` or ``"flash"``.
        message : str
            One line for the operator.
        data : mapping, optional
            JSON-compatible details (numpy values are converted).
        """
        return self._session._emit(kind, message, data)

    # -- files -------------------------------------------------------------------------------
    def path(self, name: str) -> Path:
        """``out_dir / name``; the parent directories are created."""
        p = self.out_dir / name
        p.parent.mkdir(parents=True, exist_ok=True)
        return p

    def write_text(self, name: str, text: str) -> Path:
        """Write a text file in the run directory atomically (never half-written)."""
        return atomic_write(self.path(name), text)

    def write_json(self, name: str, data: Any) -> Path:
        """Write JSON (numpy values converted, no NaN) in the run directory atomically."""
        text = json.dumps(to_jsonable(data), indent=2, allow_nan=False) + "\n"
        return self.write_text(name, text)


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


@dataclass
class RunResult:
    """What a session produced.

    Attributes
    ----------
    outcome : Outcome
    exit_code : int
        0 PASS, 1 FAIL, 2 usage/configuration error, 3 link/board error, 130 aborted.
    error : str or None
        One line saying why the run did not pass.
    durations_s : dict
        Wall time of each step that ran, in seconds, in run order.
    measurements : dict
        Every declared measurement (taken or not) by name.
    sections : dict
        The summary sections the steps recorded.
    events : list of Event
    summary : dict
        The summary as written to ``summary.json``.
    summary_path : pathlib.Path or None
    exception : BaseException or None
        The exception that ended the run, if any.
    """

    outcome: Outcome
    exit_code: int
    error: str | None
    durations_s: dict[str, float]
    measurements: dict[str, MeasuredValue]
    sections: dict[str, Any]
    events: list[Event]
    summary: dict[str, Any]
    summary_path: Path | None
    exception: BaseException | None = None

    @property
    def failed_measurements(self) -> list[MeasuredValue]:
        return [m for m in self.measurements.values() if m.passed is False]


def _classify(exc: BaseException) -> tuple[Outcome, int, bool]:
    """Map an exception from a step to (outcome, exit code, expected?) by the CLI's table
    (:data:`bench.errors.EXIT_CODES`); one the table does not know is an unexpected ERROR."""
    code = exit_code_for(exc)
    if code is None:
        return Outcome.ERROR, EXIT_LINK, False
    outcome = {EXIT_CHECK_FAILED: Outcome.FAIL, EXIT_ABORTED: Outcome.ABORTED}.get(
        code, Outcome.ERROR)
    return outcome, code, True


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


class Session:
    """Runs steps in order, records everything, and writes ``summary.json``/``events.json``.

    Parameters
    ----------
    steps : sequence of Step
        The work, in order. A step that fails (a measurement out of limits, an exception)
        stops the run: the later steps are skipped.
    out_dir : path-like
        The run directory; created if needed, with a ``figures/`` folder.
    scenario : str
        The scenario's name or file path (for the summary and the report).
    software_version : str
        fineseek's version.
    teardown : sequence of Step
        Steps that always run after ``steps``, whatever happened (safe mode, plots, report).
        Their measurements and durations are recorded like any other's.
    plugs : mapping, optional
        Hardware and services the steps use, by name (:meth:`RunContext.plug`); a
        :class:`Plug` among them is set up and torn down by the session.
    options : object, optional
        What the run was asked to do, for the steps (:attr:`RunContext.options`).
    state : object, optional
        Where the steps hand results on (:attr:`RunContext.state`; default an empty
        ``SimpleNamespace``).
    on_event : callable or sequence of callables, optional
        ``hook(kind, message, data)`` called for every event (the MCAP log channel, a
        progress display). An exception in a hook ends the step like any other error.
    board, firmware : str, optional
        Known identification; steps can set it later with :meth:`RunContext.set_board`.
    clock : callable
        Monotonic clock in seconds (tests may inject one).
    """

    def __init__(
        self,
        steps: Sequence[Step],
        *,
        out_dir: str | Path,
        scenario: str,
        software_version: str,
        teardown: Sequence[Step] = (),
        plugs: Mapping[str, Any] | None = None,
        options: Any = None,
        state: Any = None,
        on_event: EventHook | Sequence[EventHook] | None = None,
        board: str | None = None,
        firmware: str | None = None,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        self.steps = tuple(steps)
        self.teardown = tuple(teardown)
        every = self.steps + self.teardown
        names = [s.name for s in every]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"step names must be unique; repeated: {', '.join(dup)}")
        declared: dict[str, str] = {}
        for s in every:
            for m in s.measurements:
                if m.name in declared:
                    raise ValueError(
                        f"measurement {m.name!r} declared by steps {declared[m.name]!r} "
                        f"and {s.name!r}"
                    )
                declared[m.name] = s.name
        if not scenario:
            raise ValueError("scenario must name the scenario or its file")
        self.out_dir = Path(out_dir)
        self.scenario = str(scenario)
        self.software_version = str(software_version)
        self.plugs = dict(plugs or {})
        self.options = options
        self.state = SimpleNamespace() if state is None else state
        if on_event is None:
            self._hooks: list[EventHook] = []
        elif callable(on_event):
            self._hooks = [on_event]
        else:
            self._hooks = list(on_event)
        self.board = board
        self.firmware = firmware
        self.sections: dict[str, Any] = {}
        self._clock = clock
        self._t0 = 0.0
        self._events: list[Event] = []
        self._measured: dict[str, MeasuredValue] = {}
        self._ctx: RunContext | None = None

    def add_event_hook(self, hook: EventHook) -> None:
        """Register another ``on_event(kind, message, data)`` hook."""
        self._hooks.append(hook)

    def _emit(self, kind: str, message: str, data: Mapping[str, Any] | None) -> Event:
        if not kind or not isinstance(kind, str):
            raise ValueError("an event needs a kind")
        payload = to_jsonable(dict(data or {}))
        ev = Event(
            t_s=self._clock() - self._t0, time_utc=_utc_now(),
            step=self._ctx.step_name if self._ctx else None,
            kind=kind, message=str(message), data=payload,
        )
        self._events.append(ev)
        log.info("[%s] %s", kind, message)
        for hook in self._hooks:
            hook(kind, ev.message, payload)
        return ev

    def _run_step(self, ctx: RunContext, s: Step, durations: dict[str, float]
                  ) -> tuple[Outcome, int, str | None, BaseException | None, bool]:
        """Run one step; return (outcome, exit code, error line, exception, expected?)."""
        ctx.step_name = s.name
        ctx._declared = {m.name: m for m in s.measurements}
        t = self._clock()
        outcome, code, error = Outcome.PASS, 0, None
        raised: BaseException | None = None
        expected = True
        try:
            self._emit("step", f"{s.name}: started", {"step": s.name})
            s(ctx)
        except BaseException as exc:  # every way out of a step is recorded
            raised = exc
            outcome, code, expected = _classify(exc)
            if outcome is Outcome.ABORTED:
                error = f"{s.name}: interrupted by the operator"
            else:
                error = f"{s.name}: {_one_line(exc)}"
            if not expected:
                log.exception("step %s raised an unexpected exception", s.name)
        finally:
            durations[s.name] = self._clock() - t
        if outcome is Outcome.PASS:
            missing = [m for m in s.measurements if m.name not in self._measured]
            for m in missing:
                self._measured[m.name] = MeasuredValue(m, s.name, None, False)
            bad = [self._measured[m.name] for m in s.measurements
                   if self._measured[m.name].passed is False]
            if bad:
                first = bad[0]
                outcome, code = Outcome.FAIL, EXIT_CHECK_FAILED
                if first.value is None and first.measurement in missing:
                    error = f"{s.name}: {first.measurement.name} was declared but not recorded"
                else:
                    unit = f" {first.measurement.unit}" if first.measurement.unit else ""
                    error = (f"{s.name}: {first.measurement.name} = {_fmt(first.value)}{unit} "
                             f"outside limits {first.measurement.limits_text()}")
        with _quiet_hooks(self):
            verdict = "passed" if outcome is Outcome.PASS else outcome.value
            self._emit("step", f"{s.name}: {verdict} in {durations[s.name]:.3f} s",
                       {"step": s.name, "outcome": outcome.value,
                        "duration_s": durations[s.name]})
        ctx.step_name = None
        ctx._declared = {}
        return outcome, code, error, raised, expected

    def run(self) -> RunResult:
        """Set the plugs up, run the steps, then the teardown, write the summary and the event
        log, and tear the plugs down.

        Returns
        -------
        RunResult
            The outcome, exit code, measurements, durations and events.

        Raises
        ------
        Exception
            An exception that is neither a bench, XCP nor design error (a bug) is re-raised
            after the files are written, so that its traceback is not lost.
        """
        ready = self._setup_plugs()
        try:
            result = self._run()
        except BaseException:
            self._teardown_plugs(ready, raising=False)
            raise
        self._teardown_plugs(ready, raising=True)
        return result

    def _setup_plugs(self) -> list[Plug]:
        ready: list[Plug] = []
        try:
            for plug in self.plugs.values():
                if isinstance(plug, Plug):
                    plug.setup()
                    ready.append(plug)
        except BaseException:
            self._teardown_plugs(ready, raising=False)
            raise
        return ready

    @staticmethod
    def _teardown_plugs(ready: list[Plug], *, raising: bool) -> None:
        """Tear every plug down, last first; the first failure is raised after all of them
        were tried (when ``raising``), else logged."""
        first: BaseException | None = None
        for plug in reversed(ready):
            try:
                plug.teardown()
            except BaseException as exc:  # the others must still be released
                log.warning("tearing down plug %s failed: %s", type(plug).__name__, exc)
                first = first or exc
        if first is not None and raising:
            raise first

    def _run(self) -> RunResult:
        self.out_dir.mkdir(parents=True, exist_ok=True)
        (self.out_dir / "figures").mkdir(exist_ok=True)
        self._t0 = self._clock()
        started = _utc_now()
        ctx = RunContext(self)
        self._ctx = ctx
        durations: dict[str, float] = {}
        outcome, code, error = Outcome.PASS, 0, None
        unexpected: BaseException | None = None
        first_exc: BaseException | None = None
        rank = {Outcome.PASS: 0, Outcome.FAIL: 1, Outcome.ERROR: 2, Outcome.ABORTED: 3}

        def merge(o: Outcome, c: int, e: str | None, x: BaseException | None,
                  expected: bool) -> None:
            # The worst outcome wins (a link error in teardown after a failed check is an
            # ERROR: the board may not be in its safe state); the first exception is kept.
            nonlocal outcome, code, error, unexpected, first_exc
            if rank[o] > rank[outcome]:
                outcome, code, error = o, c, e
            if x is not None and first_exc is None:
                first_exc = x
            if x is not None and not expected and unexpected is None:
                unexpected = x

        for s in self.steps:
            if outcome is not Outcome.PASS:
                break
            merge(*self._run_step(ctx, s, durations))
        skipped = [s for s in self.steps if s.name not in durations]
        for s in skipped:
            for m in s.measurements:
                self._measured.setdefault(m.name, MeasuredValue(m, s.name))
        if skipped:
            with _quiet_hooks(self):
                self._emit("step", "skipped after " + outcome.value + ": "
                           + ", ".join(s.name for s in skipped),
                           {"skipped": [s.name for s in skipped]})
        for s in self.teardown:
            merge(*self._run_step(ctx, s, durations))

        measurements = {}
        for s in self.steps + self.teardown:
            for m in s.measurements:
                measurements[m.name] = self._measured.get(m.name, MeasuredValue(m, s.name))
        with _quiet_hooks(self):
            self._emit("session", f"outcome {outcome.value}" + (f": {error}" if error else ""),
                       {"outcome": outcome.value, "exit_code": code})
        self._ctx = None
        summary = build_summary(
            outcome=outcome.value, error=error, software_version=self.software_version,
            scenario=self.scenario, board=self.board, firmware=self.firmware,
            started_utc=started, finished_utc=_utc_now(), sections=self.sections,
            durations_s=durations,
            measurements={k: v.as_dict() for k, v in measurements.items()},
        )
        summary_path = write_summary(self.out_dir / "summary.json", summary)
        atomic_write(self.out_dir / "events.json",
                          json.dumps([e.as_dict() for e in self._events], indent=2,
                                     allow_nan=False) + "\n")
        result = RunResult(outcome, code, error, durations, measurements, dict(self.sections),
                           list(self._events), summary, summary_path, first_exc)
        if unexpected is not None:
            raise unexpected
        return result


class _quiet_hooks:
    """Session-level bookkeeping events must not turn a finished step into an error: a hook
    failure there is logged instead of raised."""

    def __init__(self, session: Session) -> None:
        self._session = session

    def __enter__(self) -> None:
        return None

    def __exit__(self, exc_type: Any, exc: BaseException | None, tb: Any) -> bool:
        if exc_type is None or not issubclass(exc_type, Exception):
            return False
        log.warning("an on_event hook failed: %s", exc)
        return True

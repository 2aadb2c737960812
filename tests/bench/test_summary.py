"""summary.json: the contract of the issue, validated on write and on read, written atomically."""

from __future__ import annotations

import copy
import json
import os

import numpy as np
import pytest

from bench.errors import EXIT_USAGE, UsageError
from bench.summary import SummaryError, build_summary, read_summary, write_summary

# A seek test that passed, as schema version 2 writes it: each figure with its check.
SEEK_PASS = {
    "tracks": 200, "tracking_error_mm_s": 0.81, "max_error_mm_s": 0.21, "residual_mm_s": 0.42,
    "pass": True,
    "checks": {
        "tracking_error_mm_s": {"label": "tracking error during the move",
                                "limit": "tolerance", "limit_mm_s": 1.0, "pass": True},
        "max_error_mm_s": {"label": "track-following error at a rotation harmonic",
                           "limit": "v_emx", "limit_mm_s": 1 / 3, "pass": True},
        "residual_mm_s": {"label": "residual at arrival", "limit": "tolerance",
                          "limit_mm_s": 1.0, "pass": True},
    },
    "verdict": "pass",
}


# The paper's controller (16) on the same seek: out of the tolerance during the move and at
# arrival.
SEEK_PAPER = {
    "tracks": 200, "tracking_error_mm_s": 1.97, "max_error_mm_s": 0.2, "residual_mm_s": 1.09,
    "pass": False,
    "checks": {
        "tracking_error_mm_s": {"label": "tracking error during the move",
                                "limit": "tolerance", "limit_mm_s": 1.0, "pass": False},
        "max_error_mm_s": {"label": "track-following error at a rotation harmonic",
                           "limit": "v_emx", "limit_mm_s": 1 / 3, "pass": True},
        "residual_mm_s": {"label": "residual at arrival", "limit": "tolerance",
                          "limit_mm_s": 1.0, "pass": False},
    },
    "verdict": "FAIL: tracking error during the move 1.97 mm/s > tolerance 1 mm/s; residual "
               "at arrival 1.09 mm/s > tolerance 1 mm/s",
}


def full_summary() -> dict:
    """A complete summary as a full run on the paper's DVD 12X drive would write it."""
    return build_summary(
        outcome="PASS", software_version="0.1.0", scenario="default",
        started_utc="2025-01-01T10:00:00.000Z", finished_utc="2025-01-01T10:00:41.000Z",
        board="fineseek emulated board", firmware="1.0.0",
        sections={
            "gain_adjustment": {"k_c": 1.6, "k_delta": 0.625, "iterations": 4,
                                "frequency_hz": 1170.0},
            "disturbance": {
                "3600": {"harmonics": [{"frequency_hz": 60.0, "amplitude_mm_s": 1.9}],
                         "disks": 3},
                "7200": {"harmonics": [{"frequency_hz": 120.0, "amplitude_mm_s": 3.8},
                                       {"frequency_hz": 240.0, "amplitude_mm_s": 0.4}],
                         "disks": 3},
            },
            "weight": {"num": [2.7e3, 4.24e5, 1.07e7], "den": [1.0, 942.5, 2.84e5, 2.68e7]},
            "controller": {"num": [1.0, 2.0], "den": [1.0, 3.0, 4.0], "order": 2,
                           "gamma": 0.93, "lambda": 0.01, "robust_gamma_worst": 0.97,
                           "crossover_hz": 2100.0},
            "discrete": {"rate_hz": 500000.0, "format": "FSQ29-DF1",
                         "sections": [{"b": [536870912, 0, 0], "a": [0, 0], "shift": 0}]},
            "flash": {"bank": 1, "crc32": 0xDEADBEEF, "verified": True},
            "seek": SEEK_PASS,
            "seek_comparison": {"designed": {**SEEK_PASS, "source": "final_seek"},
                                "paper": SEEK_PAPER},
        },
        durations_s={"identify": 0.1, "adjust": 2.5},
        measurements={"seek.max_error_mm_s": {
            "value": 0.21, "unit": "mm/s", "low": None, "high": 1 / 3, "pass": True,
            "step": "seek", "doc": "peak velocity error in the scoring window"}},
    )


# Every key the contract names, written out here (not taken from the code's schema).
CONTRACT_KEYS = [
    "outcome", "software_version", "scenario", "measurements", "durations_s",
    "gain_adjustment.k_c", "gain_adjustment.k_delta", "gain_adjustment.iterations",
    "gain_adjustment.frequency_hz",
    "disturbance.7200.harmonics", "disturbance.7200.disks",
    "disturbance.7200.harmonics.0.frequency_hz", "disturbance.7200.harmonics.0.amplitude_mm_s",
    "weight.num", "weight.den",
    "controller.num", "controller.den", "controller.order", "controller.gamma",
    "controller.lambda", "controller.robust_gamma_worst", "controller.crossover_hz",
    "discrete.rate_hz", "discrete.format", "discrete.sections",
    "flash.bank", "flash.crc32", "flash.verified",
    "seek.tracks", "seek.tracking_error_mm_s", "seek.max_error_mm_s", "seek.residual_mm_s",
    "seek.pass", "seek.checks", "seek.verdict", "seek.checks.tracking_error_mm_s",
    "seek.checks.max_error_mm_s.limit_mm_s", "seek.checks.residual_mm_s.pass",
    "seek_comparison.designed", "seek_comparison.paper",
    "seek_comparison.paper.tracking_error_mm_s", "seek_comparison.designed.checks",
    "gain_adjustment", "disturbance", "weight", "controller", "discrete", "flash", "seek",
    "seek_comparison",
]


def _parent(data: dict, dotted: str):
    parts = dotted.split(".")
    node = data
    for p in parts[:-1]:
        node = node[int(p)] if isinstance(node, list) else node[p]
    return node, parts[-1]


def _shown(dotted: str) -> str:
    # list indices are shown as [i]: disturbance.7200.harmonics[0].frequency_hz
    return dotted.replace(".0.", "[0].")


def test_round_trip_preserves_every_value(tmp_path):
    data = full_summary()
    path = write_summary(tmp_path / "summary.json", data)
    assert read_summary(path) == data
    assert json.loads(path.read_text())["flash"]["crc32"] == 3735928559


@pytest.mark.parametrize("key", CONTRACT_KEYS)
def test_a_missing_contract_key_is_named(tmp_path, key):
    data = full_summary()
    parent, last = _parent(data, key)
    del parent[last]
    path = tmp_path / "summary.json"
    path.write_text(json.dumps(data))
    with pytest.raises(UsageError) as info:
        read_summary(path)
    msg = str(info.value)
    assert f"key '{_shown(key)}'" in msg and "missing" in msg
    assert str(path) in msg and "\n" not in msg
    assert info.value.exit_code == EXIT_USAGE


@pytest.mark.parametrize(
    ("key", "bad", "expected"),
    [
        ("controller.gamma", "0.9", "a finite number"),
        ("controller.order", 4.0, "an integer"),
        ("seek.pass", 1, "true or false"),
        ("seek.tracks", 0, "an integer >= 1"),
        ("flash.crc32", 2**32, "an integer in [0, 4294967295]"),
        ("gain_adjustment.k_c", -1.6, "a number > 0"),
        ("weight.den", [], "a non-empty list"),
        ("weight.den", [0.0, 1.0], "leading coefficient"),
        ("discrete.sections", [{"b": [1, 0], "a": [0, 0], "shift": 0}], "list of 3"),
        ("outcome", "OK", "one of PASS, FAIL, ERROR, ABORTED"),
        ("durations_s.adjust", -0.1, "seconds"),
    ],
)
def test_a_wrong_type_is_named_with_what_was_expected(tmp_path, key, bad, expected):
    data = full_summary()
    parent, last = _parent(data, key)
    parent[last] = bad
    with pytest.raises(SummaryError) as info:
        write_summary(tmp_path / "summary.json", data)
    assert f"key '{_shown(key) if key != 'discrete.sections' else 'discrete.sections[0].b'}'" \
        in str(info.value)
    assert expected in str(info.value)


def test_disturbance_keys_must_be_rpm(tmp_path):
    data = full_summary()
    data["disturbance"]["12X"] = data["disturbance"].pop("7200")
    with pytest.raises(SummaryError, match=r"disturbance\.12X': the key must be the rotation"):
        write_summary(tmp_path / "s.json", data)


def test_sections_of_steps_that_did_not_run_are_null(tmp_path):
    data = build_summary(outcome="ERROR", error="identify: board did not answer",
                         software_version="0.1.0", scenario="harsh.toml",
                         started_utc="2025-01-01T10:00:00Z")
    read_back = read_summary(write_summary(tmp_path / "summary.json", data))
    assert read_back["seek"] is None and read_back["flash"] is None
    assert read_back["error"] == "identify: board did not answer"


def test_numpy_values_are_written_as_json_numbers(tmp_path):
    data = full_summary()
    data["controller"]["num"] = np.array([1.5, 2.5])
    data["controller"]["order"] = np.int64(2)
    data["seek"]["pass"] = np.bool_(True)
    back = read_summary(write_summary(tmp_path / "summary.json", data))
    assert back["controller"]["num"] == [1.5, 2.5] and back["controller"]["order"] == 2
    assert back["seek"]["pass"] is True


def test_nan_is_refused_on_write_and_on_read(tmp_path):
    data = full_summary()
    data["seek"]["residual_mm_s"] = float("nan")
    with pytest.raises(SummaryError, match=r"seek\.residual_mm_s.*got nan"):
        write_summary(tmp_path / "summary.json", data)
    (tmp_path / "nan.json").write_text(
        json.dumps(full_summary()).replace('"residual_mm_s": 0.42', '"residual_mm_s": NaN'))
    with pytest.raises(SummaryError, match="NaN is not a JSON number"):
        read_summary(tmp_path / "nan.json")


def test_invalid_summary_leaves_the_previous_file_untouched(tmp_path):
    path = write_summary(tmp_path / "summary.json", full_summary())
    before = path.read_bytes()
    bad = copy.deepcopy(full_summary())
    del bad["controller"]["gamma"]
    with pytest.raises(SummaryError):
        write_summary(path, bad)
    assert path.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["summary.json"]  # no temporary left behind


def test_interrupted_write_leaves_the_previous_file_untouched(tmp_path, monkeypatch):
    path = write_summary(tmp_path / "summary.json", full_summary())
    before = path.read_bytes()

    def crash(*args):
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", crash)
    changed = full_summary()
    changed["outcome"] = "FAIL"
    with pytest.raises(KeyboardInterrupt):
        write_summary(path, changed)
    assert path.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["summary.json"]


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (None, "no such file"),
        ("{\"outcome\": ", "not valid JSON (line 1, column 13"),
        ("[1, 2]", "key '(top level)': expected an object"),
        (b"\xff\xfe", "cannot read"),
    ],
)
def test_unreadable_files_give_one_line(tmp_path, content, message):
    path = tmp_path / "summary.json"
    if isinstance(content, bytes):
        path.write_bytes(content)
    elif content is not None:
        path.write_text(content)
    with pytest.raises(SummaryError) as info:
        read_summary(path)
    assert message in str(info.value) and "\n" not in str(info.value)


def test_build_summary_refuses_unknown_sections():
    with pytest.raises(ValueError, match="unknown summary section"):
        build_summary(outcome="PASS", software_version="0", scenario="x",
                      started_utc="t", sections={"seeek": {}})


def test_written_files_are_readable_by_others_under_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        path = write_summary(tmp_path / "summary.json", full_summary())
    finally:
        os.umask(old)
    assert path.stat().st_mode & 0o777 == 0o644

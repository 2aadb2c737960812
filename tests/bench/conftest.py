"""Shared helpers for the bench's end-to-end tests: the CLI run in-process or as a
subprocess."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from bench.cli import main

REPO = Path(__file__).resolve().parents[2]
HARSH = REPO / "examples" / "harsh_12x.toml"


def fineseek_exe() -> list[str]:
    exe = Path(sys.executable).with_name("fineseek")
    return [str(exe)] if exe.exists() else [shutil.which("fineseek") or "fineseek"]


def run_cli(*args: str) -> int:
    """``fineseek ARGS`` in this process; returns the exit code."""
    return main([str(a) for a in args])


def spawn(*args: str, **kw) -> subprocess.Popen:
    """``fineseek ARGS`` as a subprocess (text pipes)."""
    return subprocess.Popen([*fineseek_exe(), *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"}, **kw)


@pytest.fixture(scope="session")
def default_run(tmp_path_factory) -> Path:
    """One `fineseek run --fast` on the default scenario, shared by the tests that read it."""
    out = tmp_path_factory.mktemp("run") / "default"
    code = run_cli("run", "--fast", "--out", out)
    assert code == 0, (out / "summary.json").read_text()
    return out


OFFBOX = REPO / "examples" / "offbox_12x.toml"


def run_cli_json(*args: str) -> tuple[int, dict]:
    """``fineseek --json ARGS`` in this process: the exit code and the decoded stdout."""
    import contextlib
    import io
    import json

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(["--json", *map(str, args)])
    return code, json.loads(buf.getvalue())


@pytest.fixture(scope="session")
def sweep_run(tmp_path_factory) -> tuple[Path, dict]:
    """One `fineseek sweep --fast --json` on the default scenario: its directory and output."""
    out = tmp_path_factory.mktemp("sweep") / "default"
    code, data = run_cli_json("sweep", "--fast", "--out", out)
    assert code == 0, (out / "summary.json").read_text()
    return out, data


@pytest.fixture(scope="session")
def identify_run(tmp_path_factory) -> Path:
    """One `fineseek run --fast --identify` on the default scenario."""
    out = tmp_path_factory.mktemp("run") / "identify"
    code = run_cli("run", "--fast", "--identify", "--out", out)
    assert code == 0, (out / "summary.json").read_text()
    return out

"""The foreign board's seed/key library (tests/data/foreign_key.c), compiled with ``cc`` for
the tests that need one, and the algorithm in Python to check it against."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

SOURCE = Path(__file__).parent / "data" / "foreign_key.c"


def build(directory: Path) -> Path:
    """Compile the library into ``directory``; skip the test if there is no C compiler."""
    cc = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    if cc is None:
        pytest.skip("no C compiler (cc) to build the seed/key library")
    out = directory / "libforeign_key.so"
    subprocess.run([cc, "-shared", "-fPIC", "-O1", "-o", str(out), str(SOURCE)], check=True,
                   capture_output=True)
    return out


def expected_key(privilege: int, seed: bytes) -> bytes:
    """What foreign_key.c computes, written again from its comment."""
    return bytes(((b ^ 0xA5) + 7 * privilege + i) & 0xFF for i, b in enumerate(seed)) + b"\x3c"


@pytest.fixture(scope="session")
def key_library(tmp_path_factory) -> Path:
    return build(tmp_path_factory.mktemp("keylib"))

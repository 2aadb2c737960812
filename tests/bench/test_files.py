"""Files the bench writes: whole or not at all, readable by the colleagues they are for."""

from __future__ import annotations

import os

import pytest

from bench.errors import UsageError
from bench.files import AtomicFile, atomic_write, write_output


@pytest.fixture
def umask_022():
    old = os.umask(0o022)
    yield
    os.umask(old)


@pytest.mark.parametrize("data", [b"\x00\x01 image", "design.json text\n"])
def test_a_written_file_is_whole_and_readable_by_others(tmp_path, umask_022, data):
    path = atomic_write(tmp_path / "out", data)
    assert path.stat().st_mode & 0o777 == 0o644
    assert (path.read_bytes() if isinstance(data, bytes) else path.read_text()) == data
    assert os.listdir(tmp_path) == ["out"]


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "summary.json"
    path.write_text("old")
    with pytest.raises(RuntimeError), AtomicFile(path, binary=False) as f:
        f.stream.write("half of the new")
        raise RuntimeError("interrupted")
    assert path.read_text() == "old"
    assert os.listdir(tmp_path) == ["summary.json"]


def test_an_output_that_cannot_be_written_is_one_usage_line(tmp_path):
    with pytest.raises(UsageError) as info:
        write_output(tmp_path / "missing" / "design.json", "{}")
    assert "cannot write" in str(info.value) and "\n" not in str(info.value)

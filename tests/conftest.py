"""Settings every test shares."""

from __future__ import annotations

import pytest


@pytest.fixture(autouse=True)
def _private_embedded_flash(tmp_path_factory, monkeypatch):
    """Each test's embedded board keeps its flash in a file of its own (a factory-fresh board
    per test, as before the flash outlived the process), never in the user's state
    directory."""
    path = tmp_path_factory.mktemp("flash") / "embedded-board.flash"
    monkeypatch.setenv("FINESEEK_FLASH_FILE", str(path))
    yield path

"""Settings every test shares."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session", autouse=True)
def _session_embedded_flash(tmp_path_factory):
    """Session-scoped fixtures (a shared ``fineseek run``) are set up before any test's own
    fixtures: their embedded board keeps its flash in the session's temporary directory, a
    factory-fresh file, never in the user's state directory."""
    path = tmp_path_factory.mktemp("session-flash") / "embedded-board.flash"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("FINESEEK_FLASH_FILE", str(path))
        yield path


@pytest.fixture(autouse=True)
def _private_embedded_flash(tmp_path_factory, monkeypatch):
    """Each test's embedded board keeps its flash in a file of its own (a factory-fresh board
    per test, as before the flash outlived the process), never in the user's state
    directory."""
    path = tmp_path_factory.mktemp("flash") / "embedded-board.flash"
    monkeypatch.setenv("FINESEEK_FLASH_FILE", str(path))
    yield path

"""Settings every test shares."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session", autouse=True)
def _session_embedded_flash():
    """Session-scoped fixtures (the shared ``fineseek run``, ``fineseek sweep``) are set up
    before any test's own fixtures: their embedded board keeps its flash in memory
    (``:memory:``), a factory-fresh board for each command as before the flash outlived the
    process. A shared file would hand one fixture's flashed controller to the next (the
    sweep would then identify the plant through the run's controller), and the user's state
    directory is never touched."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("FINESEEK_FLASH_FILE", ":memory:")
        yield


@pytest.fixture(autouse=True)
def _private_embedded_flash(tmp_path_factory, monkeypatch):
    """Each test's embedded board keeps its flash in a file of its own (a factory-fresh board
    per test, as before the flash outlived the process), never in the user's state
    directory."""
    path = tmp_path_factory.mktemp("flash") / "embedded-board.flash"
    monkeypatch.setenv("FINESEEK_FLASH_FILE", str(path))
    yield path

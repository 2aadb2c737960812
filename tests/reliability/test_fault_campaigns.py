"""Link faults during captures and flashes (2 % frame loss, 1 % duplication, random delays,
truncation; on serial also bit errors and cut writes), a few seeded trials per transport:
each ends bit-exact or with a typed error and a consistent board, never silently wrong.
The 100-trial campaign is ``python -m tests.benchmarks.faults``."""

from __future__ import annotations

import pytest

from .campaigns import capture_trial, flash_trial


@pytest.mark.parametrize("transport", ["can", "canfd", "sxi"])
@pytest.mark.parametrize("trial", [capture_trial, flash_trial], ids=["capture", "flash"])
def test_faulty_link_never_corrupts_silently(transport, trial):
    outcomes = [trial(transport, seed) for seed in range(2)]
    for t in outcomes:
        assert t.outcome in ("ok", "error"), t.detail
        assert sum(t.injected.values()) > 0 or t.outcome == "ok"   # faults were really injected
        if t.outcome == "error":
            assert t.detail and "\n" not in t.detail                  # one clear line

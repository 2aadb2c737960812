"""The README's example output is what `fineseek run --fast` gives on the default scenario.

The README shows the run's figures (K_c, gamma, the controller image's CRC-32, the seek's
errors); a change anywhere in the chain (kernel, estimation, synthesis, discretization,
packing) that moves one of them must show here, not go unnoticed. The expected values are
read from the README itself, so the document and the product cannot drift apart.
"""

from __future__ import annotations

import json
import re

from .conftest import REPO


def _readme_figures() -> dict[str, str]:
    text = (REPO / "README.md").read_text(encoding="utf-8")
    patterns = {
        "k_c": r"K_c = ([0-9.]+)",
        "gamma": r"order \d+, gamma ([0-9.]+)",
        "crc32": r"CRC-32 ([0-9A-F]{8})",
        "tracking": r"tracking ([0-9.]+) mm/s, harmonic",
        "harmonic": r"harmonic ([0-9.]+) mm/s, residual",
        "residual": r"residual ([0-9.]+) mm/s -> pass",
    }
    found = {}
    for key, pattern in patterns.items():
        match = re.search(pattern, text)
        assert match, f"the README's example output has no {key} ({pattern})"
        found[key] = match.group(1)
    return found


def _rounded_like(value: float, shown: str) -> str:
    """``value`` with as many decimals as the README shows."""
    decimals = len(shown.split(".")[1]) if "." in shown else 0
    return f"{value:.{decimals}f}"


def test_the_default_run_gives_the_figures_the_readme_shows(default_run):
    shown = _readme_figures()
    summary = json.loads((default_run / "summary.json").read_text())
    assert summary["outcome"] == "PASS"
    got = {
        "k_c": summary["gain_adjustment"]["k_c"],
        "gamma": summary["controller"]["gamma"],
        "tracking": summary["seek"]["tracking_error_mm_s"],
        "harmonic": summary["seek"]["max_error_mm_s"],
        "residual": summary["seek"]["residual_mm_s"],
    }
    for key, value in got.items():
        assert _rounded_like(value, shown[key]) == shown[key], (key, value, shown[key])
    assert f"{summary['flash']['crc32']:08X}" == shown["crc32"]

"""Real design results (design.pipeline on the paper's DVD 12X configuration) through the
summary contract, the loop Bode plot and the report, cross-checked against design.verify."""

from __future__ import annotations

import numpy as np
import pytest

from bench import plots
from bench.report import build_report
from bench.summary import discrete_section, read_summary, write_summary
from tests.bench.test_summary import full_summary


@pytest.fixture(scope="module")
def design():
    from design.config import DesignConfig
    from design.pipeline import run_design

    cfg = DesignConfig.default()
    return cfg, run_design(cfg)


def test_design_json_maps_onto_the_summary_contract(tmp_path, design):
    cfg, result = design
    d = result.to_dict()
    summary = full_summary()
    summary["weight"] = d["weight"]
    summary["controller"] = {k: d["controller"][k] for k in (
        "num", "den", "order", "gamma", "lambda", "robust_gamma_worst", "crossover_hz")}
    q = d["discrete"]
    summary["discrete"] = discrete_section(q["rate_hz"], q["format"]["name"], q["sections"],
                                           q["shifts"], q["gain"])
    back = read_summary(write_summary(tmp_path / "summary.json", summary))
    assert back["controller"]["order"] == result.synthesis.order
    assert back["discrete"]["sections"][0]["b"] == q["sections"][0][:3]
    assert back["discrete"]["sections"][1]["shift"] == q["shifts"][1]
    assert back["controller"]["crossover_hz"] == sorted(back["controller"]["crossover_hz"])


def test_bode_band_agrees_with_the_independent_verification(tmp_path, design):
    cfg, result = design
    syn = result.synthesis
    f = np.logspace(-1, 5, 1500)
    plants = [cfg.plant.tf()] + [cfg.plant.tf(a) for a in cfg.plant.vertices()]
    loops = plots.loop_responses(syn.controller, plants, f)
    band = plots.loop_band(loops)
    w = np.abs(result.weight(2j * np.pi * f))
    # worst ||W S|| over nominal + vertices from the plot's band vs design.verify's sweep
    # (which also covers random samples of the box: ours can only be lower or equal)
    ours = float(np.max(band["S"][1] * w))
    assert ours == pytest.approx(syn.verification.worst_ws, rel=0.01)
    assert ours <= syn.verification.worst_ws * 1.001
    assert ours < 1.0  # the design meets ||W S||inf < 1 on the box, visible on the plot


def test_report_of_a_real_design(tmp_path, design):
    cfg, result = design
    d = result.to_dict()
    run = tmp_path / "run"
    (run / "figures").mkdir(parents=True)
    summary = full_summary()
    summary["controller"] = {k: d["controller"][k] for k in (
        "num", "den", "order", "gamma", "lambda", "robust_gamma_worst", "crossover_hz")}
    write_summary(run / "summary.json", summary)
    text = build_report(run).read_text()
    assert f"{d['controller']['crossover_hz'][-1]:.4g}" in text
    assert f"{d['controller']['lambda']:.4g}" in text

"""`fineseek campaign`: a population of drives, each on its own emulated board, through the
bench's gain adjustment and seek test, on Dask or in process.

What a user sees: the same table whatever the number of workers (8 drives on 2 local workers
agree exactly with the same drives run one by one in this process), a yield with a confidence
interval that brackets it, a self-contained report, a consistent partial campaign and exit 130
after Ctrl-C, and one line with exit 2 or 3 and nothing written for bad input.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import time
from pathlib import Path

import pytest

from bench.campaign.population import draw_drive, load_population, parse_population
from bench.campaign.results import clopper_pearson, read_table

from .conftest import REPO, fineseek_exe, run_cli

EXAMPLE = REPO / "examples" / "population.toml"

SMALL = """
[population]
drives = {drives}
seed = 11
speeds_rpm = [7200]

[actuator]
k = {{ distribution = "normal", mean = 918.4, sd = 137.8, low = 550.0, high = 1300.0 }}
alpha = {{ distribution = "uniform", low = 380.0, high = 460.0 }}
beta = 179000.0

[disk]
eccentricity_um = {{ distribution = "loguniform", low = 0.5, high = 8.0 }}
harmonic_decay = 0.6
harmonics = 6
"""


def small(tmp_path: Path, drives: int = 8) -> Path:
    path = tmp_path / "population.toml"
    path.write_text(SMALL.format(drives=drives))
    return path


@pytest.fixture(scope="module")
def design(default_run) -> Path:
    """The design.json of one `fineseek run --fast` (the default drive)."""
    return default_run / "design.json"


def one_line_error(err: str) -> str:
    lines = [line for line in err.strip().splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("fineseek: error: "), err
    return lines[0]


# ---------------------------------------------------------------------------------------------
# the population file


def test_the_example_population_reads_and_its_drives_are_in_range():
    pop = load_population(EXAMPLE)
    assert pop.drives == 200 and pop.speeds_rpm == (7200.0,)
    for i in range(50):
        d = draw_drive(pop, i)
        assert 550.0 <= d.k <= 1300.0 and 300.0 <= d.alpha <= 540.0
        assert 130000.0 <= d.beta <= 230000.0
        assert 0.5e-6 <= d.eccentricity_m <= 8e-6 and 0.45 <= d.harmonic_decay <= 0.75
        amps = d.harmonics_m_s(7200)
        assert len(amps) == 8 and amps[0] == pytest.approx(2 * math.pi * 120 * d.eccentricity_m)
        assert d.harmonics_m_s(3600)[0] == pytest.approx(amps[0] / 2)


def test_a_drive_depends_on_the_seed_and_its_index_alone(tmp_path):
    few = load_population(small(tmp_path, drives=10))
    many = parse_population(SMALL.format(drives=5000))
    assert draw_drive(few, 7) == draw_drive(many, 7)
    assert draw_drive(few, 7) != draw_drive(few, 8)
    other_seed = parse_population(SMALL.format(drives=10).replace("seed = 11", "seed = 12"))
    assert draw_drive(other_seed, 7) != draw_drive(few, 7)
    # another distribution for alpha leaves every other quantity of every drive as it was
    changed = parse_population(SMALL.format(drives=10).replace(
        'alpha = { distribution = "uniform", low = 380.0, high = 460.0 }', "alpha = 400.0"))
    for i in range(10):
        a, b = draw_drive(few, i), draw_drive(changed, i)
        assert b.alpha == 400.0
        assert (a.k, a.eccentricity_m, a.disk_seed) == (b.k, b.eccentricity_m, b.disk_seed)


def test_distributions_stay_in_their_range_and_spread_as_asked():
    import numpy as np

    pop = parse_population(SMALL.format(drives=2000))
    k = np.array([draw_drive(pop, i).k for i in range(2000)])
    assert k.min() >= 550.0 and k.max() <= 1300.0
    assert abs(np.mean(k) - 918.4) < 15.0 and 120.0 < np.std(k) < 150.0
    ecc = np.log([draw_drive(pop, i).eccentricity_m for i in range(2000)])
    # log-uniform: uniform in log over [log 0.5 um, log 8 um]
    assert abs(np.mean(ecc) - np.log(2e-6)) < 0.05


BAD = [
    ("[population]\ndrives = 0\nseed = 1\n", "[population] drives"),
    ("[population]\ndrives = 3\n", "[population] seed"),
    ("[populaton]\ndrives = 3\n", "[populaton]"),
    ("[population]\ndrives = 3\nseed = 1\nspeeds_rpm = [100]\n", "speeds_rpm[0]"),
    ("[population]\ndrives = 3\nseed = 1\n[actuator]\nkk = 1.0\n", "[actuator] kk"),
    ("[population]\ndrives = 3\nseed = 1\n[actuator]\nk = \"big\"\n", "[actuator] k"),
    ("[population]\ndrives = 3\nseed = 1\n[actuator]\n"
     "k = { distribution = \"normal\", mean = 900.0, sd = 90.0 }\n", "[actuator] k"),
    ("[population]\ndrives = 3\nseed = 1\n[actuator]\n"
     "k = { distribution = \"gamma\", low = 1.0, high = 2.0 }\n", "[actuator] k"),
    ("[population]\ndrives = 3\nseed = 1\n[actuator]\nk = 900.0\nalpha = 420.0\n"
     "beta = 179000.0\n[disk]\neccentricity_um = 1.0\n"
     "harmonic_decay = { distribution = \"uniform\", low = 0.5, high = 1.5 }\n",
     "[disk] harmonic_decay"),
    ("[population]\ndrives = 3\nseed = 1\n[actuator]\nk = 900.0\nalpha = 420.0\n"
     "beta = 179000.0\n[disk]\nharmonic_decay = 0.5\n", "[disk] eccentricity_um"),
    ("not toml at all = = =\n", "not valid TOML"),
]


@pytest.mark.parametrize(("text", "named"), BAD)
def test_a_bad_population_is_one_line_naming_the_key_exit_2_nothing_written(
        tmp_path, capsys, text, named):
    pop = tmp_path / "bad.toml"
    pop.write_text(text)
    out = tmp_path / "campaign"
    code = run_cli("campaign", "--population", pop, "--design", tmp_path / "none.json",
                   "--out", out)
    assert code == 2
    line = one_line_error(capsys.readouterr().err)
    assert named in line and "bad.toml" in line
    assert not out.exists()


def test_a_missing_or_broken_design_is_exit_2_and_nothing_written(tmp_path, capsys):
    out = tmp_path / "campaign"
    pop = small(tmp_path)
    assert run_cli("campaign", "--population", pop, "--design", tmp_path / "nope.json",
                   "--out", out) == 2
    assert "no such file" in one_line_error(capsys.readouterr().err)
    broken = tmp_path / "design.json"
    broken.write_text(json.dumps({"k_c": 1.6, "controller": {}}))
    assert run_cli("campaign", "--population", pop, "--design", broken, "--out", out) == 2
    assert "not a design.json" in one_line_error(capsys.readouterr().err)
    assert not out.exists()


def test_an_out_directory_in_use_is_exit_2(tmp_path, capsys, design):
    used = tmp_path / "used"
    used.mkdir()
    (used / "drives.parquet").write_bytes(b"an earlier campaign")
    assert run_cli("campaign", "--population", small(tmp_path), "--design", design,
                   "--out", used) == 2
    assert "not an empty directory" in one_line_error(capsys.readouterr().err)
    assert (used / "drives.parquet").read_bytes() == b"an earlier campaign"
    assert sorted(p.name for p in used.iterdir()) == ["drives.parquet"]


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_an_unreachable_scheduler_is_exit_3_and_nothing_written(tmp_path, capsys, design):
    out = tmp_path / "campaign"
    code = run_cli("campaign", "--population", small(tmp_path), "--design", design,
                   "--scheduler", f"tcp://127.0.0.1:{_closed_port()}", "--connect-timeout",
                   "1", "--out", out)
    assert code == 3
    assert "scheduler" in one_line_error(capsys.readouterr().err)
    assert not out.exists()
    assert run_cli("campaign", "--population", small(tmp_path), "--design", design,
                   "--scheduler", "localhost:8786", "--out", out) == 2
    assert "--scheduler" in one_line_error(capsys.readouterr().err)
    assert not out.exists()


# ---------------------------------------------------------------------------------------------
# a campaign


def test_the_yield_interval_is_clopper_pearsons():
    # the closed forms at the ends, and a textbook value (n = 10, x = 5: 0.187 to 0.813)
    assert clopper_pearson(20, 20) == (pytest.approx(0.025 ** (1 / 20)), 1.0)
    assert clopper_pearson(0, 20) == (0.0, pytest.approx(1 - 0.025 ** (1 / 20)))
    lo, hi = clopper_pearson(5, 10)
    assert lo == pytest.approx(0.1871, abs=1e-4) and hi == pytest.approx(0.8129, abs=1e-4)


def _context(population: Path, design: Path):
    from bench.campaign.controller import load_design
    from bench.campaign.drive import CampaignContext
    from bench.plan import load_config, run_plan

    cfg = load_config(None)
    plan = run_plan(cfg)
    pop = load_population(population)
    pop = pop.with_speeds(pop.speeds_rpm or (plan.estimate.target_rpm,))
    return CampaignContext(pop, load_design(design), cfg, plan)


def test_eight_drives_on_two_workers_agree_exactly_with_the_drives_one_by_one(
        tmp_path, capsys, design):
    from bench.campaign.drive import run_drive

    pop = small(tmp_path, drives=8)
    out = tmp_path / "campaign"
    assert run_cli("campaign", "--population", pop, "--design", design, "--workers", "2",
                   "--out", out, "--json") == 0
    printed = json.loads(capsys.readouterr().out)
    rows = read_table(out / "drives.parquet")
    assert [r["drive"] for r in rows] == list(range(8))
    ctx = _context(pop, design)
    for row in rows:
        alone = run_drive(ctx, row["drive"])       # in this process, no Dask
        assert alone == row, row["drive"]
    # what --json and campaign.json say is what the table holds
    passed = sum(r["passed"] for r in rows)
    assert printed["drives"] == 8 and printed["passed"] == passed
    assert printed["yield"] == passed / 8
    lo, hi = printed["yield_ci"]
    assert 0.0 <= lo <= printed["yield"] <= hi <= 1.0
    scored = [r for r in rows if r["outcome"] != "error"]
    assert printed["worst"]["worst_over_limit"] == max(r["worst_over_limit"] for r in scored)
    summary = json.loads((out / "campaign.json").read_text())
    assert summary["status"] == "complete" and summary["drives_done"] == 8
    assert summary["executor"] == {"kind": "local-cluster", "workers": 2,
                                   "scheduler": summary["executor"]["scheduler"]}
    assert summary["results"]["passed"] == passed
    # every drive went through the gain adjustment and the seek test, scored by its limits
    tol, v_emx = summary["limits_mm_s"]["tolerance"], summary["limits_mm_s"]["v_emx"]
    assert (tol, v_emx) == (1.0, pytest.approx(1.0 / 3, rel=1e-3))
    for r in rows:
        assert r["k_c"] == pytest.approx(r["k"] / 574.0, rel=0.03)
        if r["stage"] in ("", "seek"):
            assert r["passed"] == (r["tracking_error_mm_s"] <= tol
                                   and r["residual_mm_s"] <= tol
                                   and r["max_error_mm_s"] <= v_emx)
    # the report stands alone: figures inline, nothing fetched
    html = (out / "report.html").read_text()
    assert "data:image/png;base64," in html and "src=\"http" not in html
    assert f"{passed} of 8 drives passed" in html
    worst = printed["worst"]["drive"]
    assert (out / "worst" / f"drive-{worst:06d}.toml").is_file()
    assert not list(out.rglob("*.part"))


def test_without_a_design_the_default_drive_is_designed_as_run_does(tmp_path, capsys):
    out = tmp_path / "campaign"
    assert run_cli("campaign", "--population", small(tmp_path, drives=1), "--workers", "0",
                   "--out", out, "--json") == 0
    printed = json.loads(capsys.readouterr().out)
    summary = json.loads((out / "design" / "summary.json").read_text())
    assert summary["outcome"] == "PASS"
    assert summary["gain_adjustment"]["k_c"] == pytest.approx(918.4 / 574.0, rel=0.01)
    assert (out / "design.json").read_bytes() == (out / "design" / "design.json").read_bytes()
    campaign = json.loads((out / "campaign.json").read_text())
    assert campaign["design"]["default"] is True
    assert campaign["executor"]["kind"] == "in-process"
    assert printed["drives"] == 1


def test_ctrl_c_leaves_complete_rows_and_exits_130(tmp_path, design):
    out = tmp_path / "campaign"
    drives = 400
    proc = subprocess.Popen(
        [*fineseek_exe(), "campaign", "--population", str(small(tmp_path, drives=drives)),
         "--design", str(design), "--workers", "2", "--checkpoint", "1", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
        # as from a terminal: a test run started in the background (`pytest &`) ignores
        # SIGINT, and a child inherits that and keeps running through the Ctrl-C
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 120
        while not (out / "drives.parquet").exists():
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no checkpoint within 120 s"
            time.sleep(0.2)
        time.sleep(1.0)
        os.killpg(proc.pid, signal.SIGINT)      # Ctrl-C in a terminal: the whole group
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert err.strip() == "fineseek: interrupted", err
    summary = json.loads((out / "campaign.json").read_text())
    rows = read_table(out / "drives.parquet")
    assert summary["status"] == "interrupted"
    assert 0 < len(rows) == summary["drives_done"] < drives
    indices = [r["drive"] for r in rows]
    assert len(set(indices)) == len(indices) and all(0 <= i < drives for i in indices)
    for r in rows:   # only complete rows
        assert r["outcome"] in ("pass", "fail", "error") and r["passed"] is not None
        assert r["outcome"] == "error" or r["k_c"] is not None
    assert not list(out.rglob("*.part"))


def test_resume_completes_an_interrupted_campaign_as_if_it_had_not_stopped(tmp_path, design):
    from bench.campaign.results import write_table

    pop = small(tmp_path, drives=4)
    whole = tmp_path / "whole"
    assert run_cli("campaign", "--population", pop, "--design", design, "--workers", "0",
                   "--out", whole) == 0
    rows = read_table(whole / "drives.parquet")
    # what Ctrl-C leaves: some complete rows, status interrupted
    part = tmp_path / "part"
    assert run_cli("campaign", "--population", pop, "--design", design, "--workers", "0",
                   "--out", part) == 0
    write_table(part / "drives.parquet", [rows[0], rows[2]], [7200.0])
    summary = json.loads((part / "campaign.json").read_text())
    summary["status"] = "interrupted"
    (part / "campaign.json").write_text(json.dumps(summary))
    assert run_cli("campaign", "--resume", part, "--workers", "0") == 0
    assert read_table(part / "drives.parquet") == rows
    resumed = json.loads((part / "campaign.json").read_text())
    assert resumed["status"] == "complete" and resumed["resumed"]["drives_kept"] == 2
    assert resumed["results"]["passed"] == sum(r["passed"] for r in rows)
    # a complete campaign, or other inputs, are not resumed
    assert run_cli("campaign", "--resume", part, "--workers", "0") == 2
    assert run_cli("campaign", "--resume", whole, "--population", pop) == 2

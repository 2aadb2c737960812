"""report.html: self-contained, escaped, complete; `fineseek report` exit codes and atomicity."""

from __future__ import annotations

import base64
import json
import re
from html.parser import HTMLParser

import pytest

import bench.cli
from bench.errors import UsageError
from bench.report import STANDARD_FIGURES, build_report
from bench.steps import Measurement, Session, Step
from bench.summary import write_summary
from tests.bench.test_summary import SEEK_PASS, full_summary

PNG_1PX = base64.b64decode(
    "iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAYAAAAfFcSJAAAADUlEQVR42mP8z8BQDwAEhQGAhKmMIQAAAABJRU5ErkJggg=="
)
HOSTILE = '<script>alert("x")</script>&'


class _Collector(HTMLParser):
    """Collects tags, attributes, text; checks that every opened element is closed."""

    VOID = {"meta", "img", "br", "hr", "link", "input"}

    def __init__(self) -> None:
        super().__init__()
        self.stack: list[str] = []
        self.tags: list[tuple[str, dict]] = []
        self.text: list[str] = []
        self.errors: list[str] = []

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))
        if tag not in self.VOID:
            self.stack.append(tag)

    def handle_endtag(self, tag):
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"unbalanced </{tag}> (open: {self.stack[-3:]})")
        else:
            self.stack.pop()

    def handle_data(self, data):
        self.text.append(data)


def parse(html_text: str) -> _Collector:
    c = _Collector()
    c.feed(html_text)
    c.close()
    assert not c.errors and not c.stack, (c.errors, c.stack)
    return c


@pytest.fixture
def main(monkeypatch):
    """The real CLI entry point, with only this command registered (other subcommands land
    separately and must not make this test depend on them)."""
    monkeypatch.setattr(bench.cli, "COMMANDS", ["report"])
    return bench.cli.main


def make_run(tmp_path, summary=None, figures=("seek", "loop_bode", "extra_view"),
             events=True):
    run = tmp_path / "run"
    (run / "figures").mkdir(parents=True)
    write_summary(run / "summary.json", summary or full_summary())
    for stem in figures:
        (run / "figures" / f"{stem}.png").write_bytes(PNG_1PX + stem.encode())
    if events:
        (run / "events.json").write_text(json.dumps([
            {"t_s": 1.25, "time_utc": "2025-01-01T10:00:01Z", "step": "flash",
             "kind": "flash", "message": "bank 1 programmed, CRC 0xDEADBEEF",
             "data": {"bank": 1}},
        ]))
    return run


def test_report_is_self_contained_and_complete(tmp_path):
    run = make_run(tmp_path)
    out = build_report(run)
    assert out == run / "report.html"
    text = out.read_text()
    doc = parse(text)
    # no external resources of any kind
    for tag, attrs in doc.tags:
        for attr in ("src", "href"):
            value = attrs.get(attr)
            if value is not None:
                assert value.startswith(("data:", "#")), (tag, attr, value[:40])
        assert tag not in ("script", "link", "iframe")
    assert "@import" not in text and "url(" not in text
    # every figure embedded byte for byte, in the standard order, then the others
    imgs = [a["src"] for t, a in doc.tags if t == "img"]
    decoded = [base64.b64decode(src.split(",", 1)[1]) for src in imgs]
    assert decoded == [PNG_1PX + b"loop_bode", PNG_1PX + b"seek", PNG_1PX + b"extra_view"]
    body = " ".join(doc.text)
    assert STANDARD_FIGURES["seek"] in body and "extra view" in body
    # the summary table, the measurements, the durations, the event log
    for expected in ("PASS", "fineseek emulated board", "1.0.0", "0.1.0",
                     "2025-01-01T10:00:00.000Z", "1.6", "0.625", "1170", "7200 rpm",
                     "3.8", "FSQ29-DF1", "536870912", "0xDEADBEEF", "200 tracks", "0.21",
                     "0.42", "seek.max_error_mm_s", "≤ 0.3333", "identify", "2.500",
                     "bank 1 programmed", "2700 s² + 4.24×10⁵ s + 1.07×10⁷"):
        assert expected in body, expected


def test_every_string_from_the_run_is_escaped(tmp_path):
    summary = full_summary()
    summary["scenario"] = HOSTILE
    summary["board"] = HOSTILE
    summary["measurements"]["seek.max_error_mm_s"]["doc"] = HOSTILE
    summary["durations_s"][HOSTILE] = 0.5
    run = make_run(tmp_path, summary)
    (run / "events.json").write_text(json.dumps(
        [{"t_s": 0.0, "step": HOSTILE, "kind": "flash", "message": HOSTILE,
          "data": {"note": HOSTILE}}]))
    (run / "figures" / "captions.json").write_text(json.dumps({"seek.png": HOSTILE}))
    text = build_report(run).read_text()
    assert "<script" not in text
    doc = parse(text)
    assert sum(HOSTILE in t for t in doc.text) >= 6  # shown verbatim, as text


def test_outcome_banner_and_steps_that_did_not_run(tmp_path):
    summary = full_summary()
    summary.update(outcome="FAIL", error="ram_trial: trial.max_error_mm_s = 0.52 mm/s outside "
                   "limits <= 0.333 mm/s", flash=None, seek=None)
    text = build_report(make_run(tmp_path, summary, figures=(), events=False)).read_text()
    assert 'class="banner FAIL"' in text and "0.52 mm/s outside" in text
    assert text.count("Not run") == 3          # flash, seek, and the sweep it did not run
    assert "No figures in this run directory" in text and "No event log" in text


def test_a_session_run_directory_rebuilds_into_a_report(tmp_path):
    def seek(ctx):
        ctx.measure("seek.residual_mm_s", 0.4)
        ctx.record_section("seek", SEEK_PASS)
        ctx.event("flash", "RAM trial passed")
        (ctx.figures_dir / "seek.png").write_bytes(PNG_1PX)

    Session([Step("seek", seek, (Measurement("seek.residual_mm_s", "mm/s", high=1.0),))],
            out_dir=tmp_path / "run", scenario="default", software_version="0.1.0").run()
    text = build_report(tmp_path / "run").read_text()
    assert "RAM trial passed" in text and "seek.residual_mm_s" in text
    assert text.count("data:image/png;base64,") == 1


def test_cli_report_writes_the_file_and_prints_its_path(tmp_path, capsys, main):
    run = make_run(tmp_path)
    out = tmp_path / "elsewhere.html"
    assert main(["report", str(run), "-o", str(out)]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    assert out.read_text().startswith("<!DOCTYPE html>")
    assert not (run / "report.html").exists()


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        (lambda run: (run / "summary.json").unlink(), "summary.json: no such file"),
        (lambda run: (run / "summary.json").write_text("{\"outcome\": \"PA"), "not valid JSON"),
        (lambda run: (run / "summary.json").write_text(
            (run / "summary.json").read_text().replace('"gamma"', '"gama"')),
         "key 'controller.gamma': missing"),
        (lambda run: (run / "figures" / "seek.png").write_bytes(b"GIF89a..."),
         "seek.png: not a PNG image"),
        (lambda run: (run / "events.json").write_text("{\"kind\": 1}"),
         "events.json: expected a list of events"),
        (lambda run: (run / "events.json").write_text('[{"kind": "flash"}]'),
         "event 0: 'message' must be a string"),
        (lambda run: (run / "figures" / "captions.json").write_text("[1]"),
         "captions.json: expected an object"),
    ],
)
def test_bad_inputs_exit_2_with_one_line_and_keep_the_old_report(tmp_path, capsys, main,
                                                                  damage, message):
    run = make_run(tmp_path)
    assert main(["report", str(run)]) == 0
    before = (run / "report.html").read_bytes()
    capsys.readouterr()
    damage(run)
    assert main(["report", str(run)]) == 2
    err = capsys.readouterr().err
    assert message in err
    assert len(err.strip().splitlines()) == 1 and err.startswith("fineseek: error: ")
    assert (run / "report.html").read_bytes() == before
    assert not [p for p in run.iterdir() if p.name.startswith(".")]


def test_cli_refuses_a_missing_run_directory_or_output_folder(tmp_path, capsys, main):
    assert main(["report", str(tmp_path / "nope")]) == 2
    assert "no such run directory" in capsys.readouterr().err
    run = make_run(tmp_path)
    assert main(["report", str(run), "-o", str(tmp_path / "no" / "r.html")]) == 2
    assert "no such directory for the report" in capsys.readouterr().err


def test_build_report_raises_usage_error_for_a_directory_output(tmp_path):
    run = make_run(tmp_path)
    with pytest.raises(UsageError, match="is a directory"):
        build_report(run, run / "figures")


def test_figure_numbers_and_links_match(tmp_path):
    text = build_report(make_run(tmp_path)).read_text()
    anchors = re.findall(r'href="#(fig-\d+)"', text)
    ids = re.findall(r'<figure id="(fig-\d+)"', text)
    assert anchors == ids == ["fig-1", "fig-2", "fig-3"]


def test_a_run_directory_of_schema_version_1_still_rebuilds(tmp_path):
    """Runs written before the seek test scored its tracking error (no seek.checks, no
    seek_comparison) are read with their own contract and still make a report."""
    summary = full_summary()
    summary["schema_version"] = 1
    summary["seek"] = {"tracks": 200, "max_error_mm_s": 0.21, "residual_mm_s": 0.42,
                       "pass": True}
    del summary["seek_comparison"]
    run = tmp_path / "old"
    run.mkdir()
    (run / "summary.json").write_text(json.dumps(summary))
    body = " ".join(parse(build_report(run).read_text()).text)
    assert "max velocity error" in body and "0.42" in body
    summary["schema_version"] = 4
    (run / "summary.json").write_text(json.dumps(summary))
    with pytest.raises(UsageError, match="4 is not a version this fineseek reads"):
        build_report(run)

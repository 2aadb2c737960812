"""``report.html``: a self-contained page a colleague can open without fineseek.

The report is rebuilt from a run directory alone::

    RUN_DIR/summary.json         required (docs/summary.md)
    RUN_DIR/figures/*.png        optional; embedded as base64 data URIs
    RUN_DIR/figures/captions.json optional; {"file.png" or "stem": "caption"} overrides
    RUN_DIR/events.json          optional; the event log written by bench.steps.Session

Everything is inline (CSS, images); nothing is fetched when the page is opened. Every string
from the run is HTML-escaped. Bad or missing inputs raise :class:`~bench.errors.UsageError`
with one line naming the file, and the output is replaced atomically, so a failed rebuild
leaves the previous report untouched.
"""

from __future__ import annotations

import base64
import html
import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from bench.errors import UsageError
from bench.files import atomic_write
from bench.summary import SECTIONS, read_summary

__all__ = ["STANDARD_FIGURES", "Figure", "RunData", "build_report", "load_run", "render_report"]

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

# Standard figure stems (``figures/<stem>.png``) and their captions, in report order. The plot
# functions (bench.plots.FIGURES) use the same table; it lives here so that rebuilding a report
# never imports numpy or matplotlib.
STANDARD_FIGURES: dict[str, str] = {
    "disturbance_spectra": (
        "Amplitude spectrum of the estimated velocity disturbance at each disk speed, averaged "
        "over the disks, with the rotation harmonics picked for the design (paper Figs. 7, 8)."
    ),
    "reference_profile": "Reference velocity of the fine seek (paper Fig. 9).",
    "lmin_weight": (
        "Minimum open-loop gain L_min from the estimated disturbance and the reference, and the "
        "fitted weight |W| that the design must exceed (paper Fig. 10)."
    ),
    "loop_bode": (
        "Open loop L, sensitivity S and complementary sensitivity T of the nominal plant, with "
        "the band (min to max) over the vertices and samples of the uncertainty set."
    ),
    "sweep_bode": (
        "The loop as measured by the stepped sine: the plant G (DAC voltage to v_m) and the "
        "loop L with the board's controller at each point, with ±2 standard uncertainties, "
        "beside the identified model and the datasheet model (k scaled by the identified "
        "K_c), and the margins of each."
    ),
    "gain_adjustment": (
        "Loop gain adjustment (paper eq. 5): phase error against the nominal loop and the "
        "controller gain at each iteration."
    ),
    "seek": (
        "Seek test (paper Fig. 11): measured velocity against the reference; the velocity "
        "error during the move and the residual at arrival against ±tolerance; the "
        "track-following error at each rotation harmonic against v_emx (eq. 12). The title "
        "gives the verdict and names any failed check."
    ),
    "seek_comparison": (
        "The designed controller and the paper's controller (16) on the same board, disk and "
        "seek, scored the same way: velocity error against ±tolerance, the error at each "
        "rotation harmonic against v_emx."
    ),
}


@dataclass(frozen=True)
class Figure:
    """One embedded figure: file name, caption and the PNG bytes."""

    name: str
    caption: str
    png: bytes


@dataclass(frozen=True)
class RunData:
    """Everything the report shows, as read from a run directory."""

    run_dir: Path
    summary: dict[str, Any]
    figures: list[Figure]
    events: list[dict[str, Any]]
    files: list[tuple[str, int]]


# ---------------------------------------------------------------------------------------------
# loading


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise UsageError(
            f"{path}: not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})"
        ) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"{path}: cannot read: {exc}") from None


def _load_events(path: Path) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    data = _read_json(path)
    if not isinstance(data, list):
        raise UsageError(f"{path}: expected a list of events")
    for i, ev in enumerate(data):
        if not isinstance(ev, dict):
            raise UsageError(f"{path}: event {i} is not an object")
        for key in ("kind", "message"):
            if not isinstance(ev.get(key), str):
                raise UsageError(f"{path}: event {i}: '{key}' must be a string")
        t = ev.get("t_s")
        if t is not None and (isinstance(t, bool) or not isinstance(t, int | float)):
            raise UsageError(f"{path}: event {i}: 't_s' must be a number of seconds")
    return data


def _load_figures(fig_dir: Path) -> list[Figure]:
    if not fig_dir.is_dir():
        return []
    captions: dict[str, str] = {}
    cap_path = fig_dir / "captions.json"
    if cap_path.exists():
        data = _read_json(cap_path)
        if not isinstance(data, dict) or not all(
            isinstance(k, str) and isinstance(v, str) for k, v in data.items()
        ):
            raise UsageError(f"{cap_path}: expected an object of file name -> caption strings")
        captions = data
    pngs = {p.stem: p for p in fig_dir.glob("*.png") if not p.name.startswith(".")}
    order = [s for s in STANDARD_FIGURES if s in pngs] + sorted(
        s for s in pngs if s not in STANDARD_FIGURES
    )
    figures = []
    for stem in order:
        path = pngs[stem]
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise UsageError(f"{path}: cannot read: {exc}") from None
        if not data.startswith(PNG_MAGIC):
            raise UsageError(f"{path}: not a PNG image")
        caption = captions.get(path.name) or captions.get(stem) or STANDARD_FIGURES.get(
            stem, stem.replace("_", " "))
        figures.append(Figure(path.name, caption, data))
    return figures


def load_run(run_dir: str | os.PathLike[str]) -> RunData:
    """Read a run directory: the validated summary, the figures and the event log.

    Parameters
    ----------
    run_dir : path-like
        A directory holding ``summary.json`` (and optionally ``figures/``, ``events.json``).

    Raises
    ------
    bench.errors.UsageError
        One line naming the missing or corrupt file.
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise UsageError(f"{run_dir}: no such run directory")
    summary = read_summary(run_dir / "summary.json")
    figures = _load_figures(run_dir / "figures")
    events = _load_events(run_dir / "events.json")
    files = sorted(
        (str(p.relative_to(run_dir)), p.stat().st_size)
        for p in run_dir.rglob("*")
        if p.is_file() and not p.name.startswith(".")
    )
    return RunData(run_dir, summary, figures, events, files)


# ---------------------------------------------------------------------------------------------
# formatting helpers (every string leaves through _e)


def _e(value: Any) -> str:
    return html.escape(str(value), quote=True)


def _num(value: Any, digits: int = 4) -> str:
    if value is None:
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            return str(value)
        return f"{value:.{digits}g}"
    return str(value)


_SUPERSCRIPT = str.maketrans("0123456789-", "⁰¹²³⁴⁵⁶⁷⁸⁹⁻")


def _scientific(value: float) -> str:
    """``424000.0`` -> ``4.24×10⁵``; plain notation between 1e-3 and 1e4."""
    if value == 0 or 1e-3 <= abs(value) < 1e4:
        return f"{value:.4g}"
    exp = math.floor(math.log10(abs(value)))
    mant = value / 10.0**exp
    if f"{abs(mant):.4g}" == "10":  # rounding carried into the next decade
        mant, exp = mant / 10.0, exp + 1
    return f"{mant:.4g}×10{str(exp).translate(_SUPERSCRIPT)}"


def _polynomial(coeffs: Sequence[float], var: str = "s") -> str:
    """``[2.7e3, 4.24e5, 1.07e7]`` -> ``2700 s² + 4.24×10⁵ s + 1.07×10⁷``."""
    n = len(coeffs) - 1
    terms = []
    for i, c in enumerate(coeffs):
        if c == 0:
            continue
        power = n - i
        mag = _scientific(abs(c))
        if power and mag == "1":
            mag = ""
        x = "" if power == 0 else var if power == 1 else var + str(power).translate(_SUPERSCRIPT)
        term = (mag + (" " if mag and x else "") + x) or "1"
        terms.append(("-" if c < 0 else "+", term))
    if not terms:
        return "0"
    first_sign, first = terms[0]
    text = ("-" if first_sign == "-" else "") + first
    for sign, term in terms[1:]:
        text += f" {sign} {term}"
    return text


def _fraction(num: Sequence[float], den: Sequence[float]) -> str:
    return (f'<div class="tf"><span class="num">{_e(_polynomial(num))}</span>'
            f'<span class="den">{_e(_polynomial(den))}</span></div>')


def _table(headers: Sequence[str], rows: Sequence[Sequence[str]], cls: str = "") -> str:
    """A table; ``rows`` hold already-escaped HTML cells."""
    head = "".join(f"<th>{_e(h)}</th>" for h in headers)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    return f'<table class="{cls}"><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>'


def _kv(rows: Sequence[tuple[str, str]]) -> str:
    body = "".join(f"<tr><th>{_e(k)}</th><td>{v}</td></tr>" for k, v in rows)
    return f'<table class="kv"><tbody>{body}</tbody></table>'


def _badge(passed: bool | None) -> str:
    if passed is None:
        return '<span class="badge na">not run</span>'
    return '<span class="badge pass">pass</span>' if passed else \
        '<span class="badge fail">FAIL</span>'


def _extras(section: Mapping[str, Any], known: Sequence[str]) -> list[tuple[str, str]]:
    """Extra keys of a section (beyond the contract) that are plain values."""
    rows = []
    for key, value in section.items():
        if key in known or isinstance(value, dict | list):
            continue
        rows.append((key, _e(_num(value))))
    return rows


# ---------------------------------------------------------------------------------------------
# sections of the page


def _section_gain(g: Mapping[str, Any]) -> str:
    rows = [
        ("K_c (compensated actuator gain ratio)", _e(_num(g["k_c"]))),
        ("K_delta (controller gain found)", _e(_num(g["k_delta"]))),
        ("iterations", _e(_num(g["iterations"]))),
        ("injection frequency", _e(_num(g["frequency_hz"])) + " Hz"),
    ]
    return _kv(rows + _extras(g, ("k_c", "k_delta", "iterations", "frequency_hz")))


def _section_disturbance(d: Mapping[str, Any]) -> str:
    parts = []
    for rpm in sorted(d, key=float):
        entry = d[rpm]
        rot = float(rpm) / 60.0
        rows = []
        for h in entry["harmonics"]:
            f = float(h["frequency_hz"])
            rows.append([_e(f"{f / rot:.3g}×"), _e(_num(f)), _e(_num(h["amplitude_mm_s"]))])
        disks = entry["disks"]
        parts.append(
            f"<h4>{_e(rpm)} rpm (rotation {_e(_num(rot))} Hz), "
            f"{_e(disks)} disk{'s' if disks != 1 else ''}</h4>"
            + (_table(["harmonic", "frequency [Hz]", "amplitude [mm/s]"], rows, "num")
               if rows else "<p>no harmonics picked</p>")
        )
    return "".join(parts)


def _section_weight(w: Mapping[str, Any]) -> str:
    return _kv([("W(s)", _fraction(w["num"], w["den"]))] + _extras(w, ("num", "den")))


def _section_controller(c: Mapping[str, Any]) -> str:
    known = ("num", "den", "order", "gamma", "lambda", "robust_gamma_worst", "crossover_hz")
    rows = [
        ("C(s) [V per m/s]", _fraction(c["num"], c["den"])),
        ("order", _e(_num(c["order"]))),
        ("γ (synthesis bound)", _e(_num(c["gamma"]))),
        ("λ (S-procedure scaling)", _e(_num(c["lambda"]))),
        ("worst ‖W S‖∞ over the uncertainty set", _e(_num(c["robust_gamma_worst"]))),
        ("0 dB crossover(s)", _e(", ".join(_num(float(x)) for x in (
            c["crossover_hz"] if isinstance(c["crossover_hz"], list) else [c["crossover_hz"]]
        ))) + " Hz"),
    ]
    return _kv(rows + _extras(c, known))


def _section_discrete(d: Mapping[str, Any]) -> str:
    rows = [[_e(i + 1), *(_e(v) for v in s["b"]), *(_e(v) for v in s["a"]), _e(s["shift"])]
            for i, s in enumerate(d["sections"])]
    head = _kv([("loop rate", _e(_num(d["rate_hz"], 6)) + " Hz"), ("format", _e(d["format"]))]
               + _extras(d, ("rate_hz", "format", "sections")))
    table = _table(["section", "b0", "b1", "b2", "a1", "a2", "shift"], rows, "num")
    return head + "<p>Second-order sections as the board runs them (integer coefficients; "\
        "a0 = 1):</p>" + table


def _section_flash(f: Mapping[str, Any]) -> str:
    return _kv([
        ("bank", _e(f["bank"])),
        ("CRC-32", _e(f"0x{int(f['crc32']):08X}")),
        ("verified after reset", _badge(bool(f["verified"]))),
    ] + _extras(f, ("bank", "crc32", "verified")))


_SEEK_FIGURES = ("tracking_error_mm_s", "max_error_mm_s", "residual_mm_s")
_SEEK_KNOWN = ("tracks", *_SEEK_FIGURES, "pass", "checks", "verdict", "source")
_SEEK_V1_LABELS = {"max_error_mm_s": "max velocity error", "residual_mm_s": "residual velocity"}


def _seek_limit(check: Mapping[str, Any]) -> str:
    return f"≤ {_num(check['limit_mm_s'])} mm/s ({check['limit']})"


def _section_seek(s: Mapping[str, Any]) -> str:
    """The seek test: each figure with its limit and verdict (version-1 files: the figures)."""
    head = [("seek length", _e(s["tracks"]) + " tracks"),
            ("result", _badge(bool(s["pass"])) + (
                f" {_e(s['verdict'])}" if not s["pass"] and s.get("verdict") else ""))]
    checks = s.get("checks")
    if not isinstance(checks, dict):   # schema version 1: no per-figure verdicts
        rows = head[:1] + [(label, _e(_num(s[key])) + " mm/s")
                           for key, label in _SEEK_V1_LABELS.items()] + head[1:]
        return _kv(rows + _extras(s, _SEEK_KNOWN))
    table = _table(["figure", "value [mm/s]", "limit", "result"], [
        [_e(checks[key]["label"]), _e(_num(s[key])), _e(_seek_limit(checks[key])),
         _badge(bool(checks[key]["pass"]))] for key in _SEEK_FIGURES], "seek")
    return _kv(head) + table + _kv(_extras(s, _SEEK_KNOWN))


def _section_seek_comparison(c: Mapping[str, Any]) -> str:
    """The designed loop beside the paper's controller (16), the same figures and limits."""
    designed, paper = c.get("designed"), c["paper"]
    source = {"final_seek": "final seek",
              "flash": "the last seek of the flash procedure"}.get(
        (designed or {}).get("source"), (designed or {}).get("source") or "not run")
    head = ["figure", "limit", f"designed controller ({source})", "paper's controller (16)"]

    def cell(section: Mapping[str, Any] | None, key: str) -> str:
        if section is None:
            return '<span class="notrun">not run</span>'
        return f"{_e(_num(section[key]))} mm/s {_badge(bool(section['checks'][key]['pass']))}"

    rows = [[_e(paper["checks"][key]["label"]), _e(_seek_limit(paper["checks"][key])),
             cell(designed, key), cell(paper, key)] for key in _SEEK_FIGURES]
    rows.append(["<b>seek test</b>", "all three",
                 _badge(bool(designed["pass"])) if designed else
                 '<span class="notrun">not run</span>', _badge(bool(paper["pass"]))])
    return ("<p>The same seek test (plan, limits and scoring) on the same board and disk; the "
            "paper's controller (16) ran on the RAM page for comparison only, its verdict "
            "does not decide the run.</p>" + _table(head, rows, "seek"))


_ID_UNITS = {"k": "m/(s² A)", "alpha": "1/s", "beta": "1/s²", "k_c": "1"}
_MARGIN_LABELS = {"measured": "measured (the FRD of the sweep)",
                  "model": "identified model, the board's controller",
                  "datasheet": "datasheet model (k × K_c), the board's controller"}


def _section_identification(s: Mapping[str, Any]) -> str:
    """The stepped sine: coefficients with intervals, the margins measured and modelled."""
    ident = s["identified"]
    nominal = s.get("nominal") or {}
    conf = ident.get("confidence", 0.95)
    rows = []
    for key in ("k", "alpha", "beta", "k_c"):
        lo, hi = ident[f"{key}_ci"]
        ratio = (f"{ident[key] / nominal[key]:.4g}×" if isinstance(nominal.get(key), int | float)
                 and nominal[key] else "—")
        rows.append([_e(key), _e(_num(ident[key], 6)), _e(f"[{_num(lo, 6)}, {_num(hi, 6)}]"),
                     _e(_ID_UNITS[key]), _e(ratio)])
    head = _kv([
        ("sweep", _e(f"{s['points']} points, {s['band_hz'][0]:.0f} – {s['band_hz'][1]:.0f} "
                     f"Hz at {s['rpm']:g} rpm")),
        ("board time", _e(f"{s['board_time_s']:.2f} s")),
        ("lowest coherence", _e(_num(s["coherence_min"], 5))),
        ("secondary mode", _e((ident.get("secondary_mode") or {}).get("reason", "—"))),
    ])
    table = _table(["coefficient", "identified", f"{conf:.0%} interval", "unit",
                    "over the datasheet"], rows, "num")
    mrows = []
    for name, m in (s.get("margins") or {}).items():
        if m is None:
            continue
        xo = [x for x in m["crossover_hz"] if x > 10.0] or m["crossover_hz"]
        mrows.append([_e(_MARGIN_LABELS.get(name, name)),
                      _e(_num(m["phase_margin_deg"])) + "°" if m["phase_margin_deg"]
                      is not None else "—",
                      _e(_num(m["gain_margin_db"])) + " dB" if m["gain_margin_db"]
                      is not None else "none",
                      _e(", ".join(_num(x) for x in xo)) + " Hz" if xo else "—",
                      _e(_num(m["stability_margin"]))])
    margins = _table(["loop", "phase margin", "gain margin", "crossover", "min |1 + L|"],
                     mrows, "num")
    design = s.get("design")
    extra = ""
    if isinstance(design, dict):
        drows = [[_e(k), _e(_num(design["nominal"][k], 6)), _e(f"± {_num(design['bounds'][k])}"),
                  _e(_ID_UNITS[k])] for k in ("k", "alpha", "beta")]
        extra = ("<p>The design's plant: the fit as nominal, each bound the larger of the "
                 "configured relative width and the fit's interval.</p>"
                 + _table(["coefficient", "nominal", "bound", "unit"], drows, "num"))
    return head + table + "<p>Stability margins with the controller the board ran during the "\
        "sweep (measured: inside the sweep's band):</p>" + margins + extra


_SECTION_VIEWS = {
    "gain_adjustment": ("Loop gain adjustment", _section_gain),
    "disturbance": ("Velocity disturbance (rotation harmonics)", _section_disturbance),
    "weight": ("Weight", _section_weight),
    "controller": ("Robust controller", _section_controller),
    "discrete": ("Discrete realization", _section_discrete),
    "flash": ("Flash", _section_flash),
    "seek": ("Seek test", _section_seek),
    "seek_comparison": ("Seek test: designed loop vs the paper's controller (16)",
                        _section_seek_comparison),
    "identification": ("The loop as measured (stepped sine) and the identified plant",
                       _section_identification),
}


def _measurements(ms: Mapping[str, Mapping[str, Any]]) -> str:
    if not ms:
        return "<p>No measurements were declared.</p>"
    rows = []
    for name, m in ms.items():
        unit = m.get("unit") or ""
        if m.get("low") is not None and m.get("high") is not None:
            limits = f"[{_num(m['low'])}, {_num(m['high'])}]"
        elif m.get("low") is not None:
            limits = f"≥ {_num(m['low'])}"
        elif m.get("high") is not None:
            limits = f"≤ {_num(m['high'])}"
        else:
            limits = m.get("check") or "—"
        rows.append([
            f"<code>{_e(name)}</code>", _e(_num(m.get("value"))), _e(unit), _e(limits),
            _badge(m.get("pass")), _e(m.get("step", "")), _e(m.get("doc", "")),
        ])
    return _table(["measurement", "value", "unit", "limits", "result", "step", "what"], rows,
                  "measurements")


def _durations(d: Mapping[str, float]) -> str:
    if not d:
        return "<p>No step ran.</p>"
    longest = max(d.values()) or 1.0
    rows = []
    for name, sec in d.items():
        width = 100.0 * sec / longest
        rows.append([_e(name), _e(f"{sec:.3f}"),
                     f'<div class="bar" style="width:{width:.1f}%"></div>'])
    rows.append(["<b>total</b>", f"<b>{_e(f'{sum(d.values()):.3f}')}</b>", ""])
    return _table(["step", "duration [s]", ""], rows, "durations")


def _figures(figs: Sequence[Figure]) -> str:
    if not figs:
        return "<p>No figures in this run directory.</p>"
    parts = []
    for i, f in enumerate(figs, start=1):
        data = base64.b64encode(f.png).decode("ascii")
        parts.append(
            f'<figure id="fig-{i}"><img src="data:image/png;base64,{data}" '
            f'alt="{_e(f.caption)}"><figcaption><b>Figure {i}.</b> {_e(f.caption)} '
            f'<span class="file">({_e(f.name)})</span></figcaption></figure>'
        )
    return "".join(parts)


def _events(events: Sequence[Mapping[str, Any]]) -> str:
    if not events:
        return "<p>No event log (events.json) in this run directory.</p>"
    rows = []
    for ev in events:
        t = ev.get("t_s")
        data = ev.get("data") or {}
        details = json.dumps(data, separators=(", ", ": "), sort_keys=True) if data else ""
        rows.append([
            _e(f"{t:.3f}" if isinstance(t, int | float) else "—"), _e(ev.get("step") or ""),
            f'<span class="kind kind-{_e(ev["kind"])}">{_e(ev["kind"])}</span>',
            _e(ev["message"]), f"<code>{_e(details)}</code>" if details else "",
        ])
    return _table(["t [s]", "step", "kind", "message", "data"], rows, "events")


def _files(files: Sequence[tuple[str, int]]) -> str:
    rows = [[f"<code>{_e(name)}</code>", _e(f"{size:,}")] for name, size in files]
    return _table(["file", "bytes"], rows, "files")


_CSS = """
body{font:14px/1.45 -apple-system,"Segoe UI",Helvetica,Arial,sans-serif;color:#1d2330;
 max-width:1000px;margin:0 auto;padding:24px;background:#fafbfc}
h1{font-size:22px;margin:0 0 4px} h2{font-size:17px;margin:28px 0 8px;border-bottom:1px solid
 #d6dae0;padding-bottom:4px} h3{font-size:15px;margin:18px 0 6px} h4{font-size:13px;margin:10px
 0 4px;color:#39414f}
table{border-collapse:collapse;margin:6px 0 12px;background:#fff}
th,td{border:1px solid #d6dae0;padding:4px 8px;text-align:left;vertical-align:top}
thead th{background:#eef1f5} table.kv th{background:#f4f6f8;font-weight:600;width:280px}
table.num td{text-align:right;font-variant-numeric:tabular-nums}
table.measurements td:nth-child(2){text-align:right;font-variant-numeric:tabular-nums}
.banner{padding:14px 18px;border-radius:6px;font-size:20px;font-weight:700;margin:16px 0;
 color:#fff} .banner .why{display:block;font-size:14px;font-weight:400;margin-top:4px}
.PASS{background:#2e7d32} .FAIL{background:#c62828} .ERROR{background:#e65100}
.ABORTED{background:#546e7a}
.badge{display:inline-block;padding:0 6px;border-radius:3px;font-size:12px;font-weight:600}
.badge.pass{background:#e3f2e5;color:#1b5e20} .badge.fail{background:#fde3e3;color:#b71c1c}
.badge.na{background:#eceff1;color:#546e7a}
.tf{display:inline-flex;flex-direction:column;text-align:center;font-family:monospace}
.tf .num{border-bottom:1px solid #1d2330;padding:0 4px} .tf .den{padding:0 4px}
.bar{height:10px;background:#5b8bd0;min-width:1px} table.durations td:last-child{width:50%}
figure{margin:16px 0;background:#fff;border:1px solid #d6dae0;padding:8px}
figure img{max-width:100%;height:auto;display:block;margin:0 auto}
figcaption{font-size:13px;color:#39414f;margin-top:6px} .file{color:#7a8290}
code{font-size:12px} table.events td{font-size:12.5px} .kind{font-weight:600}
.kind-flash{color:#8e24aa} .kind-calibration{color:#00838f} .kind-session{color:#c62828}
.notrun{color:#7a8290;font-style:italic} footer{margin-top:32px;color:#7a8290;font-size:12px}
"""


def render_report(run: RunData, *, generated_utc: str | None = None) -> str:
    """The report as one HTML document (no external resources).

    Parameters
    ----------
    run : RunData
        What :func:`load_run` read.
    generated_utc : str, optional
        Timestamp printed in the footer (default: now).
    """
    s = run.summary
    outcome = s["outcome"]
    durations = s["durations_s"]
    total = sum(durations.values())
    generated = generated_utc or datetime.now(UTC).strftime("%Y-%m-%d %H:%M:%S UTC")
    meta = _kv([
        ("board", _e(s.get("board") or "—")),
        ("firmware", _e(s.get("firmware") or "—")),
        ("scenario", _e(s["scenario"])),
        ("software", _e(f"fineseek {s['software_version']}")),
        ("started", _e(s["started_utc"])),
        ("finished", _e(s.get("finished_utc") or "—")),
        ("total step time", _e(f"{total:.2f} s")),
        ("run directory", f"<code>{_e(run.run_dir.resolve())}</code>"),
    ])
    why = f'<span class="why">{_e(s["error"])}</span>' if s.get("error") else ""
    verdict = {"PASS": "PASS: every step ran and every check is within its limits",
               "FAIL": "FAIL: a check is outside its limits",
               "ERROR": "ERROR: the run could not complete",
               "ABORTED": "ABORTED by the operator"}[outcome]
    results = []
    for key in SECTIONS:
        title, view = _SECTION_VIEWS[key]
        section = s.get(key)
        body = view(section) if section is not None else \
            '<p class="notrun">Not run (the run stopped earlier, or this command does not ' \
            'include this step).</p>'
        results.append(f"<h3>{_e(title)}</h3>{body}")
    figure_list = "".join(
        f'<li><a href="#fig-{i}">Figure {i}</a>: {_e(f.caption)}</li>'
        for i, f in enumerate(run.figures, start=1)
    )
    return (
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
        "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">"
        f"<title>fineseek run: {_e(outcome)} — {_e(s['scenario'])}</title>"
        f"<style>{_CSS}</style></head><body>"
        "<h1>Fine seek controller: bench run report</h1>"
        "<p>Hardware-in-the-loop design and test of the fine seek (velocity) loop of an "
        "optical disk drive: loop gain adjustment, velocity disturbance estimation, robust "
        "H-infinity design, fixed-point realization, flash, seek test.</p>"
        f'<div class="banner {_e(outcome)}">{_e(verdict)}{why}</div>'
        f"<h2>Run</h2>{meta}"
        f"<h2>Results</h2>{''.join(results)}"
        f"<h2>Measurements</h2>{_measurements(s['measurements'])}"
        f"<h2>Durations</h2>{_durations(durations)}"
        f"<h2>Figures</h2><ol>{figure_list}</ol>{_figures(run.figures)}"
        f"<h2>Event log</h2>{_events(run.events)}"
        f"<h2>Files</h2>{_files(run.files)}"
        f"<footer>Generated {_e(generated)} by fineseek {_e(s['software_version'])} from "
        f"summary.json (schema {_e(s.get('schema_version', '?'))}). Units: mm/s for "
        "velocities, Hz for frequencies, s for durations.</footer>"
        "</body></html>\n"
    )


def build_report(run_dir: str | os.PathLike[str],
                 output: str | os.PathLike[str] | None = None) -> Path:
    """Build ``report.html`` from a run directory.

    Parameters
    ----------
    run_dir : path-like
        The run directory (``summary.json``, ``figures/``, ``events.json``).
    output : path-like, optional
        Where to write; default ``RUN_DIR/report.html``. Replaced atomically.

    Returns
    -------
    pathlib.Path
        The written report.

    Raises
    ------
    bench.errors.UsageError
        Missing or corrupt inputs, or an output directory that does not exist; nothing is
        written then.
    """
    run = load_run(run_dir)
    out = Path(output) if output is not None else run.run_dir / "report.html"
    if out.is_dir():
        raise UsageError(f"{out}: is a directory; give the report's file name")
    if not out.parent.is_dir():
        raise UsageError(f"{out.parent}: no such directory for the report")
    listed = [(name, size) for name, size in run.files
              if (run.run_dir / name).resolve() != out.resolve()]
    text = render_report(RunData(run.run_dir, run.summary, run.figures, run.events, listed))
    try:
        return atomic_write(out, text)
    except OSError as exc:
        raise UsageError(f"{out}: cannot write the report: {exc}") from None

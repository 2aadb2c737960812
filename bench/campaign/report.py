"""A campaign's ``report.html`` (self-contained, like a run's: CSS and figures inline) and its
figures: histograms of the seek test's three figures against their limits and of the drawn
drives, passing and failing drives apart, and the worst drives with the scenario files that
reproduce them on the bench (``worst/drive-NNNNNN.toml``).
"""

from __future__ import annotations

import base64
import html
import logging
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from bench.campaign.drive import FIGURES
from bench.campaign.population import PARAMETERS, Population, draw_drive
from bench.files import AtomicFile, atomic_write

__all__ = ["build_campaign_report", "write_worst_scenarios"]

log = logging.getLogger(__name__)

_PASS, _FAIL = "#2e7d32", "#c62828"


def _e(value: Any) -> str:
    return html.escape(str(value), quote=True)


def _num(value: Any, digits: int = 4) -> str:
    if value is None:
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.0f}" if abs(value) >= 10 ** digits else f"{value:.{digits}g}"
    return _e(value)


def _figure() -> tuple[Any, Any]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8.6, 3.4), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.subplots(1, 3, squeeze=False)[0]


def _save(fig: Any, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with AtomicFile(path) as f:
        fig.savefig(f.stream, format="png", dpi=fig.dpi)
    return path


def _histogram(ax: Any, rows: Sequence[Mapping[str, Any]], key: str, label: str,
               limit: float | None = None) -> None:
    import numpy as np

    good = np.array([r[key] for r in rows if r.get(key) is not None and r["passed"]], float)
    bad = np.array([r[key] for r in rows if r.get(key) is not None and not r["passed"]], float)
    every = np.concatenate([good, bad])
    every = every[np.isfinite(every)]
    if every.size == 0:
        ax.text(0.5, 0.5, "no drive measured", ha="center", va="center",
                transform=ax.transAxes)
    else:
        lo, hi = float(every.min()), float(every.max())
        if limit is not None:
            lo, hi = min(lo, limit), max(hi, limit)
        if hi <= lo:
            lo, hi = lo - 0.5 * abs(lo or 1.0), hi + 0.5 * abs(hi or 1.0)
        bins = np.linspace(lo, hi, 25)
        ax.hist([good[np.isfinite(good)], bad[np.isfinite(bad)]], bins=bins, stacked=True,
                color=[_PASS, _FAIL], label=["passed", "failed"])
        ax.legend(fontsize=8)
    if limit is not None:
        ax.axvline(limit, color="#1d2330", linestyle="--", linewidth=1.2)
        ax.text(limit, 0.98, " limit", transform=ax.get_xaxis_transform(), va="top",
                fontsize=8)
    ax.set_xlabel(label, fontsize=9)
    ax.set_ylabel("drives", fontsize=9)
    ax.tick_params(labelsize=8)
    ax.grid(True, color="#e3e6ea", linewidth=0.6)


def draw_figures(out_dir: Path, rows: Sequence[Mapping[str, Any]],
                 limits_mm_s: Mapping[str, float]) -> list[tuple[Path, str]]:
    """The report's figures as PNG files in ``out_dir/figures``; returns (path, caption)."""
    from bench.seek_test import CHECKS

    figs = []
    fig, axes = _figure()
    short = {"tracking_error_mm_s": "tracking error during the move",
             "max_error_mm_s": "error at a rotation harmonic",
             "residual_mm_s": "residual at arrival"}
    for ax, c in zip(axes, CHECKS, strict=True):
        _histogram(ax, rows, c.key, f"{short.get(c.key, c.label)}, mm/s",
                   limits_mm_s.get(c.limit))
    figs.append((_save(fig, out_dir / "figures" / "seek_figures.png"),
                 "The seek test's three figures over the drives (the worst over the speeds), "
                 "passing and failing drives stacked, with each figure's limit: the tracking "
                 "error during the move and the residual at arrival against the tolerance, "
                 "the track-following error at a rotation harmonic against v_emx."))
    fig, axes = _figure()
    _histogram(axes[0], rows, "k_c", "K_c found by the gain adjustment")
    _histogram(axes[1], rows, "eccentricity_um", "disk eccentricity, µm")
    _histogram(axes[2], [{**r, "beta_k": r["beta"] / 1e3} for r in rows], "beta_k",
               "actuator beta, 10³/s²")
    figs.append((_save(fig, out_dir / "figures" / "drives.png"),
                 "The drives: the gain adjustment's K_c, the disk's eccentricity and the "
                 "actuator's stiffness beta, passing and failing drives stacked."))
    return figs


def write_worst_scenarios(out_dir: Path, population: Population,
                          worst: Sequence[Mapping[str, Any]]) -> dict[int, str]:
    """The scenario file of each of the worst drives (``worst/drive-NNNNNN.toml``); returns
    the relative path by drive."""
    assert population.speeds_rpm is not None
    out: dict[int, str] = {}
    if not worst:
        return out
    (out_dir / "worst").mkdir(exist_ok=True)
    for row in worst:
        i = int(row["drive"])
        name = f"worst/drive-{i:06d}.toml"
        text = draw_drive(population, i).scenario_toml(population.speeds_rpm[0])
        atomic_write(out_dir / name, text)
        out[i] = name
    return out


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:24px auto;
 max-width:1100px;padding:0 16px;color:#1d2330;background:#fafbfc;line-height:1.45}
h1{font-size:22px;margin:0 0 4px} h2{font-size:17px;margin:28px 0 8px;border-bottom:1px solid
 #d6dae0;padding-bottom:4px}
table{border-collapse:collapse;margin:6px 0 12px;background:#fff}
th,td{border:1px solid #d6dae0;padding:4px 8px;text-align:left;vertical-align:top}
thead th{background:#eef1f5} table.kv th{background:#f4f6f8;font-weight:600;width:260px}
table.num td{text-align:right;font-variant-numeric:tabular-nums}
table.num td.text{text-align:left} td.verdict{min-width:260px} .wide{overflow-x:auto}
.banner{padding:14px 18px;border-radius:6px;font-size:20px;font-weight:700;margin:16px 0;
 color:#fff} .banner .why{display:block;font-size:14px;font-weight:400;margin-top:4px}
.complete{background:#2e7d32} .some{background:#1565c0}
.interrupted,.running{background:#546e7a}
.failed{background:#e65100}
figure{margin:16px 0;background:#fff;border:1px solid #d6dae0;padding:8px}
figure img{max-width:100%;height:auto;display:block;margin:0 auto}
figcaption{font-size:13px;color:#39414f;margin-top:6px}
code{font-size:12px} footer{margin-top:32px;color:#7a8290;font-size:12px}
"""


def _kv(items: Sequence[tuple[str, str]]) -> str:
    return ('<table class="kv">' + "".join(f"<tr><th>{_e(k)}</th><td>{v}</td></tr>"
                                           for k, v in items) + "</table>")


def _percent(x: float | None) -> str:
    return "—" if x is None else f"{100 * x:.2f} %"


def _rows_table(rows: Sequence[Mapping[str, Any]], scenarios: Mapping[int, str]) -> str:
    from bench.seek_test import CHECKS

    if not rows:
        return "<p>None.</p>"
    short = {"tracking_error_mm_s": "tracking", "max_error_mm_s": "harmonic",
             "residual_mm_s": "residual"}
    head = ["drive", "k, (m/s)/A", "alpha, 1/s", "beta, 1/s²", "eccentricity, µm", "decay",
            "K_c"] + [f"{short.get(c.key, c.label)}, mm/s" for c in CHECKS] + [
        "worst / limit", "verdict", "scenario"]
    body = []
    for r in rows:
        cells = [_num(r["drive"]), _num(r["k"]), _num(r["alpha"]), _num(r["beta"]),
                 _num(r["eccentricity_um"]), _num(r["harmonic_decay"], 3), _num(r["k_c"])]
        cells += [_num(r.get(f), 3) for f in FIGURES]
        cells.append(_num(r.get("worst_over_limit"), 3))
        body.append("<tr>" + "".join(f"<td>{c}</td>" for c in cells)
                    + f'<td class="text verdict">{_e(r["error"] or r["verdict"])}</td>'
                    + '<td class="text">' + (f"<code>{_e(scenarios[int(r['drive'])])}</code>"
                                             if int(r["drive"]) in scenarios else "—")
                    + "</td></tr>")
    return ('<div class="wide"><table class="num"><thead><tr>'
            + "".join(f"<th>{_e(h)}</th>" for h in head)
            + "</tr></thead><tbody>" + "".join(body) + "</tbody></table></div>")


def render(data: Mapping[str, Any], figures: Sequence[tuple[Path, str]],
           scenarios: Mapping[int, str]) -> str:
    """The report as one HTML document from campaign.json's content."""
    res = data["results"]
    status = data["status"]
    n, passed = res["drives"], res["passed"]
    lo, hi = res["yield_ci"]
    level = f"{100 * res['ci_level']:.0f} %"
    headline = (f"Yield {_percent(res['yield'])}: {passed} of {n} drives passed; "
                f"{level} confidence interval [{_percent(lo)}, {_percent(hi)}] "
                f"({res['ci_method']})")
    why = ""
    cls = "complete" if passed == n else "some"
    if status != "complete":
        cls = status
        why = (f'<span class="why">{_e(status)}: {data["drives_done"]} of '
               f'{data["drives_requested"]} drives complete'
               + (f" ({_e(data['error'])})" if data.get("error") else "") + "</span>")
    design = data["design"]
    ctl = design.get("controller") or {}
    ex = data["executor"]
    rate = data.get("throughput_drives_per_s")
    meta = _kv([
        ("status", _e(status)),
        ("population", f"<code>{_e(data['population']['source'])}</code>"),
        ("drives, seed", _e(f"{data['drives_requested']} drives, seed "
                            f"{data['population']['seed']}")),
        ("speeds", _e(", ".join(f"{s:g} rpm" for s in data["speeds_rpm"]))),
        ("design", f"<code>{_e(design['source'])}</code>"
                   + (" (the default drive, designed as fineseek run does)"
                      if design.get("default") else "")),
        ("controller", _e(f"order {ctl.get('order')}, gamma {_num(ctl.get('gamma'))}, worst "
                          f"||W S|| {_num(ctl.get('robust_gamma_worst'))}, crossover "
                          f"{_num(ctl.get('crossover_hz'))} Hz, designed at K_c "
                          f"{_num(design.get('k_c'))}")),
        ("configuration", _e(data["config"])),
        ("limits", _e(f"tolerance {data['limits_mm_s']['tolerance']:g} mm/s, v_emx "
                      f"{data['limits_mm_s']['v_emx']:.4g} mm/s")),
        ("executor", _e(f"{ex['kind']}, {ex['workers']} worker(s)"
                        + (f", scheduler {ex['scheduler']}" if ex.get("scheduler") else ""))),
        ("duration", _e(f"{data['duration_s']:.1f} s"
                        + (f", {rate:.3g} drives/s" if rate else ""))),
        ("software", _e(f"fineseek {data['software_version']}")),
    ])
    params = data["population"]["parameters"]
    prow = []
    for p in PARAMETERS:
        d = params.get(f"{p.table}.{p.key}")
        text = "the emulated drive's default" if d is None else ", ".join(
            f"{k} {v}" for k, v in d.items())
        prow.append((f"[{p.table}] {p.key}, {p.unit}", _e(text)))
    prow.append(("[disk] harmonics", _e(data["population"]["harmonics"])))
    stages = res["failed_by_stage"]
    checks = res["failed_by_check"]
    fig_stats = res["figures"]
    counts = _kv([
        ("passed", _e(passed)), ("failed", _e(res["failed"])),
        ("link or board errors (counted as not passed)", _e(res["errors"])),
        ("failed at", _e(", ".join(f"{k} {v}" for k, v in stages.items()) or "—")),
        ("seek checks failed (drives)",
         _e(", ".join(f"{k} {v}" for k, v in checks.items() if v) or "—")),
    ] + [(f"{k} (min / median / max)",
          "—" if v is None else _e(f"{v['min']:.3g} / {v['median']:.3g} / {v['max']:.3g} "
                                   "mm/s"))
         for k, v in fig_stats.items()])
    figs = []
    for i, (path, caption) in enumerate(figures, start=1):
        b64 = base64.b64encode(path.read_bytes()).decode("ascii")
        figs.append(f'<figure id="fig-{i}"><img alt="{_e(caption)}" '
                    f'src="data:image/png;base64,{b64}"><figcaption>Figure {i}. '
                    f'{_e(caption)}</figcaption></figure>')
    errors = res.get("error_drives") or []
    return (
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
        "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">"
        f"<title>fineseek campaign: yield {_percent(res['yield'])}</title>"
        f"<style>{_CSS}</style></head><body>"
        "<h1>Fine seek controller: campaign report</h1>"
        "<p>The predicted yield of the controller with the loop gain adjustment over a "
        "population of drives: every drive on its own emulated board, the gain adjustment "
        "and the seek test through the XCP link, the design's controller scaled by the "
        "drive's K_c.</p>"
        f'<div class="banner {_e(cls)}">{headline}{why}</div>'
        f"<h2>Campaign</h2>{meta}"
        f"<h2>Population</h2>{_kv(prow)}"
        f"<h2>Results</h2>{counts}"
        f"<h2>Worst drives</h2><p>Scored drives, the worst figure over its limit first; "
        "each scenario file reproduces the drive on the bench "
        "(<code>fineseek run --scenario FILE</code>).</p>"
        f"{_rows_table(res['worst_drives'], scenarios)}"
        + (f"<h2>Drives with a link or board error</h2>{_rows_table(errors, {})}"
           if errors else "")
        + f"<h2>Figures</h2>{''.join(figs)}"
        f"<footer>fineseek {_e(data['software_version'])}; the per-drive table is "
        f"<code>{_e(data['table']['file'])}</code> ({data['table']['rows']} rows), the "
        "summary <code>campaign.json</code>. Units: mm/s for velocities.</footer>"
        "</body></html>\n")


def build_campaign_report(out_dir: Path, data: Mapping[str, Any],
                          rows: Sequence[Mapping[str, Any]], population: Population) -> Path:
    """Write the figures, the worst drives' scenario files and ``report.html``."""
    limits = data["limits_mm_s"]
    figures = draw_figures(out_dir, rows, limits)
    scenarios = write_worst_scenarios(out_dir, population, data["results"]["worst_drives"])
    return atomic_write(out_dir / "report.html", render(data, figures, scenarios))

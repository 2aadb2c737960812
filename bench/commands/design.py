"""`fineseek design`: the robust controller from a design configuration (and optionally a
disturbance estimate), discretized, realized in the board's format and checked; writes
design.json (docs/design_steps.md)."""

from __future__ import annotations

import argparse
import json
import logging
import math
from pathlib import Path

from bench.errors import CheckFailed, UsageError
from bench.files import write_output

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("design", help="design the robust fine seek controller (design.json)")
    p.add_argument("--config", type=Path, default=None,
                   help="design configuration (TOML; default: the built-in one `fineseek run` "
                        "uses, the paper's DVD 12X design)")
    p.add_argument("--disturbance", type=Path,
                   help="disturbance estimate JSON: {'frequency_hz': [...], "
                        "'amplitude_m_s': [...], 'k_c': float}; fits W instead of [weight]")
    p.add_argument("--out", type=Path, default=Path("design.json"), help="output JSON")
    p.add_argument("--image", type=Path, metavar="FILE",
                   help="also pack the quantized controller as a coefficient image for the "
                        "emulated board's format (FSQ29-DF1, 500 kHz), for `fineseek flash`")
    p.set_defaults(func=run)


def _load_disturbance(path: Path) -> dict:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UsageError(f"cannot read disturbance file {path}: {exc}") from None
    if not isinstance(data, dict):
        raise UsageError(f"disturbance file {path}: expected a JSON object")
    for key in ("frequency_hz", "amplitude_m_s"):
        if key not in data:
            raise UsageError(f"disturbance file {path} lacks '{key}'")
        values = data[key]
        if not (isinstance(values, list) and values and all(
                isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
                for v in values)):
            raise UsageError(f"disturbance file {path}: '{key}' must be a non-empty list of "
                             "finite numbers")
    if len(data["frequency_hz"]) != len(data["amplitude_m_s"]):
        raise UsageError(f"disturbance file {path}: frequency_hz and amplitude_m_s differ in "
                         "length")
    k_c = data.get("k_c", 1.0)
    if not (isinstance(k_c, int | float) and not isinstance(k_c, bool) and k_c > 0
            and math.isfinite(k_c)):
        raise UsageError(f"disturbance file {path}: k_c must be a positive number")
    ref = data.get("reference_m_s")
    if ref is not None and not (isinstance(ref, list) and len(ref) == len(data["frequency_hz"])
                                and all(isinstance(v, int | float) and not isinstance(v, bool)
                                        and math.isfinite(v) for v in ref)):
        raise UsageError(f"disturbance file {path}: reference_m_s must match frequency_hz")
    return data


def run(args: argparse.Namespace) -> int:
    from bench.plan import load_config
    from design.errors import DesignError
    from design.pipeline import run_design, weight_from_disturbance

    cfg = load_config(args.config)
    weight, k_c = None, 1.0
    if args.disturbance is not None:
        dist = _load_disturbance(args.disturbance)
        k_c = float(dist.get("k_c", 1.0))
        try:
            weight = weight_from_disturbance(cfg, dist["frequency_hz"], dist["amplitude_m_s"],
                                             dist.get("reference_m_s"))
        except DesignError as exc:
            raise CheckFailed(f"weight fit: {exc}") from exc
    try:
        result = run_design(cfg, weight=weight, k_c=k_c)
    except DesignError as exc:
        raise CheckFailed(f"design: {exc}") from exc
    data = result.to_dict()
    out = args.out
    write_output(out, json.dumps(data, indent=2))
    if args.image is not None:
        from protocol import image

        q = result.realization.controller
        write_output(args.image, image.pack(q, q.fmt.loop_rate_hz))
    if getattr(args, "json", False):
        print(json.dumps({**data, "output": str(out),
                          "image": None if args.image is None else str(args.image)}, indent=2))
        return 0
    c = data["controller"]
    print(f"controller order {c['order']}, gamma {c['gamma']:.4f}, lambda {c['lambda']:.4g}, "
          f"worst ||WS|| on the box {c['robust_gamma_worst']:.4f}")
    print("crossover " + ", ".join(f"{f:.1f}" for f in c["crossover_hz"]) + " Hz, "
          f"phase margin {c['phase_margin_deg']:.1f} deg")
    qc = data["quantized_check"]
    print(f"quantized: ||WS|| {qc['ws_quantized']:.4f} (float {qc['ws_float']:.4f}), "
          f"{qc['margin_bits']:.1f} bits of margin -> {out}")
    return 0

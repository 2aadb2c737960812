"""A campaign's results: the per-drive table (Parquet), the yield with its confidence interval,
the failures by stage and check, and the worst drives (docs/campaign.md, "Outputs").

The table is Parquet (pyarrow): typed columns (the booleans stay booleans, the integers
integers, a figure that was not measured is null rather than an empty string), float64 written
bit for bit, so a re-read table compares exactly with the rows that made it; columnar and
compressed, so 10^4 drives are a small file that pandas, polars, DuckDB or Spark open as they
are. It is written whole through :class:`bench.files.AtomicFile`: a reader, or a campaign
stopped with Ctrl-C, sees a previous complete table or the new one, never part of one.

The yield's interval is Clopper-Pearson's (exact binomial, two-sided, 95 % by default): its
coverage is at least the nominal level for every number of drives and every true yield,
including the case that matters for a release, every drive passing, where it gives
``[(alpha/2)^(1/n), 1]``; Wilson's interval is shorter but can cover less than its nominal
level there.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from bench.campaign.drive import FIGURES, drive_columns
from bench.errors import UsageError
from bench.files import AtomicFile

__all__ = ["CI_LEVEL", "clopper_pearson", "read_table", "sort_worst", "tally", "write_table"]

#: Confidence level of the yield's interval.
CI_LEVEL = 0.95
#: Drives listed as the worst in campaign.json and the report.
WORST_LISTED = 10

_ARROW_TYPES = {"int": "int64", "float": "float64", "bool": "bool_", "str": "string"}


def _schema(speeds_rpm: Sequence[float]) -> Any:
    import pyarrow as pa

    fields = []
    for name, kind, doc in drive_columns(tuple(speeds_rpm)):
        fields.append(pa.field(name, getattr(pa, _ARROW_TYPES[kind])(),
                               metadata={"doc": doc}))
    return pa.schema(fields)


def write_table(path: Path, rows: Iterable[Mapping[str, Any]], speeds_rpm: Sequence[float],
                metadata: Mapping[str, str] | None = None) -> Path:
    """Write the per-drive table, rows in drive order, atomically.

    Parameters
    ----------
    path : pathlib.Path
        ``drives.parquet``.
    rows : iterable of mapping
        Complete rows (:func:`bench.campaign.drive.run_drive`).
    speeds_rpm : sequence of float
        The campaign's speeds (the per-speed columns).
    metadata : mapping, optional
        Key-value metadata of the file (the campaign's seed, population, design).
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    schema = _schema(speeds_rpm)
    if metadata:
        schema = schema.with_metadata({str(k): str(v) for k, v in metadata.items()})
    ordered = sorted(rows, key=lambda r: r["drive"])
    table = pa.Table.from_pylist([dict(r) for r in ordered], schema=schema)
    with AtomicFile(path) as f:
        pq.write_table(table, f.stream, compression="zstd")
    return path


def read_table(path: Path) -> list[dict[str, Any]]:
    """The rows of a campaign table, in drive order.

    Raises
    ------
    bench.errors.UsageError
        The file is missing or not a campaign table.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
    except (OSError, pa.ArrowException) as exc:
        raise UsageError(f"{path}: cannot read the campaign table: {exc}") from None
    if "drive" not in table.column_names:
        raise UsageError(f"{path}: not a campaign table (no drive column)")
    return table.to_pylist()


def clopper_pearson(passed: int, drives: int, level: float = CI_LEVEL) -> tuple[float, float]:
    """Clopper-Pearson (exact binomial) confidence interval of a yield.

    Parameters
    ----------
    passed, drives : int
        Drives that passed, and drives tested (``0 <= passed <= drives``).
    level : float
        Two-sided confidence level.

    Returns
    -------
    (lo, hi) : tuple of float
        ``(0, 1)`` when no drive was tested.
    """
    from scipy.stats import beta

    if not 0 <= passed <= drives:
        raise ValueError(f"{passed} passed of {drives} drives")
    if drives == 0:
        return 0.0, 1.0
    a = 1.0 - level
    lo = 0.0 if passed == 0 else float(beta.ppf(a / 2, passed, drives - passed + 1))
    hi = 1.0 if passed == drives else float(beta.ppf(1 - a / 2, passed + 1, drives - passed))
    return lo, hi


def _severity(row: Mapping[str, Any]) -> float:
    """How far a drive is from passing: its worst figure over its limit; a drive stopped before
    the seek test (no figures) is infinitely far."""
    ratio = row.get("worst_over_limit")
    return math.inf if ratio is None or math.isnan(ratio) else float(ratio)


def sort_worst(rows: Iterable[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    """The scored drives (no link or board error), worst first (ties in drive order)."""
    scored = [r for r in rows if r["outcome"] != "error"]
    return sorted(scored, key=lambda r: (-_severity(r), r["drive"]))


def _jsonable(row: Mapping[str, Any]) -> dict[str, Any]:
    out = {}
    for k, v in row.items():
        out[k] = None if isinstance(v, float) and not math.isfinite(v) else v
    return out


def tally(rows: Sequence[Mapping[str, Any]], level: float = CI_LEVEL) -> dict[str, Any]:
    """The yield summary of complete rows (campaign.json's ``results``).

    Every drive counts in the yield's denominator; a drive whose board or link failed
    (``outcome == "error"``) counts as not passed and is listed under ``errors``.

    Returns
    -------
    dict
        ``drives``, ``passed``, ``failed``, ``errors``, ``yield``, ``yield_ci``,
        ``ci_method``, ``ci_level``, ``failed_by_stage``, ``failed_by_check`` (drives failing
        each seek check at some speed), ``figures`` (min, median, max in mm/s of the scored
        drives), ``worst`` (the worst drive's row or None), ``worst_drives`` and
        ``error_drives`` (rows).
    """
    import numpy as np

    n = len(rows)
    passed = sum(1 for r in rows if r["passed"])
    errors = [r for r in rows if r["outcome"] == "error"]
    failed = n - passed - len(errors)
    by_stage: dict[str, int] = {}
    for r in rows:
        if r["outcome"] == "fail":
            by_stage[r["stage"]] = by_stage.get(r["stage"], 0) + 1
    by_check: dict[str, int] = {}
    figures: dict[str, dict[str, float] | None] = {}
    for f in FIGURES:
        by_check[f] = sum(1 for r in rows if f in r["failed_checks"].split(","))
        values = np.array([r[f] for r in rows if r.get(f) is not None], dtype=float)
        figures[f] = None if values.size == 0 else {
            "min": float(np.min(values)), "median": float(np.median(values)),
            "max": float(np.max(values))}
    worst = sort_worst(rows)
    lo, hi = clopper_pearson(passed, n, level)
    return {"drives": n, "passed": passed, "failed": failed, "errors": len(errors),
            "yield": passed / n if n else None, "yield_ci": [lo, hi],
            "ci_method": "Clopper-Pearson", "ci_level": level,
            "failed_by_stage": by_stage, "failed_by_check": by_check, "figures": figures,
            "worst": _jsonable(worst[0]) if worst else None,
            "worst_drives": [_jsonable(r) for r in worst[:WORST_LISTED]],
            "error_drives": [_jsonable(r) for r in errors[:WORST_LISTED]]}


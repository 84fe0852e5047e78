"""``recon bench compare A.json B.json``: two ``recon bench digitize`` records, view by view.

Both records must score the same views (typically two checkpoints, or two settings of
one, on the same held-out set). Rows are matched by ``(scan, view)``; A is the
reference and B the record compared with it, so every difference is **B − A**.

Which rows take part
--------------------
* Only the adaptive-extraction rows (``"mode": "adaptive"``, or no ``mode`` at all):
  the dense rows that ``bench digitize`` adds for its first images repeat those views
  for the speed ratio; they are left out and counted (``rows_left_out``).
* A view of B that A does not have is an error (it names a few of them): B is meant to
  be scored on A's views. A view of A that B does not have is left out and counted
  (``views_only_in_a``). A view that appears twice in one record is an error.
* A metric that is ``null`` in a row (``normal`` when the normal metrics were off)
  leaves that view out *of that metric only*, on both sides, so each metric's means and differences are always over
  the same views of A and B; how many were left out is in ``missing`` (views, and the
  ``null`` count of each side). A value that is not a finite number is an error.

Per metric, over its ``n`` paired views: the mean and median of A and of B; the
paired differences ``d = B − A``: their mean, its standard error
``std(d, ddof=1) / sqrt(n)`` (``null`` when ``n < 2``) and their median; and how many
views B is better, worse or equal on, in the direction given by :data:`BETTER`.
Also the rows' mean F-score at each threshold of each record, over the paired views.
The record is printed as a short table and, with ``--output``, written as JSON.
"""

from __future__ import annotations

import json
import math
import statistics
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional, Sequence

from recon.errors import InputError

__all__ = [
    "BETTER",
    "BENCHMARK",
    "BenchCompareConfig",
    "better_direction",
    "compare_records",
    "load_record",
    "run_bench_compare",
]

#: The ``benchmark`` field of a record this command reads.
BENCHMARK = "recon bench digitize"

#: Which way is better for each per-row metric of a bench digitize record ("lower" or
#: "higher"). ``fscore@T`` stands for the F-score at threshold ``T`` cm (a key of the
#: rows' ``fscore`` dict, compared as a number: ``fscore@1`` is the key ``"1.0"``).
BETTER: dict[str, str] = {
    "chamfer_cm": "lower",  # Chamfer distance, cm
    "p2s_cm": "lower",  # point-to-surface distance, cm
    "normal": "lower",  # normal-map error (PIFuHD/ICON-comparable)
    "normal_angle_deg": "lower",  # mean angle between normals, degrees
    "seconds": "lower",  # seconds per image
    "iou": "higher",  # volumetric IoU
    "mask_iou": "higher",  # IoU of the mask digitized with against the GT mask
    "fscore@T": "higher",  # F-score at T cm
}

_FSCORE_PREFIX = "fscore@"
_FEW = 5  # how many view names an error message or a count lists


@dataclass
class BenchCompareConfig:
    """Compare two benchmark records view by view: paired differences of each metric (JSON)."""

    a: Path = field(metadata={"help": "the reference record (bench_digitize.json)", "positional": True})
    b: Path = field(metadata={"help": "the record compared with it (differences are B - A)", "positional": True})
    metrics: tuple[str, ...] = field(
        default=("chamfer_cm", "p2s_cm", "normal"),
        metadata={
            "help": "the per-view metrics to compare: chamfer_cm, p2s_cm, normal, normal_angle_deg, "
            "seconds (lower is better), iou, mask_iou, fscore@T (F-score at T cm, "
            "e.g. fscore@1; higher is better)",
            "metavar": "METRIC",
        },
    )
    output: Optional[Path] = field(
        default=None,
        metadata={"help": "write the comparison as JSON here (default: the table is only printed)", "aliases": ("-o",)},
    )
    force: bool = field(default=False, metadata={"help": "overwrite an existing --output file"})

    def main(self) -> int:
        return run_bench_compare(self)


# --------------------------------------------------------------------------------------
# Reading and checking records
# --------------------------------------------------------------------------------------


def better_direction(metric: str) -> str:
    """``"lower"`` or ``"higher"``: which way ``metric`` is better (see :data:`BETTER`)."""
    if metric.startswith(_FSCORE_PREFIX):
        _fscore_threshold(metric)
        return BETTER["fscore@T"]
    if metric not in BETTER:
        raise InputError(
            f"--metrics: unknown metric {metric!r}; expected one of "
            f"{', '.join(k for k in BETTER if k != 'fscore@T')} or fscore@T (T a threshold in cm, e.g. fscore@1)"
        )
    return BETTER[metric]


def _fscore_threshold(metric: str) -> float:
    text = metric[len(_FSCORE_PREFIX):].removesuffix("cm")
    try:
        t = float(text)
    except ValueError:
        t = math.nan
    if not (math.isfinite(t) and t > 0):
        raise InputError(
            f"--metrics: {metric!r}: expected fscore@T with T a positive threshold in cm (e.g. fscore@1), "
            f"found {text!r}"
        )
    return t


def load_record(path: Path | str) -> dict:
    """Read a ``bench_digitize.json``; :class:`InputError` if it is missing, not JSON or
    not a ``recon bench digitize`` record."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"benchmark record {path} does not exist (expected a bench_digitize.json)")
    if path.is_dir():
        raise InputError(f"benchmark record {path} is a folder; expected a file (bench_digitize.json)")
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(f"cannot read benchmark record {path}: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise InputError(f"benchmark record {path} is not a JSON file: expected UTF-8 text, found binary data") from exc
    try:
        record = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(
            f"benchmark record {path} is not valid JSON: {exc.msg} at line {exc.lineno}, column {exc.colno}"
        ) from exc
    _check_record(record, str(path))
    return record


def _check_record(record: Any, name: str) -> None:
    if not isinstance(record, dict):
        raise InputError(f"{name}: expected a `{BENCHMARK}` record (a JSON object), found a JSON {_kind(record)}")
    found = record.get("benchmark")
    if found != BENCHMARK:
        what = f"a record whose benchmark is {found!r}" if found is not None else "no \"benchmark\" field"
        raise InputError(
            f"{name}: expected a `{BENCHMARK}` record (\"benchmark\": \"{BENCHMARK}\", as "
            f"bench_digitize.json has), found {what}"
        )
    rows = record.get("rows")
    if not isinstance(rows, list):
        raise InputError(f"{name}: expected a list of per-view \"rows\", found {_kind(rows)}")
    for i, row in enumerate(rows):
        if not isinstance(row, dict) or not isinstance(row.get("scan"), str) or not isinstance(row.get("view"), str):
            raise InputError(f"{name}: row {i}: expected an object with string \"scan\" and \"view\", found {row!r:.120}")


def _kind(value: Any) -> str:
    if value is None:
        return "nothing (null or missing)"
    return {dict: "object", list: "array", str: "string", bool: "boolean"}.get(type(value), "number")


def _views(record: dict, name: str) -> tuple[dict[tuple[str, str], dict], int]:
    """``({(scan, view): row}, rows left out)``: the adaptive rows of a record, in order."""
    views: dict[tuple[str, str], dict] = {}
    left_out = 0
    for row in record["rows"]:
        if row.get("mode", "adaptive") != "adaptive":
            left_out += 1
            continue
        key = (row["scan"], row["view"])
        if key in views:
            raise InputError(f"{name}: view {_show_view(key)} appears twice among its adaptive rows; expected once")
        views[key] = row
    return views, left_out


def _show_view(key: tuple[str, str]) -> str:
    return f"{key[0]}/{key[1]}"


def _value(row: dict, metric: str, name: str) -> Optional[float]:
    """The row's value of ``metric`` (None where the row holds null)."""
    where = f"{name}: view {_show_view((row['scan'], row['view']))}"
    if metric.startswith(_FSCORE_PREFIX):
        t = _fscore_threshold(metric)
        scores = row.get("fscore")
        if scores is None:
            return None
        if not isinstance(scores, dict):
            raise InputError(f"{where}: expected \"fscore\" to map thresholds to values, found {_kind(scores)}")
        match = [k for k in scores if _as_float(k) == t]
        if not match:
            raise InputError(
                f"{where}: no F-score at {t:g} cm for --metrics {metric}; its thresholds are "
                f"{', '.join(map(str, scores)) or 'none'} (cm)"
            )
        value, label = scores[match[0]], f"fscore {match[0]}"
    else:
        if metric not in row:
            raise InputError(
                f"{where}: no {metric!r} (an older record?); its metrics are "
                f"{', '.join(k for k in row if _metric_like(row[k])) or 'none'}"
            )
        value, label = row[metric], metric
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InputError(f"{where}: {label}: expected a finite number or null, found {value!r:.60}")
    return float(value)


def _metric_like(value: Any) -> bool:
    return value is None or (isinstance(value, (int, float)) and not isinstance(value, bool))


def _as_float(text: Any) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.nan


# --------------------------------------------------------------------------------------
# The comparison
# --------------------------------------------------------------------------------------


def _paired(a: list[float], b: list[float], better: str) -> dict:
    """Means, medians, paired differences B − A and the better/worse/equal counts."""
    n = len(a)
    d = [y - x for x, y in zip(a, b)]
    sign = -1 if better == "lower" else 1
    out: dict[str, Any] = {
        "better": better,
        "n": n,
        "mean_a": statistics.fmean(a) if n else None,
        "mean_b": statistics.fmean(b) if n else None,
        "median_a": statistics.median(a) if n else None,
        "median_b": statistics.median(b) if n else None,
        "b_better": sum(1 for x in d if x * sign > 0),
        "b_worse": sum(1 for x in d if x * sign < 0),
        "equal": sum(1 for x in d if x == 0),
        "mean_diff": statistics.fmean(d) if n else None,
        "diff_standard_error": statistics.stdev(d) / math.sqrt(n) if n >= 2 else None,
        "median_diff": statistics.median(d) if n else None,
    }
    return out


def _fscore_means(rows: Sequence[dict], name: str) -> dict:
    """``{"n", "mean": {threshold: mean}}``: mean F-scores over the rows that have them
    (thresholds every such row has)."""
    have = [r["fscore"] for r in rows if isinstance(r.get("fscore"), dict)]
    if not have:
        return {"n": 0, "mean": {}}
    keys = [k for k in have[0] if all(k in s for s in have)]
    means = {}
    for k in keys:
        vals = [s[k] for s in have]
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in vals):
            raise InputError(f"{name}: fscore {k}: expected finite numbers in every row")
        means[k] = statistics.fmean(float(v) for v in vals)
    return {"n": len(have), "mean": means}


def compare_records(a: dict, b: dict, metrics: Sequence[str], names: tuple[str, str] = ("A", "B")) -> dict:
    """The paired comparison of two ``recon bench digitize`` records (see the module
    docstring); ``names`` name the records in error messages. Raises
    :class:`InputError` for a record that is not one, a view of ``b`` missing in ``a``,
    no shared views or an unknown metric."""
    metrics = tuple(metrics)
    if not metrics:
        raise InputError("--metrics: expected at least one metric, found none")
    directions = {m: better_direction(m) for m in metrics}
    name_a, name_b = names
    _check_record(a, name_a)
    _check_record(b, name_b)
    views_a, left_a = _views(a, name_a)
    views_b, left_b = _views(b, name_b)
    missing = [k for k in views_b if k not in views_a]
    if missing:
        raise InputError(
            f"{name_b}: {len(missing)} of its {len(views_b)} views are not in {name_a} (the reference), e.g. "
            f"{', '.join(map(_show_view, missing[:_FEW]))}; expected B's views to be a subset of A's"
        )
    shared = [k for k in views_a if k in views_b]  # A's order
    if not shared:
        raise InputError(
            f"{name_a} and {name_b} share no views: expected rows with the same (scan, view), found "
            f"{len(views_a)} adaptive rows in {name_a} and {len(views_b)} in {name_b}"
        )
    only_a = [k for k in views_a if k not in views_b]
    rows_a = [views_a[k] for k in shared]
    rows_b = [views_b[k] for k in shared]

    per_metric = {}
    for metric in metrics:
        va = [_value(r, metric, name_a) for r in rows_a]
        vb = [_value(r, metric, name_b) for r in rows_b]
        keep = [i for i in range(len(shared)) if va[i] is not None and vb[i] is not None]
        result = _paired([va[i] for i in keep], [vb[i] for i in keep], directions[metric])
        result["missing"] = {
            "views": len(shared) - len(keep),
            "null_in_a": sum(v is None for v in va),
            "null_in_b": sum(v is None for v in vb),
        }
        per_metric[metric] = result
    return {
        "n": len(shared),
        "views_only_in_a": {"count": len(only_a), "first": [_show_view(k) for k in only_a[:_FEW]]},
        "rows_left_out": {"a": left_a, "b": left_b},  # dense (non-adaptive) rows
        "metrics_definition": {"a": a.get("metrics_definition"), "b": b.get("metrics_definition")},
        "metrics": per_metric,
        "fscore_mean": {"a": _fscore_means(rows_a, name_a), "b": _fscore_means(rows_b, name_b)},
    }


# --------------------------------------------------------------------------------------
# The command
# --------------------------------------------------------------------------------------


def _num(value: Optional[float], spec: str = ".4f") -> str:
    return "-" if value is None else format(value, spec)


def _table(result: dict) -> str:
    head = f"{'metric':<18} {'better':<6} {'n':>4} {'mean A':>9} {'mean B':>9} {'B-A':>9} {'s.e.':>8} " \
           f"{'median A':>9} {'median B':>9}  B better/worse/equal"
    lines = [head]
    for metric, r in result["metrics"].items():
        lines.append(
            f"{metric:<18} {r['better']:<6} {r['n']:>4} {_num(r['mean_a']):>9} {_num(r['mean_b']):>9} "
            f"{_num(r['mean_diff'], '+.4f'):>9} {_num(r['diff_standard_error']):>8} "
            f"{_num(r['median_a']):>9} {_num(r['median_b']):>9}  {r['b_better']}/{r['b_worse']}/{r['equal']}"
            + (f"  (left out, null on a side: {r['missing']['views']})" if r["missing"]["views"] else "")
        )
    for side in ("a", "b"):
        f = result["fscore_mean"][side]
        scores = "  ".join(f"{v:.3f}@{k}cm" for k, v in f["mean"].items()) or "none"
        lines.append(f"mean F-score {side.upper()}: {scores}")
    return "\n".join(lines)


def run_bench_compare(cfg: BenchCompareConfig) -> int:
    """Read both records, print the comparison and write it to ``cfg.output`` if set."""
    from recon.io import check_output_path, write_json

    for m in cfg.metrics:  # a typo costs nothing
        better_direction(m)
    if cfg.output is not None:
        check_output_path(cfg.output, force=cfg.force, suffixes=(".json",))
    record_a, record_b = load_record(cfg.a), load_record(cfg.b)
    result = compare_records(record_a, record_b, cfg.metrics, names=(str(cfg.a), str(cfg.b)))
    out = {
        "comparison": "recon bench compare",
        "a": {"path": str(cfg.a), "checkpoint": record_a.get("checkpoint"), "rows": len(record_a["rows"])},
        "b": {"path": str(cfg.b), "checkpoint": record_b.get("checkpoint"), "rows": len(record_b["rows"])},
        **result,
    }
    print(f"A: {cfg.a}\nB: {cfg.b}")
    only = result["views_only_in_a"]["count"]
    print(f"{result['n']} shared views" + (f" ({only} of A's views are not in B: left out)" if only else ""))
    defs = result["metrics_definition"]
    if defs["a"] != defs["b"]:
        print(f"note: the records use different metric definitions ({defs['a']} vs {defs['b']}); "
              "their figures may not be comparable")
    print(_table(result))
    if cfg.output is not None:
        write_json(out, cfg.output, force=cfg.force)
        print(f"wrote {cfg.output}")
    return 0

"""Tests of eval.bench_compare on small hand-made bench digitize records."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from eval.bench_compare import BenchCompareConfig, compare_records, run_bench_compare
from recon.cliargs import add_dataclass_arguments, dataclass_from_args
from recon.errors import InputError, OutputExistsError


def _row(scan, view, chamfer, p2s, normal, f1, iou=0.5, mode="adaptive"):
    return {
        "scan": scan, "view": view, "pose": "walk", "mode": mode, "seconds": 1.0,
        "chamfer_cm": chamfer, "p2s_cm": p2s, "normal": normal, "normal_angle_deg": 10.0, "iou": iou,
        "fscore": {"0.5": f1 / 2, "1.0": f1, "2.0": min(1.0, 2 * f1)},
        "watertight": True, "faces": 1000,
    }


def _record(rows, definition=3):
    return {"benchmark": "recon bench digitize", "metrics_definition": definition, "checkpoint": "m.safetensors",
            "rows": rows}


# Views of A (scan, view) -> (chamfer, p2s, normal, f@1cm, iou); B's values differ per view.
A_VALUES = {
    ("s0", "y000"): (3.0, 2.0, 0.10, 0.40, 0.60),
    ("s0", "y090"): (2.5, 1.8, 0.12, 0.45, 0.62),
    ("s1", "y000"): (4.0, 3.1, 0.20, 0.30, 0.50),
    ("s1", "y090"): (2.0, 1.5, 0.08, 0.55, 0.70),
    ("s2", "y000"): (3.3, 2.2, 0.15, 0.41, 0.58),
    ("s2", "y090"): (9.0, 8.0, 0.30, 0.10, 0.20),  # not in B
}
B_VALUES = {
    ("s0", "y000"): (2.8, 2.0, 0.10, 0.44, 0.61),
    ("s0", "y090"): (2.7, 1.9, 0.11, 0.40, 0.62),
    ("s1", "y000"): (3.1, 2.5, 0.18, 0.38, 0.55),
    ("s1", "y090"): (2.0, 1.4, 0.09, 0.55, 0.69),
    ("s2", "y000"): (3.0, 2.3, 0.14, 0.47, 0.60),
}


def _records():
    rows_a = [_row(s, v, *vals) for (s, v), vals in A_VALUES.items()]
    # a dense row of a shared view, with values far off: must not take part
    rows_a.append(_row("s0", "y000", 50.0, 50.0, 0.9, 0.0, 0.0, mode="dense"))
    keys_b = list(B_VALUES)
    order = [3, 0, 4, 2, 1]  # B's rows in another order than A's
    rows_b = [_row(*keys_b[i], *B_VALUES[keys_b[i]]) for i in order]
    rows_b.insert(2, _row("s1", "y000", 0.1, 0.1, 0.0, 1.0, 1.0, mode="dense"))
    return _record(rows_a), _record(rows_b)


def _expected(column: int, lower_is_better: bool) -> dict:
    """Reference statistics written with numpy, independent of the module."""
    keys = [k for k in A_VALUES if k in B_VALUES]
    a = np.array([A_VALUES[k][column] for k in keys])
    b = np.array([B_VALUES[k][column] for k in keys])
    d = b - a
    better = d < 0 if lower_is_better else d > 0
    worse = d > 0 if lower_is_better else d < 0
    return {
        "n": len(keys), "mean_a": a.mean(), "mean_b": b.mean(), "median_a": np.median(a), "median_b": np.median(b),
        "mean_diff": d.mean(), "diff_standard_error": d.std(ddof=1) / np.sqrt(len(d)), "median_diff": np.median(d),
        "b_better": int(better.sum()), "b_worse": int(worse.sum()), "equal": int((d == 0).sum()),
    }


def _check(result: dict, expected: dict) -> None:
    for key, value in expected.items():
        assert result[key] == pytest.approx(value, rel=1e-12, abs=1e-12), key


def test_paired_statistics_match_numpy_when_rows_are_in_another_order():
    a, b = _records()
    out = compare_records(a, b, ("chamfer_cm", "p2s_cm", "normal", "fscore@1", "iou"))
    assert out["n"] == 5
    assert out["views_only_in_a"]["count"] == 1 and out["views_only_in_a"]["first"] == ["s2/y090"]
    assert out["rows_left_out"] == {"a": 1, "b": 1}
    for metric, column, lower in (("chamfer_cm", 0, True), ("p2s_cm", 1, True), ("normal", 2, True),
                                  ("fscore@1", 3, False), ("iou", 4, False)):
        r = out["metrics"][metric]
        assert r["better"] == ("lower" if lower else "higher")
        assert r["missing"] == {"views": 0, "null_in_a": 0, "null_in_b": 0}
        _check(r, _expected(column, lower))


def test_counts_by_hand():
    a, b = _records()
    r = compare_records(a, b, ("chamfer_cm", "fscore@1.0cm"))["metrics"]
    # Chamfer B - A: -0.2, +0.2, -0.9, 0, -0.3 (lower is better)
    assert (r["chamfer_cm"]["b_better"], r["chamfer_cm"]["b_worse"], r["chamfer_cm"]["equal"]) == (3, 1, 1)
    # F@1cm B - A: +0.04, -0.05, +0.08, 0, +0.06 (higher is better)
    assert (r["fscore@1.0cm"]["b_better"], r["fscore@1.0cm"]["b_worse"], r["fscore@1.0cm"]["equal"]) == (3, 1, 1)


def test_fscore_means_over_the_paired_views():
    a, b = _records()
    out = compare_records(a, b, ("chamfer_cm",))
    keys = [k for k in A_VALUES if k in B_VALUES]
    for side, values in (("a", A_VALUES), ("b", B_VALUES)):
        f1 = np.array([values[k][3] for k in keys])
        got = out["fscore_mean"][side]
        assert got["n"] == 5
        assert got["mean"]["1.0"] == pytest.approx(f1.mean())
        assert got["mean"]["0.5"] == pytest.approx((f1 / 2).mean())
        assert got["mean"]["2.0"] == pytest.approx(np.minimum(1.0, 2 * f1).mean())


def test_null_values_leave_the_view_out_of_that_metric_on_both_sides():
    a, b = _records()
    a["rows"][1]["normal"] = None  # s0/y090 in A
    b["rows"][0]["normal"] = None  # s1/y090 in B (first of B's order)
    out = compare_records(a, b, ("normal", "chamfer_cm"))
    r = out["metrics"]["normal"]
    assert r["n"] == 3 and r["missing"] == {"views": 2, "null_in_a": 1, "null_in_b": 1}
    keys = [("s0", "y000"), ("s1", "y000"), ("s2", "y000")]
    d = np.array([B_VALUES[k][2] - A_VALUES[k][2] for k in keys])
    assert r["mean_diff"] == pytest.approx(d.mean())
    assert r["diff_standard_error"] == pytest.approx(d.std(ddof=1) / np.sqrt(3))
    assert r["mean_a"] == pytest.approx(np.mean([A_VALUES[k][2] for k in keys]))
    assert out["metrics"]["chamfer_cm"]["n"] == 5  # other metrics keep the view


def test_standard_error_is_none_for_one_view_and_stats_none_for_none():
    a = _record([_row("s0", "y000", 3.0, 2.0, 0.1, 0.4)])
    b = _record([_row("s0", "y000", 2.0, 2.0, None, 0.4)])
    out = compare_records(a, b, ("chamfer_cm", "normal"))
    r = out["metrics"]["chamfer_cm"]
    assert r["n"] == 1 and r["mean_diff"] == pytest.approx(-1.0) and r["diff_standard_error"] is None
    r = out["metrics"]["normal"]
    assert r["n"] == 0 and r["mean_a"] is None and r["mean_diff"] is None and r["b_better"] == 0


def test_view_of_b_missing_in_a_is_an_error_naming_it():
    a, b = _records()
    b["rows"].append(_row("s9", "y180", 1.0, 1.0, 0.1, 0.5))
    with pytest.raises(InputError, match="s9/y180"):
        compare_records(a, b, ("chamfer_cm",), names=("a.json", "b.json"))


def test_duplicate_view_and_bad_values_and_unknown_metric_are_errors():
    a, b = _records()
    with pytest.raises(InputError, match="unknown metric 'chamfer'"):
        compare_records(a, b, ("chamfer",))
    with pytest.raises(InputError, match="fscore@3"):
        compare_records(a, b, ("fscore@3",))  # no such threshold in the rows
    b["rows"][0]["chamfer_cm"] = "2.0"
    with pytest.raises(InputError, match="finite number"):
        compare_records(a, b, ("chamfer_cm",))
    a2, _ = _records()
    a2["rows"].append(_row("s0", "y000", 1.0, 1.0, 0.1, 0.5))
    with pytest.raises(InputError, match="twice"):
        compare_records(a2, _records()[1], ("chamfer_cm",))


def _write(path, obj):
    path.write_text(json.dumps(obj), encoding="utf-8")
    return path


def test_files_that_are_not_bench_records_are_input_errors(tmp_path):
    a, _ = _records()
    good = _write(tmp_path / "a.json", a)
    other = _write(tmp_path / "eval.json", {"benchmark": "eval", "rows": []})
    broken = tmp_path / "broken.json"
    broken.write_text("{not json", encoding="utf-8")
    listing = _write(tmp_path / "list.json", [1, 2])
    cases = [
        (other, "expected a `recon bench digitize` record"),
        (broken, "not valid JSON"),
        (listing, "found a JSON array"),
        (tmp_path / "absent.json", "does not exist"),
        (tmp_path, "is a folder"),
    ]
    for path, message in cases:
        with pytest.raises(InputError, match=message) as info:
            run_bench_compare(BenchCompareConfig(a=good, b=path))
        assert str(path) in str(info.value)


def test_output_is_written_and_not_overwritten_without_force(tmp_path, capsys):
    a, b = _records()
    pa, pb = _write(tmp_path / "a.json", a), _write(tmp_path / "b.json", b)
    out = tmp_path / "cmp.json"
    assert run_bench_compare(BenchCompareConfig(a=pa, b=pb, output=out)) == 0
    written = json.loads(out.read_text(encoding="utf-8"))
    assert written["a"]["path"] == str(pa) and written["b"]["path"] == str(pb) and written["n"] == 5
    _check(written["metrics"]["chamfer_cm"], _expected(0, True))
    assert "chamfer_cm" in capsys.readouterr().out

    out.write_text("keep", encoding="utf-8")
    with pytest.raises(OutputExistsError):
        run_bench_compare(BenchCompareConfig(a=pa, b=pb, output=out))
    assert out.read_text(encoding="utf-8") == "keep"
    run_bench_compare(BenchCompareConfig(a=pa, b=pb, output=out, force=True))
    assert json.loads(out.read_text(encoding="utf-8"))["n"] == 5


def test_cli_flags():
    parser = argparse.ArgumentParser()
    add_dataclass_arguments(parser, BenchCompareConfig)
    ns = parser.parse_args(["A.json", "B.json", "--metrics", "chamfer_cm", "fscore@1", "-o", "c.json", "--force"])
    cfg = dataclass_from_args(BenchCompareConfig, ns)
    assert (str(cfg.a), str(cfg.b), cfg.metrics, str(cfg.output), cfg.force) == (
        "A.json", "B.json", ("chamfer_cm", "fscore@1"), "c.json", True)
    cfg = dataclass_from_args(BenchCompareConfig, parser.parse_args(["A.json", "B.json"]))
    assert cfg.metrics == ("chamfer_cm", "p2s_cm", "normal") and cfg.output is None and not cfg.force

"""recon bench table: several bench_digitize records as one table and chart (Table 1)."""

import json
import math

import pytest

from eval.bench_table import BenchTableConfig, run_bench_table
from recon.errors import InputError, OutputExistsError


def _record(path, chamfers, seconds, views=None, dense=False, source="predicted"):
    views = views or [f"y{i:03d}" for i in range(len(chamfers))]
    rows = [{"scan": "scan_0", "view": v, "mode": "adaptive", "chamfer_cm": c, "p2s_cm": c / 2, "normal": 0.1,
             "normal_angle_deg": 20.0, "seconds": s, "fscore": {"0.5": 0.2, "1.0": 0.5}}
            for v, c, s in zip(views, chamfers, seconds)]
    if dense:
        rows.append({**rows[0], "mode": "dense", "seconds": 99.0, "peak_rss_mb": 900.0})
        rows[1]["peak_rss_mb"] = 500.0
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"benchmark": "recon bench digitize", "method": "pifu", "resolution": 256,
                                "normal_source": source, "rows": rows}))
    return path


def test_the_table_gives_each_records_mean_and_standard_error(tmp_path, capsys):
    a = _record(tmp_path / "pifu" / "bench_digitize.json", [2.0, 3.0, 4.0], [1.0, 2.0, 9.0], dense=True)
    b = _record(tmp_path / "hd" / "bench_digitize.json", [1.0, 2.0, 3.0], [3.0, 4.0, 5.0], source="gt")
    assert run_bench_table(BenchTableConfig(records=(a, b), output_dir=tmp_path / "t")) == 0
    table = json.loads((tmp_path / "t" / "table.json").read_text())
    pifu, hd = table["rows"]
    assert pifu["label"] == "pifu" and hd["normal_source"] == "gt"
    assert pifu["chamfer_cm"]["mean"] == pytest.approx(3.0) and pifu["chamfer_cm"]["sem"] == pytest.approx(1 / math.sqrt(3))
    assert hd["p2s_cm"]["mean"] == pytest.approx(1.0) and pifu["fscore"] == pytest.approx({"0.5": 0.2, "1.0": 0.5})
    # medians over the adaptive rows; the dense row only gives its own figure
    assert pifu["seconds_per_image"] == 2.0 and pifu["dense_seconds_per_image"] == 99.0
    assert hd["dense_seconds_per_image"] is None and pifu["views"] == 3
    assert pifu["peak_rss_mb_max"] == 900.0 and hd["peak_rss_mb_max"] is None  # the dense row's; none recorded
    md = (tmp_path / "t" / "table.md").read_text()
    assert "| pifu | 256³ | predicted |" in md and "3.00 ± 0.58" in md and "| 99.0 | 900 |" in md and md == capsys.readouterr().out.split("wrote")[0]
    assert (tmp_path / "t" / "table.png").stat().st_size > 0
    with pytest.raises(OutputExistsError, match="already exists; pass --force"):
        run_bench_table(BenchTableConfig(records=(a, b), output_dir=tmp_path / "t"))


def test_records_of_other_views_and_wrong_labels_are_refused(tmp_path):
    a = _record(tmp_path / "a" / "bench_digitize.json", [2.0, 3.0], [1.0, 1.0])
    b = _record(tmp_path / "b" / "bench_digitize.json", [2.0, 3.0], [1.0, 1.0], views=["y000", "y090"])
    with pytest.raises(InputError, match="record 'b': scores other views than 'a'"):
        run_bench_table(BenchTableConfig(records=(a, b), output_dir=tmp_path / "t"))
    with pytest.raises(InputError, match="labels: expected one per record"):
        run_bench_table(BenchTableConfig(records=(a,), labels=("x", "y"), output_dir=tmp_path / "t"))
    assert not (tmp_path / "t").exists()

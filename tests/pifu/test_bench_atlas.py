"""recon bench atlas: the Pareto front, and a CI-sized atlas of the shipped PIFu model on a tiny held-out set."""

import json

import pytest

from eval.bench_atlas import digitize_points, pareto_front
from recon.cli import main


def test_the_pareto_front_keeps_exactly_the_points_nothing_beats_in_both():
    pts = [(1.0, 5.0), (2.0, 3.0), (3.0, 4.0), (4.0, 1.0), (0.5, 9.0), (2.0, 2.5)]
    assert pareto_front(pts) == [4, 0, 5, 3]  # (3, 4) is beaten by (2, 2.5); (2, 3) too
    assert pareto_front([]) == []
    # a slow exhaustive check on random points
    import random

    rng = random.Random(0)
    for _ in range(20):
        pts = [(rng.random(), rng.random()) for _ in range(15)]
        dominated = {i for i, p in enumerate(pts) for q in pts if q != p and q[0] <= p[0] and q[1] <= p[1]}
        assert sorted(pareto_front(pts)) == sorted(set(range(15)) - dominated)


def test_points_average_each_mode_of_a_record():
    rows = [{"mode": "adaptive", "chamfer_cm": 1.0, "p2s_cm": 1.0, "normal": 0.1, "fscore": {"1.0": 0.5}, "seconds": 2.0,
             "peak_rss_mb": 100.0},
            {"mode": "adaptive", "chamfer_cm": 3.0, "p2s_cm": 2.0, "normal": 0.3, "fscore": {"1.0": 0.7}, "seconds": 4.0,
             "peak_rss_mb": 300.0},
            {"mode": "dense", "chamfer_cm": 2.0, "p2s_cm": 1.5, "normal": 0.2, "fscore": {"1.0": 0.6}, "seconds": 9.0,
             "peak_rss_mb": 500.0}]
    a, d = digitize_points({"rows": rows}, "pifu", 256, 2, "x.json")
    assert (a["mode"], a["images"], a["chamfer_cm"], a["fscore_1cm"], a["seconds_median"], a["peak_rss_mb"]) == \
        ("adaptive", 2, 2.0, pytest.approx(0.6), 3.0, 300.0)
    assert (d["mode"], d["images"], d["chamfer_cm"]) == ("dense", 1, 2.0)


def test_a_tiny_atlas_measures_every_setting_once_and_resumes(tiny_set, tmp_path, capsys):
    out = tmp_path / "atlas"
    args = ["bench", "atlas", "--views", str(tiny_set), "--methods", "pifu", "--resolutions", "32", "48",
            "--threads", "1", "2", "--dense-max-resolution", "48", "--scans", "1", "--views-per-scan", "2",
            "--view-step", "1", "--image-resolution", "128", "--output-dir", str(out)]
    assert main(args) == 0
    atlas = json.loads((out / "atlas.json").read_text())
    rows = atlas["rows"]
    settings = sorted((r["resolution"], r["threads"], r["mode"]) for r in rows)
    assert settings == [(r, t, m) for r in (32, 48) for t in (1, 2) for m in ("adaptive", "dense")]
    assert all(r["images"] == 2 and r["chamfer_cm"] > 0 and r["peak_rss_mb"] > 100 for r in rows)
    # dense spends most evaluations far from the surface; adaptive at the same resolution less
    far = {(r["resolution"], r["threads"], r["mode"]): r["far_evaluation_fraction"] for r in rows}
    assert far[(48, 1, "adaptive")] < far[(48, 1, "dense")] <= 1.0
    # the front holds the points no other point beats in both seconds and Chamfer
    front = set(atlas["pareto"]["pifu"])
    assert front == set(pareto_front([(r["seconds_median"], r["chamfer_cm"]) for r in rows]))
    assert all(r["pareto"] == (i in front) for i, r in enumerate(rows))
    assert (out / "atlas.png").stat().st_size > 0 and "| pifu |" in (out / "atlas.md").read_text()
    # a finished atlas is refused without --force; an interrupted one resumes without redoing its runs
    assert main(args) != 0
    assert "exists" in capsys.readouterr().err
    logs = {p: p.stat().st_mtime_ns for p in (out / "runs").glob("*/log.txt")}
    assert len(logs) == 4
    (out / "atlas.json").unlink()
    (out / "atlas.png").unlink()
    (out / "atlas.md").unlink()
    assert main(args) == 0
    assert {p: p.stat().st_mtime_ns for p in (out / "runs").glob("*/log.txt")} == logs
    assert json.loads((out / "atlas.json").read_text())["rows"] == rows
    assert main(["bench", "atlas", "--views", str(tiny_set), "--methods", "nope", "--output-dir",
                 str(tmp_path / "x")]) != 0


def test_quick_mode_runs_its_few_minute_grid(tiny_set, tmp_path):
    out = tmp_path / "quick"
    assert main(["bench", "atlas", "--quick", "--views", str(tiny_set), "--methods", "pifu", "--image-resolution",
                 "128", "--view-step", "1", "--output-dir", str(out)]) == 0
    atlas = json.loads((out / "atlas.json").read_text())
    assert atlas["quick"] is True
    assert sorted((r["resolution"], r["threads"], r["mode"], r["images"]) for r in atlas["rows"]) == [
        (128, 2, "adaptive", 1), (128, 2, "dense", 1), (192, 2, "adaptive", 1)]

"""recon report: the page's tables hold the records' numbers, and in a real headless
Chromium the page loads without console errors and its viewer draws the meshes (a
screenshot that is not blank and changes when the view is rotated or switched)."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from eval.report import flatten_summary, row_columns
from recon.cli import main

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def _bench_folder(root: Path) -> dict:
    """A benchmark folder as `recon bench digitize --keep-meshes` leaves it: a record, a
    chart, a kept mesh per row and the GT scans; plus a training run's metrics."""
    import trimesh
    from PIL import Image

    views = root / "views"
    bench = root / "bench"
    (bench / "meshes").mkdir(parents=True)
    rows = []
    for i, (scan, radius) in enumerate((("scan_a", 0.30), ("scan_b", 0.25))):
        (views / scan).mkdir(parents=True)
        gt = trimesh.creation.icosphere(subdivisions=4, radius=radius)
        gt.export(views / scan / "scan.ply")
        pred = trimesh.creation.capsule(height=0.3, radius=radius * 0.9)  # a different shape: errors vary
        pred.export(bench / "meshes" / f"{scan}_y000.ply")
        rows.append({"scan": scan, "view": "y000", "pose": "walk", "gt": str(views / scan / "scan.ply"),
                     "chamfer_cm": 3.25 + i, "p2s_cm": 2.125 + i, "fscore": {"1.0": 0.375 - 0.1 * i},
                     "watertight": True})
    record = {"benchmark": "recon bench digitize", "method": "pifu", "resolution": 256, "views": str(views),
              "summary": {"images": 2, "chamfer_cm": {"mean": 3.75, "median": 3.75, "sem": 0.5},
                          "fscore": {"1.0": {"mean": 0.325, "median": 0.325, "sem": 0.05}},
                          "by_pose": {"walk": {"chamfer_cm": {"mean": 3.75, "median": 3.75, "sem": 0.5}}}},
              "rows": rows}
    (bench / "bench_digitize.json").write_text(json.dumps(record))
    Image.fromarray(np.full((20, 30, 3), 128, np.uint8)).save(bench / "bench_digitize.png")
    run = root / "run"
    run.mkdir()
    (run / "metrics.jsonl").write_text("\n".join(json.dumps(d) for d in (
        {"event": "train", "step": 10, "loss": 1.0}, {"event": "train", "step": 20, "loss": 0.5},
        {"event": "val", "step": 20, "iou": 0.625})) + "\n")
    return record


def test_summaries_flatten_to_dotted_keys_and_rows_to_their_scalar_columns():
    flat = dict(flatten_summary({"images": 2, "chamfer_cm": {"mean": 1.0, "median": 0.5, "sem": 0.1},
                                 "fscore": {"1.0": {"mean": 0.3, "median": 0.2, "sem": None}},
                                 "by_pose": {"walk": {"iou": {"mean": 0.5, "median": 0.5, "sem": 0.0}}}}))
    assert flat["images"] == {"value": 2}
    assert flat["chamfer_cm"] == {"mean": 1.0, "median": 0.5, "sem": 0.1}
    assert flat["fscore.1.0"]["sem"] is None and "by_pose.walk.iou" in flat
    cols = row_columns([{"scan": "a", "chamfer_cm": 1.0, "fscore": {"1.0": 0.5}, "stages": {"x": [1, 2]}},
                        {"scan": "b", "extra": True}])
    assert cols == ["scan", "chamfer_cm", "fscore.1.0", "extra"]


def test_bad_sources_and_existing_outputs_are_refused_by_name(tmp_path, capsys):
    assert main(["report", str(tmp_path / "missing"), "-o", str(tmp_path / "r.html")]) != 0
    assert "no such folder" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["report", str(tmp_path / "empty"), "-o", str(tmp_path / "r.html")]) != 0
    assert "no benchmark record" in capsys.readouterr().err
    _bench_folder(tmp_path / "b")
    (tmp_path / "r.html").write_text("mine")
    assert main(["report", str(tmp_path / "b"), "-o", str(tmp_path / "r.html")]) != 0
    assert (tmp_path / "r.html").read_text() == "mine"  # not overwritten without --force
    assert main(["report", str(tmp_path / "b"), "-o", str(tmp_path / "r.txt")]) != 0


def test_the_page_is_self_contained(tmp_path):
    _bench_folder(tmp_path)
    out = tmp_path / "report.html"
    assert main(["report", str(tmp_path), "-o", str(out)]) == 0
    page = out.read_text()
    assert "http://" not in page and "https://" not in page  # nothing to fetch
    assert page.count("data:image/png;base64,") == 2  # the chart and the run's curves
    data = json.loads(page.split('id="report-data">')[1].split("</script>")[0])
    names = sorted(m["name"] for m in data["meshes"])
    assert names == ["scan_a y000", "scan_b y000"]
    assert all("error_cm" in m["prediction"] and "error_cm" in m["truth"] for m in data["meshes"])


@pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed (make setup installs it)")
def test_in_headless_chromium_the_viewer_draws_and_the_tables_show_the_records_numbers(tmp_path):
    sync_api = pytest.importorskip("playwright.sync_api")
    import io

    from PIL import Image

    record = _bench_folder(tmp_path)
    out = tmp_path / "report.html"
    assert main(["report", str(tmp_path), "-o", str(out)]) == 0
    args = ["--headless", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
            "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run"]
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=args)
        page = browser.new_page(viewport={"width": 1100, "height": 900})
        errors = []
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(out.as_uri())
        page.wait_for_function("window.reconViewer && window.reconViewer.ready", timeout=30_000)
        assert page.evaluate("window.reconViewer.error") is None
        canvas = page.locator("#viewer-canvas")

        def shot():
            return np.asarray(Image.open(io.BytesIO(canvas.screenshot())).convert("RGB")).astype(np.int16)

        first = shot()
        drawn = (np.abs(first - 255).sum(2) > 30).mean()
        assert 0.02 < drawn < 0.9, drawn  # a mesh on the white background, not a blank or a full canvas
        assert len(np.unique(first.reshape(-1, 3), axis=0)) > 50  # shaded and coloured, not a flat fill
        box = canvas.bounding_box()
        cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
        page.mouse.move(cx, cy)
        page.mouse.down()
        page.mouse.move(cx + 150, cy + 40, steps=5)
        page.mouse.up()
        rotated = shot()
        assert np.abs(rotated - first).mean() > 1.0  # the view turned
        page.check('input[name="viewer-show"][value="both"]')
        both = shot()
        assert np.abs(both - rotated).mean() > 1.0
        page.select_option("#viewer-mesh", index=1)
        assert np.abs(shot() - both).mean() > 0.5
        # the tables show the record's numbers
        cell = page.locator('#summary-0 td[data-key="chamfer_cm.mean"]')
        assert float(cell.inner_text()) == pytest.approx(record["summary"]["chamfer_cm"]["mean"], rel=1e-3)
        cell = page.locator('#summary-0 td[data-key="fscore.1.0.sem"]')
        assert float(cell.inner_text()) == pytest.approx(0.05, rel=1e-3)
        page.locator("#rows-0").evaluate("t => t.closest('details').open = true")
        shown = [float(c) for c in page.locator('#rows-0 td[data-key="chamfer_cm"]').all_inner_texts()]
        assert shown == pytest.approx([r["chamfer_cm"] for r in record["rows"]], rel=1e-3)
        shown = [float(c) for c in page.locator('#rows-0 td[data-key="fscore.1.0"]').all_inner_texts()]
        assert shown == pytest.approx([r["fscore"]["1.0"] for r in record["rows"]], rel=1e-3)
        browser.close()
    assert errors == []

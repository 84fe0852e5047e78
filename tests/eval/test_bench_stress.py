"""recon bench stress (single image): the perturbations do what they say, the camera of
every perturbed view still sees the scan where its mask is, failures are counted by
kind, a curve breaks where its Chamfer doubles, and a CI-sized run resumes."""

import json

import numpy as np
import pytest

from eval.stress import break_level, check_mesh, point_summary
from recon.cli import main


@pytest.fixture(scope="module")
def heldout_scan(tmp_path_factory):
    from eval.synth import ScanSetConfig, write_scan_set

    root = tmp_path_factory.mktemp("stress_scans")
    write_scan_set(root, ScanSetConfig(count=1, seed=9000, workers=1, tiny=True), progress=False)
    return root


def _disk(n=256, r=70.0):
    yy, xx = np.mgrid[0:n, 0:n]
    return (yy - n / 2) ** 2 + (xx - n / 2) ** 2 <= r * r


def test_noisy_mask_moves_the_boundary_by_about_its_amplitude():
    from eval.stress import noisy_mask

    disk = _disk()
    perimeter = 2 * np.pi * 70.0
    assert noisy_mask(disk, 0, np.random.default_rng(0))[0] is disk
    for amp in (2.0, 8.0):
        m, rms = noisy_mask(disk, amp, np.random.default_rng(1))
        assert rms == pytest.approx(amp)
        moved = (m ^ disk).sum() / perimeter  # mean |displacement| along the boundary, px
        # a Gaussian displacement of RMS A moves the boundary by A * sqrt(2 / pi) ~ 0.8 A on average
        assert 0.5 * amp < moved < 1.1 * amp, (amp, moved)


def test_occlusion_covers_the_share_and_is_cut_from_the_mask():
    from eval.bench_stress import occlude

    disk = _disk()
    rgb = np.zeros(disk.shape + (3,), np.uint8)
    for share in (0.1, 0.4):
        out, mask, (y0, y1, x0, x1) = occlude(rgb, disk, share, np.random.default_rng(3))
        covered = 1 - mask.sum() / disk.sum()
        assert share <= covered < share + 0.03
        assert (out[y0:y1, x0:x1] == 128).all() and not mask[y0:y1, x0:x1].any()
        assert (out[mask] == 0).all()  # the rest of the image is untouched


def test_failures_are_counted_by_kind_and_a_curve_breaks_where_chamfer_doubles():
    import trimesh

    assert check_mesh(None) == "empty" and check_mesh(trimesh.Trimesh()) == "empty"
    bad = trimesh.creation.box()
    bad.vertices[0, 0] = np.nan
    assert check_mesh(bad) == "nan" and check_mesh(trimesh.creation.box()) is None
    ok = lambda c: {"failure": None, "chamfer_cm": c, "p2s_cm": c, "seconds": 1.0}  # noqa: E731
    rows = [ok(1.0), ok(3.0), {"failure": "crash", "error": "RuntimeError: x"}, {"failure": "refused", "error": "y"}]
    p = point_summary("c", "m", 1, "1", rows)
    assert p["chamfer_cm"] == 2.0 and p["failures"] == {"crash": 1, "refused": 1, "nan": 0, "empty": 0}
    assert p["errors"] == ["RuntimeError: x", "y"] and p["items"] == 4
    points = [point_summary("c", "m", lv, str(lv), [ok(c)]) for lv, c in [(0, 1.0), (1, 1.9), (2, 2.0), (3, 5.0)]]
    assert break_level(points) == {"reference_chamfer_cm": 1.0, "breaks_at": 2, "fails_at": None}
    failed = point_summary("c", "m", 9, "9", [{"failure": "empty"}])
    assert failed["chamfer_cm"] is None
    assert break_level(points[:2] + [failed]) == {"reference_chamfer_cm": 1.0, "breaks_at": 9, "fails_at": 9}


def test_every_perturbed_view_keeps_its_camera_on_the_scan(heldout_scan, tmp_path):
    """The scan rendered through a perturbed view's own camera covers that view's mask:
    a shifted, cut, pitched or perspective image and its camera agree."""
    from eval.bench_stress import BenchStressConfig, prepare_view, variant_of
    from recon.image import read_mask
    from recon.io import read_mesh
    from recon.render import Renderer

    cfg = BenchStressConfig(scans=heldout_scan, output_dir=tmp_path, quick=True)
    subject = sorted(heldout_scan.glob("scan_*"))[0]
    mesh = read_mesh(subject / "scan.ply")
    for curve, level in [("off-centre", 30), ("cut-off", 30), ("pitch-up", 30), ("pitch-down", 30),
                         ("perspective", 1.5), ("resolution", 128)]:
        item = prepare_view(cfg, subject, 0, 0.0, variant_of(curve, level))
        cam = item["camera"]
        mask = read_mask(item["mask"], (cam.height, cam.width))
        drawn = Renderer(mesh).render(cam, ("mask",))["mask"]
        iou = (drawn & mask).sum() / (drawn | mask).sum()
        assert iou > 0.98, (curve, iou)
    cut = prepare_view(cfg, subject, 0, 0.0, variant_of("cut-off", 30))["camera"]
    assert cut.height < 512 and cut.width == 512


def test_a_quick_stress_run_measures_every_curve_and_resumes(heldout_scan, tmp_path, capsys):
    from eval.bench_stress import IMAGE_CURVES

    out = tmp_path / "stress"
    args = ["bench", "stress", "--quick", "--scans", str(heldout_scan), "--methods", "pifu", "--output-dir", str(out)]
    assert main(args) == 0
    record = json.loads((out / "bench_stress.json").read_text())
    curves = {c["curve"]: c for c in record["curves"]}
    assert list(curves) == list(IMAGE_CURVES)
    for name, c in curves.items():
        levels = IMAGE_CURVES[name][1]
        assert [p["level"] for p in c["points"]] == [levels[0], levels[-1]]
        assert all(p["items"] == 1 and sum(p["failures"].values()) == 0 and p["chamfer_cm"] > 0 for p in c["points"])
    # the clean view is digitized once: every curve that starts from it starts from the same figure
    refs = {curves[n]["points"][0]["chamfer_cm"] for n in ("mask-grow", "mask-noise", "occlusion", "cut-off",
                                                            "pitch-up", "perspective")}
    assert len(refs) == 1
    assert curves["mask-shrink"]["points"][-1]["chamfer_cm"] > curves["mask-shrink"]["points"][0]["chamfer_cm"]
    assert (out / "bench_stress.png").stat().st_size > 0 and "**mask-grow** (pifu" in (out / "bench_stress.md").read_text()
    # finished: refused without --force; interrupted: resumed from the point files without digitizing again
    assert main(args) != 0 and "exists" in capsys.readouterr().err
    points = {p: p.stat().st_mtime_ns for p in (out / "points").rglob("*.json")}
    assert len(points) == 2 * len(IMAGE_CURVES)
    for name in ("bench_stress.json", "bench_stress.png", "bench_stress.md"):
        (out / name).unlink()
    assert main(args) == 0
    assert {p: p.stat().st_mtime_ns for p in (out / "points").rglob("*.json")} == points
    assert json.loads((out / "bench_stress.json").read_text())["curves"] == record["curves"]
    # another seed is another measurement: its points are redone
    for name in ("bench_stress.json", "bench_stress.png", "bench_stress.md"):
        (out / name).unlink()
    assert main(args + ["--seed", "1", "--curves", "occlusion"]) == 0
    changed = out / "points" / "occlusion" / "pifu" / "40.json"
    assert changed.stat().st_mtime_ns != points[changed]
    # the record reads in recon report: a row a point, the chart beside it
    assert main(["report", str(out), "-o", str(tmp_path / "report.html")]) == 0
    page = (tmp_path / "report.html").read_text()
    assert "recon bench stress" in page and "occlusion" in page and "bench_stress.png" in page


def test_refusals_name_the_input(heldout_scan, tmp_path, capsys):
    base = ["bench", "stress", "--quick", "--scans", str(heldout_scan), "--output-dir", str(tmp_path / "x")]
    assert main(base + ["--curves", "rain"]) != 0
    assert "curves: unknown ['rain']" in capsys.readouterr().err
    assert main(base + ["--methods", "neuralbody"]) != 0
    assert "not a single-image method" in capsys.readouterr().err
    assert main(base + ["--methods", "none"]) != 0
    assert "expected --video CLIP" in capsys.readouterr().err
    assert main(base + ["--video", str(tmp_path)]) != 0
    assert "expected a clip of recon synth video" in capsys.readouterr().err
    assert main(["bench", "stress", "--scans", str(tmp_path / "nope"), "--output-dir", str(tmp_path / "y")]) != 0
    assert "no such folder" in capsys.readouterr().err
    assert main(base + ["--subjects", "3", "--no-quick", "--curves", "mask-grow"]) != 0
    assert "expected 3 scan folders" in capsys.readouterr().err


def test_a_refused_input_and_a_crash_are_rows_not_tracebacks(heldout_scan, tmp_path):
    from eval.bench_stress import BenchStressConfig, digitize_item, prepare_view, variant_of
    from recon.errors import InputError

    cfg = BenchStressConfig(scans=heldout_scan, output_dir=tmp_path, quick=True)
    item = prepare_view(cfg, sorted(heldout_scan.glob("scan_*"))[0], 0, 0.0, variant_of("mask-grow", 0))

    class Refuses:
        def digitize(self, *a, **k):
            raise InputError("mask: expected a subject, found an empty mask")

    class Crashes:
        def digitize(self, *a, **k):
            raise RuntimeError("out of memory\nmore")

    assert digitize_item(Refuses(), item, 32) == {"scan": item["scan"], "yaw": 0.0, "failure": "refused",
                                                  "error": "mask: expected a subject, found an empty mask"}
    row = digitize_item(Crashes(), item, 32)
    assert row["failure"] == "crash" and row["error"] == "RuntimeError: out of memory"

"""The video half of recon bench stress: each perturbation writer on a tiny clip (what it
changes, by how much, what the trainer then reads, what stays a link), a tiny quick run
of two curves (points in order, failures counted, resumed without retraining, a changed
setting recomputed) and the refusals."""

import dataclasses
import json
import os
import shutil
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from eval import stress_video as sv
from eval.stress import mask_boundary, signed_distance
from recon.errors import InputError
from recon.video_set import read_video_set

TRAIN, HELD_OUT = [0, 1, 3, 4], 2


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    """2 frames, 5 cameras (training 0, 1, 3, 4; camera 2 held out) at 128² (at 64² the
    limbs are 2-3 px wide and a mask boundary has too few pixels to measure)."""
    from eval.video import VideoConfig, write_video_set

    root = tmp_path_factory.mktemp("stress_video") / "clip"
    write_video_set(root, VideoConfig(frames=2, views=5, train_views=4, resolution=128, tiny=True, workers=1),
                    progress=False)
    return root


def _files(root):
    return sorted(p.relative_to(root) for p in root.rglob("*") if p.is_file() and p.name != sv.PERTURBATION_RECORD)


def _is_link(a, b) -> bool:
    return os.path.samefile(a, b)


def assert_reads_back_identical(src, dst):
    """Every file of ``src`` is in ``dst``, the images are links, and the reader gives
    the same cameras, masks, bodies and poses."""
    assert _files(dst) == _files(src)
    a, b = read_video_set(src), read_video_set(dst)
    for ca, cb in zip(a.cameras, b.cameras):
        np.testing.assert_allclose(cb.R, ca.R, atol=1e-12)
        np.testing.assert_allclose(cb.t, ca.t, atol=1e-9)
        np.testing.assert_array_equal(cb.K, ca.K)
    for f in range(len(a.ims)):
        np.testing.assert_array_equal(b.vertices(f), a.vertices(f))
        for x, y in zip(b.pose(f), a.pose(f)):
            np.testing.assert_array_equal(x, y)
        for v in range(len(a.cameras)):
            assert _is_link(b.image_path(f, v), a.image_path(f, v))
            np.testing.assert_array_equal(b.mask(f, v), a.mask(f, v))


def _chi_bounds(n: int) -> tuple[float, float]:
    """The 99.9 % interval of the RMS / σ of n draws of N(0, σ²) (chi distribution)."""
    from scipy.stats import chi2

    return float(np.sqrt(chi2.ppf(0.0005, n) / n)), float(np.sqrt(chi2.ppf(0.9995, n) / n))


def test_views_and_frames_are_training_choices_in_a_linked_copy(clip, tmp_path):
    from neuralbody.training import training_views

    rec = sv.perturb_views(clip, tmp_path / "v4", 4)
    assert rec["train_views"] == TRAIN and rec["train_frames"] is None
    assert json.loads((tmp_path / "v4" / "splits.json").read_text())["train_views"] == TRAIN
    assert_reads_back_identical(clip, tmp_path / "v4")
    for k, want in ((3, [0, 1, 4]), (2, [0, 3]), (1, [0])):  # evenly spaced over 0, 1, 3, 4, the first kept
        rec = sv.perturb_views(clip, tmp_path / f"v{k}", k)
        assert rec["train_views"] == want
        # what the trainer reads when it is given no --views: the copy's splits.json
        assert training_views(SimpleNamespace(views=()), tmp_path / f"v{k}") == want
        assert json.loads((tmp_path / f"v{k}" / "splits.json").read_text())["test_views"] == [HELD_OUT]
    for k, want in ((2, [0, 1]), (1, [0])):
        rec = sv.perturb_fewer_frames(clip, tmp_path / f"f{k}", k)
        assert rec["train_frames"] == want and rec["train_views"] == TRAIN
    assert_reads_back_identical(clip, tmp_path / "f1")
    with pytest.raises(InputError, match=r"level of video-views: expected a whole number of training cameras of "
                                         r"the clip in 1..4, got 5"):
        sv.perturb_views(clip, tmp_path / "v5", 5)
    with pytest.raises(InputError, match=r"level of video-fewer-frames: .* frames of the clip in 1..2, got 30"):
        sv.perturb_fewer_frames(clip, tmp_path / "f30", 30)


def test_global_pose_noise_moves_rh_th_and_the_vertices_together(clip, tmp_path):
    sv.perturb_pose_global(clip, tmp_path / "p0", 0)  # the clean reference: a copy of links
    assert_reads_back_identical(clip, tmp_path / "p0")
    rec = sv.perturb_pose_global(clip, tmp_path / "p5", 5, seed=3)
    rec10 = sv.perturb_pose_global(clip, tmp_path / "p10", 10, seed=3)
    a, b = read_video_set(clip), read_video_set(tmp_path / "p5")
    rot, trans = [], []
    for f, row in enumerate(rec["frames"]):
        (Rh, Th), (Rh2, Th2) = a.pose(f), b.pose(f)
        R, R2 = (Rotation.from_rotvec(x).as_matrix() for x in (Rh, Rh2))
        turn = np.degrees(Rotation.from_matrix(R2 @ R.T).as_rotvec())  # measured from the files
        np.testing.assert_allclose(turn, row["rotation_deg"], atol=1e-6)
        np.testing.assert_allclose((Th2 - Th) * 100, row["translation_cm"], atol=1e-6)
        # the body-frame shape the trainer builds its codes on is unchanged: only the placement moved
        np.testing.assert_allclose((b.vertices(f) - Th2) @ R2, (a.vertices(f) - Th) @ R, atol=2e-5)
        assert np.abs(b.vertices(f) - a.vertices(f)).max() > 0.01
        rot += list(turn)
        trans += list((Th2 - Th) * 100)
        # the same unit draws at every level: twice the level, twice the noise
        np.testing.assert_allclose(rec10["frames"][f]["rotation_deg"], 2 * np.asarray(row["rotation_deg"]), atol=1e-12)
    lo, hi = _chi_bounds(12)  # 2 frames x 3 axes x (rotation, translation)
    assert lo < np.sqrt(np.mean(np.square(rot + trans))) / 5 < hi
    assert rec["rotation_rms_deg"] == pytest.approx(np.sqrt(np.mean(np.square(rot))))
    for f in range(2):
        assert _is_link(tmp_path / "p5" / "scans" / f"{f}.ply", clip / "scans" / f"{f}.ply")
        for v in range(5):
            assert _is_link(b.image_path(f, v), a.image_path(f, v)) and _is_link(b.mask_path(f, v), a.mask_path(f, v))
        assert not _is_link(tmp_path / "p5" / "params" / f"{f}.npy", clip / "params" / f"{f}.npy")


def test_body_pose_noise_reposes_the_body_model(clip, tmp_path):
    from recon.body import ANNY_BONE_NAMES, PHENOTYPE_NAMES, AnnyBody, Phenotype, Pose, joint_angles
    from recon.camera_io import safe_load_npy

    sv.perturb_pose_body(clip, tmp_path / "b0", 0)  # the clean reference: a copy of links
    assert_reads_back_identical(clip, tmp_path / "b0")
    rec = sv.perturb_pose_body(clip, tmp_path / "b5", 5)
    joints = rec["joints"]
    assert len(joints) == 18 and "root" not in joints and "upperleg01.L" in joints
    a, b = read_video_set(clip), read_video_set(tmp_path / "b5")

    def pose(root, f):
        params = safe_load_npy(root / "params" / f"{f}.npy")
        return params, Pose(dict(zip(ANNY_BONE_NAMES, params["anny_poses"].reshape(-1, 3))))

    diffs, body = [], AnnyBody()
    for f in range(2):
        (pa, clean), (pb, noisy) = pose(clip, f), pose(tmp_path / "b5", f)
        for x, y in zip(b.pose(f), a.pose(f)):
            np.testing.assert_array_equal(x, y)  # Rh and Th stay
        for bone in ANNY_BONE_NAMES:
            d = joint_angles(noisy, bone) - joint_angles(clean, bone)
            if bone in joints:
                diffs += list(d)
            else:
                np.testing.assert_allclose(d, 0, atol=1e-9)  # the root and the other bones stay
        # the vertices are the body model posed in the noisy pose, placed as the frame's body
        phenotype = Phenotype.from_dict(dict(zip(PHENOTYPE_NAMES, pb["anny_phenotype"].ravel())))
        R = Rotation.from_rotvec(b.pose(f)[0]).as_matrix()
        canonical = (b.vertices(f) - b.pose(f)[1]) @ R
        offset = canonical - body.pose(phenotype, noisy).vertices
        assert offset.std(0).max() < 2e-5  # one rigid shift: the root joint kept where the clean body's is
        shift = np.linalg.norm(b.vertices(f) - a.vertices(f), axis=1)
        assert 0.5 < shift.mean() * 100 < 20
        assert shift.mean() * 100 == pytest.approx(rec["frames"][f]["vertex_shift_cm"])
    lo, hi = _chi_bounds(len(diffs))  # 2 frames x 18 joints x 3 angles
    assert len(diffs) == 108 and lo < np.sqrt(np.mean(np.square(diffs))) / 5 < hi


def _boundary_change(src, dst, f, v):
    """The signed boundary displacement (px) measured at the source mask's boundary pixels."""
    a, b = read_video_set(src), read_video_set(dst)
    m, m2 = a.mask(f, v), b.mask(f, v)
    return (signed_distance(m2) - signed_distance(m))[mask_boundary(m)]


def test_mask_noise_moves_the_training_masks_boundary_by_the_level(clip, tmp_path):
    from neuralbody.data import RayConfig, VideoRays

    sv.perturb_mask_noise(clip, tmp_path / "m0", 0)  # the clean reference: a copy of links
    assert_reads_back_identical(clip, tmp_path / "m0")
    rms = {}
    for level in (4, 8):
        rec = sv.perturb_mask_noise(clip, tmp_path / f"m{level}", level)
        assert len(rec["masks"]) == 8 and all(r["boundary_rms_px"] == pytest.approx(level) for r in rec["masks"])
        d = np.concatenate([_boundary_change(clip, tmp_path / f"m{level}", f, v) for f in range(2) for v in TRAIN])
        # the RMS without the pixels where a limb vanished or two parts merged (|d| > 3 levels)
        rms[level] = np.sqrt(np.mean(d[np.abs(d) < 3 * level] ** 2))
    # 4 px: the measured RMS is the level within the pixel grid's quantisation (±0.5 px of
    # distance-transform steps on a 4-px move: ~12 %) and a few limbs that inward moves cap
    assert 0.85 < rms[4] / 4 < 1.2
    assert rms[8] > 1.4 * rms[4]  # 8 px: limbs 5-8 px wide at 128² cap it below 8, but it grows
    a, b = read_video_set(clip), read_video_set(tmp_path / "m4")
    for f in range(2):
        assert _is_link(b.mask_path(f, HELD_OUT), a.mask_path(f, HELD_OUT))  # the held-out camera is exact
        for v in range(5):
            assert _is_link(b.image_path(f, v), a.image_path(f, v))
    # what the trainer reads: its rays' silhouettes (and its colour target's black background) are the new masks
    rays = VideoRays(read_video_set(tmp_path / "m4", None, TRAIN), RayConfig(rays_per_step=64, edge_px=1))
    for f in range(2):
        for k, v in enumerate(TRAIN):
            np.testing.assert_array_equal(rays.frames[f]["views"][k]["silhouette"], b.mask(f, v))
            assert not np.array_equal(b.mask(f, v), a.mask(f, v))


def test_camera_noise_turns_and_moves_the_training_cameras_only(clip, tmp_path):
    sv.perturb_camera_noise(clip, tmp_path / "c0", 0)  # the clean reference: a copy of links
    assert_reads_back_identical(clip, tmp_path / "c0")
    rec = sv.perturb_camera_noise(clip, tmp_path / "c2", 2, seed=1)
    rec4 = sv.perturb_camera_noise(clip, tmp_path / "c4", 4, seed=1)
    a, b = read_video_set(clip), read_video_set(tmp_path / "c2")
    draws = []
    for row, row4 in zip(rec["cameras"], rec4["cameras"]):
        ca, cb = a.cameras[row["camera"]], b.cameras[row["camera"]]
        turn = np.degrees(Rotation.from_matrix(cb.R @ ca.R.T).as_rotvec())
        np.testing.assert_allclose(turn, row["rotation_deg"], atol=1e-6)
        np.testing.assert_allclose((cb.center - ca.center) * 100, row["centre_cm"], atol=1e-4)  # annots: mm
        np.testing.assert_allclose(row4["centre_cm"], 2 * np.asarray(row["centre_cm"]), atol=1e-9)
        draws += list(turn) + list((cb.center - ca.center) * 100)
    assert [r["camera"] for r in rec["cameras"]] == TRAIN
    lo, hi = _chi_bounds(24)  # 4 cameras x 3 axes x (rotation, centre)
    assert lo < np.sqrt(np.mean(np.square(draws))) / 2 < hi
    held = b.cameras[HELD_OUT]
    np.testing.assert_allclose(held.R, a.cameras[HELD_OUT].R, atol=1e-12)
    np.testing.assert_allclose(held.t, a.cameras[HELD_OUT].t, atol=1e-9)
    for f in range(2):
        for v in range(5):
            assert _is_link(b.image_path(f, v), a.image_path(f, v)) and _is_link(b.mask_path(f, v), a.mask_path(f, v))


def test_dropped_images_are_empty_masks_the_trainer_skips(clip, tmp_path):
    from neuralbody.data import RayConfig, VideoRays

    sv.perturb_dropped_frames(clip, tmp_path / "d0", 0)  # the clean reference: a copy of links
    assert_reads_back_identical(clip, tmp_path / "d0")
    drops = {}
    for level, want in ((50, 4), (75, 6)):
        rec = sv.perturb_dropped_frames(clip, tmp_path / f"d{level}", level, seed=2)
        drops[level] = {tuple(p) for p in rec["dropped"]}
        assert rec["images"] == 8 and len(drops[level]) == want and rec["dropped_share"] == level / 100
        b = read_video_set(tmp_path / f"d{level}")
        for f in range(2):
            kept = [v for v in TRAIN if (f, v) not in drops[level]]
            assert kept  # every frame keeps a camera
            for v in range(5):
                assert b.mask(f, v).any() == ((f, v) not in drops[level])
                assert _is_link(b.image_path(f, v), read_video_set(clip).image_path(f, v))
        # the trainer leaves exactly the dropped pairs out
        rays = VideoRays(read_video_set(tmp_path / f"d{level}", None, TRAIN), RayConfig(rays_per_step=64, edge_px=1))
        assert {(s["frame"], s["camera"]) for s in rays.skipped} == drops[level]
    assert drops[50] < drops[75]  # one order: a harder level drops the easier one's images and more
    with pytest.raises(InputError, match=r"level of video-dropped-frames: expected a share in 0..75 % \(every frame "
                                         r"keeps one of the clip's 4 training cameras\), got 80"):
        sv.perturb_dropped_frames(clip, tmp_path / "d80", 80)


def test_a_writer_replaces_its_own_copy_and_refuses_any_other_folder(clip, tmp_path):
    sv.perturb_mask_noise(clip, tmp_path / "m", 2)
    sv.perturb_mask_noise(clip, tmp_path / "m", 0)  # an earlier copy is replaced
    assert_reads_back_identical(clip, tmp_path / "m")
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "keep.txt").write_text("mine")
    with pytest.raises(InputError, match=r"dst .*other: exists and is not a perturbed clip"):
        sv.perturb_mask_noise(clip, tmp_path / "other", 2)
    assert (tmp_path / "other" / "keep.txt").read_text() == "mine"


def test_a_quick_run_resumes_its_points_and_recomputes_a_changed_setting(clip, tmp_path, monkeypatch):
    calls = []
    real = sv._train

    def counted(cfg):  # the trainer, counted; it falls over on the dropped-frames copy
        calls.append((str(cfg.data), cfg.trainer.resume))
        if "video-dropped-frames" in str(cfg.data):
            raise RuntimeError("boom: the trainer fell over")
        return real(cfg)

    monkeypatch.setattr(sv, "_train", counted)
    root = tmp_path / "stress"
    cfg = sv.VideoStressConfig(clip=clip, curves=("video-pose-global", "video-dropped-frames"), quick=True,
                               keep_work=True)
    curves = sv.run_video_stress(cfg, root, progress=False)
    assert len(calls) == 3  # the clean reference once for both curves, then each curve's most severe level
    assert [c["curve"] for c in curves] == ["video-pose-global", "video-dropped-frames"]
    assert [[p["level"] for p in c["points"]] for c in curves] == [[0, 10], [0, 75]]
    assert [p["label"] for p in curves[0]["points"]] == ["0°/0cm", "10°/10cm"]
    (ref, noisy), (ref2, dropped) = (c["points"] for c in curves)
    for p in (ref, noisy, ref2):
        assert p["items"] == 1 and sum(p["failures"].values()) == 0
        assert np.isfinite(p["chamfer_cm"]) and np.isfinite(p["psnr_db"]) and p["density_level"] > 0
    assert ref2["chamfer_cm"] == ref["chamfer_cm"] and ref2["shared_reference"]  # one clean reference, trained once
    assert noisy["perturbation"]["rotation_rms_deg"] > 0 and curves[0]["fails_at"] is None
    assert dropped["failures"] == {"crash": 1, "refused": 0, "nan": 0, "empty": 0} and dropped["chamfer_cm"] is None
    assert any("boom: the trainer fell over" in e for e in dropped["errors"])
    assert curves[1]["fails_at"] == 75 and curves[1]["breaks_at"] == 75  # no scores: broken
    files = sorted((root / "points").rglob("*.json"))
    assert len(files) == 5  # two curves x two levels, and the clean reference
    stamps = {p: p.stat().st_mtime_ns for p in files}
    # the same run again: every point read back, nothing trained
    again = sv.run_video_stress(cfg, root, progress=False)
    assert len(calls) == 3 and again == json.loads(json.dumps(curves))
    assert {p: p.stat().st_mtime_ns for p in files} == stamps
    # the same synthetic clip in another folder (another checkout) is named by its synthesis record: read back
    moved = tmp_path / "elsewhere" / "clip"
    shutil.copytree(clip, moved)
    assert sv.run_video_stress(dataclasses.replace(cfg, clip=moved), root, progress=False) == again
    assert len(calls) == 3 and {p: p.stat().st_mtime_ns for p in files} == stamps
    # a changed setting recomputes that curve's points (the other curve's stay); the kept clean run is
    # complete, so it is rescored, not retrained; the work folders go once their points are written
    changed = sv.VideoStressConfig(clip=clip, curves=("video-dropped-frames",), quick=True, resolution=28)
    (curve,) = sv.run_video_stress(changed, root, progress=False)
    assert calls[3:] == [(str(clip), True), (str(root / "work" / "video-dropped-frames" / "75" / "clip"), False)]
    assert sum(curve["points"][0]["failures"].values()) == 0 and curve["points"][1]["failures"]["crash"] == 1
    for p in files:
        assert (p.stat().st_mtime_ns == stamps[p]) == ("video-pose-global" in str(p)), p
    for name in ("video-clean/neuralbody/reference.json", "video-dropped-frames/neuralbody/75.json"):
        point = json.loads((root / "points" / name).read_text())
        assert point["settings"]["score"]["resolution"] == 28
    assert not (root / "work" / "video-clean").exists() and not (root / "work" / "video-dropped-frames").exists()
    assert (root / "work" / "video-pose-global" / "10" / "run" / "model.safetensors").is_file()  # kept


def test_bad_inputs_are_refused_by_name(clip, tmp_path):
    run = lambda **kw: sv.run_video_stress(sv.VideoStressConfig(**{"clip": clip, **kw}), tmp_path / "r",
                                           progress=False)
    with pytest.raises(InputError, match=r"clip .*nowhere: no such folder \(expected a clip of recon synth video"):
        run(clip=tmp_path / "nowhere")
    with pytest.raises(InputError, match=r"curves: expected some of video-views, .*got \['video-blur'\]"):
        run(curves=("video-views", "video-blur"))
    with pytest.raises(InputError, match=r"levels of video-mask-noise: expected strictly rising from 0"):
        run(curves=("video-mask-noise",), levels=("video-mask-noise=0,8,4",))
    with pytest.raises(InputError, match=r"levels of video-pose-body: expected the first to be 0"):
        run(curves=("video-pose-body",), levels=("video-pose-body=2,5",))
    with pytest.raises(InputError, match=r"level of video-views: expected a whole number of training cameras of "
                                         r"the clip in 1..4, got 6"):
        run(curves=("video-views",), levels=("video-views=6,2",))
    with pytest.raises(InputError, match=r"levels of video-views: expected the first to be the clean reference, "
                                         r"the clip's 4, got 3"):
        run(curves=("video-views",), levels=("video-views=3,1",))
    with pytest.raises(InputError, match=r"levels of video-dropped-frames: expected shares up to 75 %"):
        run(curves=("video-dropped-frames",), levels=("video-dropped-frames=0,90",))
    with pytest.raises(InputError, match=r"levels 'video-camera-noise=0,x': expected comma-separated numbers"):
        run(curves=("video-camera-noise",), levels=("video-camera-noise=0,x",))
    with pytest.raises(InputError, match=r"levels 'blur=1': expected CURVE=L1,L2"):
        run(levels=("blur=1",))
    with pytest.raises(InputError, match=r"view: expected a held-out camera of the clip .*got 1"):
        run(view=1)
    with pytest.raises(InputError, match=r"frames: expected distinct frames of the clip in 0..1, got \[0, 7\]"):
        run(frames=(0, 7))
    with pytest.raises(InputError, match=r"config: expected one of \['cpu', 'paper'\], got 'gpu'"):
        run(config="gpu")
    with pytest.raises(InputError, match=r"steps: expected a positive integer, got 0"):
        run(steps=0)
    assert not (tmp_path / "r").exists()  # refused before anything is written


def test_recon_bench_stress_runs_the_video_curves(clip, tmp_path):
    """The CLI: video curves only (--methods none), in the same record, chart and table."""
    from recon.cli import main

    out = tmp_path / "stress"
    assert main(["bench", "stress", "--methods", "none", "--video", str(clip), "--video-curves", "video-views",
                 "--quick", "--output-dir", str(out)]) == 0
    record = json.loads((out / "bench_stress.json").read_text())
    (curve,) = record["curves"]
    assert curve["curve"] == "video-views" and curve["method"] == "neuralbody"
    assert [p["level"] for p in curve["points"]] == [4, 1] and all(p["items"] == 1 for p in curve["points"])
    assert all(p["psnr_db"] is not None for p in curve["points"])
    assert "**video-views** (neuralbody" in (out / "bench_stress.md").read_text()

"""Synthetic multi-view video in the ZJU-MoCap layout: cameras, body parameters, masks, resume."""

import json

import cv2
import numpy as np
import pytest
from scipy.ndimage import binary_dilation
from scipy.spatial.transform import Rotation

from eval.video import VideoConfig, camera_folder, write_video_set
from recon.camera_io import read_zju_annots, safe_load_npy
from recon.errors import InputError
from recon.io import read_mesh


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    out = tmp_path_factory.mktemp("video") / "clip"
    cfg = VideoConfig(frames=2, views=3, train_views=2, resolution=64, tiny=True, workers=1, seed=5)
    counts = write_video_set(out, cfg, progress=False)
    return out, cfg, counts


def test_layout_and_cameras(video):
    out, cfg, counts = video
    assert counts["rendered"] == 2 and counts["train_views"] == [0, 2] and counts["test_views"] == [1]
    cams, ims, size = read_zju_annots(out / "annots.npy")
    assert size == (64, 64) and ims[1] == [f"{camera_folder(c)}/000001.jpg" for c in range(3)]
    for got, want in zip(cams, cfg.cameras()):
        np.testing.assert_allclose(got.t, want.t, atol=1e-9)  # millimetres in the file, metres here
        np.testing.assert_allclose(got.R, want.R, atol=1e-12)
    for frame_ims in ims:
        for rel in frame_ims:
            assert (out / rel).is_file()
            assert (out / "mask" / rel.replace(".jpg", ".png")).is_file()
    assert json.loads((out / "splits.json").read_text())["body_model"] == "anny"


def test_vertices_follow_rh_th_and_scans_fill_the_masks(video):
    out, cfg, _ = video
    cams, _, _ = read_zju_annots(out / "annots.npy")
    verts = [np.load(out / "vertices" / f"{f}.npy") for f in range(2)]
    for f in range(2):
        params = safe_load_npy(out / "params" / f"{f}.npy")
        R = Rotation.from_rotvec(params["Rh"][0]).as_matrix()
        canonical = (verts[f] - params["Th"][0]) @ R  # undo the global transform
        assert canonical[:, 1].min() == pytest.approx(0.0, abs=1e-4)  # feet on the ground at the origin
        assert abs(np.median(canonical[:, 0])) < 0.1 and abs(np.median(canonical[:, 2])) < 0.15
        assert params["anny_poses"].shape[0] == 1 and params["anny_phenotype"].shape == (1, 11)
        assert "poses" not in params and "shapes" not in params  # no SMPL reader mistakes them for its own
        scan = read_mesh(out / "scans" / f"{f}.ply")
        for c, cam in enumerate(cams):
            mask = cv2.imread(str(out / "mask" / camera_folder(c) / f"{f:06d}.png"), cv2.IMREAD_GRAYSCALE) > 0
            mask = binary_dilation(mask)  # 64-px images: vertices on thin limbs' rims miss pixel centres
            uv, z = cam.project(scan.vertices)
            px = np.clip(np.floor(uv).astype(int), 0, 63)
            assert (z > 0).all() and mask[px[:, 1], px[:, 0]].mean() > 0.99
    assert not np.allclose(verts[0], verts[1])  # the subject moves


def test_resume_and_refusal(video, tmp_path):
    out, cfg, _ = video
    with pytest.raises(InputError, match="already holds a finished video"):
        write_video_set(out, cfg, progress=False)
    (out / "params" / "1.npy").unlink()  # frame 1 is now incomplete
    counts = write_video_set(out, cfg, progress=False, force=True)
    assert counts["rendered"] == 1 and (out / "params" / "1.npy").is_file()
    # the clip's record: other settings are refused by name, before anything is written
    assert json.loads((out / "synth.json").read_text())["seed"] == 5 and "workers" not in json.loads(
        (out / "synth.json").read_text())
    (out / "params" / "1.npy").unlink()
    other = VideoConfig(frames=2, views=3, train_views=2, resolution=48, tiny=True, workers=1, seed=5)
    with pytest.raises(InputError, match=r"video folder .*: made with resolution 64 \(this run: 48\)"):
        write_video_set(out, other, progress=False, force=True)
    assert not (out / "params" / "1.npy").exists()
    assert write_video_set(out, cfg, progress=False, force=True)["rendered"] == 1
    with pytest.raises(InputError, match="train_views"):
        VideoConfig(views=2, train_views=3).validate()


def test_camera_that_misses_the_subject_is_flagged(tmp_path):
    cfg = VideoConfig(frames=1, views=2, train_views=1, resolution=32, radius=1.2, tiny=True, workers=1)
    with pytest.warns(UserWarning, match="outside the image"):
        counts = write_video_set(tmp_path / "close", cfg, progress=False)
    assert counts["flagged"] and {f["camera"] for f in counts["flagged"]} <= {0, 1}
    assert json.loads((tmp_path / "close" / "splits.json").read_text())["flagged"] == counts["flagged"]

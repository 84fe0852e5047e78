"""The ZJU-MoCap reader (recon.video_set) on a small video written by the test itself
(not by recon synth video): cameras in metres, masks 0/1, frame numbers from image
names, undistortion, and every bad input named."""


import cv2
import numpy as np
import pytest

from recon.camera import PinholeCamera, look_at
from recon.camera_io import write_zju_annots
from recon.errors import InputError
from recon.video_set import read_video_set


def _video(root, frames=2, views=3, size=(40, 30), mask_dir="mask", numbers=(5, 6), D=None, mm=False):
    cams = []
    for c in range(views):
        R, t = look_at([np.sin(c), 1.0, 3 * np.cos(c)], [0, 1, 0])
        K = np.array([[50.0, 0, 20], [0, 50.0, 15], [0, 0, 1]])
        cams.append(PinholeCamera(K, R, t, *size, np.zeros(5) if D is None else D))
    ims = [[f"cam{c}/{numbers[f]:06d}.jpg" for c in range(views)] for f in range(frames)]
    rng = np.random.default_rng(0)
    for f in range(frames):
        for c in range(views):
            (root / f"cam{c}").mkdir(parents=True, exist_ok=True)
            (root / mask_dir / f"cam{c}").mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(root / ims[f][c]), (rng.random((size[1], size[0], 3)) * 255).astype(np.uint8))
            m = np.zeros((size[1], size[0]), np.uint8)
            m[5:25, 10 + f:30] = 1  # ZJU's 0/1 masks
            cv2.imwrite(str(root / mask_dir / ims[f][c].replace(".jpg", ".png")), m)
        (root / "vertices").mkdir(exist_ok=True)
        (root / "params").mkdir(exist_ok=True)
        v = rng.normal(0, 0.3, (100, 3)) + [0, 1, 0]
        np.save(root / "vertices" / f"{numbers[f]}.npy", v * (1000 if mm else 1))
        np.save(root / "params" / f"{numbers[f]}.npy",
                np.array({"Rh": np.array([[0.0, 0.1 * f, 0.0]]), "Th": np.array([[0.0, 0.0, 0.2 * f]])}, dtype=object),
                allow_pickle=True)
    write_zju_annots(root / "annots.npy", cams, ims)
    return cams


def test_a_small_video_reads_back(tmp_path):
    cams = _video(tmp_path)
    video = read_video_set(tmp_path)
    assert video.frames == [0, 1] and video.views == [0, 1, 2] and video.number(1) == 6
    np.testing.assert_allclose(video.cameras[1].t, cams[1].t)  # annots.npy holds mm; the reader gives metres
    assert video.image(0, 2).shape == (30, 40, 3) and video.image(0, 2).max() <= 1
    m = video.mask(1, 0)
    assert m.dtype == bool and m.sum() == 20 * 19 and m[5, 11] and not m[5, 10]
    assert video.vertices(1).shape == (100, 3)
    Rh, Th = video.pose(1)
    np.testing.assert_allclose(Rh, [0, 0.1, 0]) and np.testing.assert_allclose(Th, [0, 0, 0.2])
    chosen = read_video_set(tmp_path, frames=[1], views=[0, 2])
    assert chosen.frames == [1] and chosen.views == [0, 2]


def test_mask_cihp_and_undistortion(tmp_path):
    D = np.array([-0.2, 0.05, 0.0, 0.0, 0.0])
    _video(tmp_path, mask_dir="mask_cihp", D=D)
    video = read_video_set(tmp_path)
    assert video.mask_dir.name == "mask_cihp"
    raw = video.image(0, 0, undistort=False)
    # the reference: each output pixel's ray through the camera's own distorting projection,
    # then the raw image sampled there (bilinear, pixel centres at integer + 0.5)
    from scipy.ndimage import map_coordinates

    cam = video.cameras[0]
    uv = cam.pixel_centers()
    xn = (uv - cam.K[:2, 2]) / np.diag(cam.K)[:2]
    rays = cam.camera_to_world(np.concatenate([xn, np.ones((len(xn), 1))], 1))
    src, _ = cam.project(rays)
    ref = np.stack([map_coordinates(raw[..., k], [src[:, 1] - 0.5, src[:, 0] - 0.5], order=1, mode="nearest")
                    for k in range(3)], 1).reshape(raw.shape)
    inner = (slice(3, -3), slice(3, -3))  # away from the border, where the two fill differently
    np.testing.assert_allclose(video.image(0, 0)[inner], ref[inner], atol=1e-3)
    assert np.abs(video.image(0, 0) - raw)[inner].max() > 0.1  # the distortion moved the pixels


@pytest.mark.parametrize("damage, message", [
    (lambda r: (r / "mask" / "cam1" / "000006.png").unlink(), "mask .*000006.png: missing"),
    (lambda r: (r / "vertices" / "5.npy").unlink(), "vertices .*5.npy: missing"),
    (lambda r: (r / "annots.npy").unlink(), "no annots.npy"),
    (lambda r: [p.rename(r / "masks_elsewhere") for p in [r / "mask"]], "no mask/ or mask_cihp/"),
])
def test_missing_files_are_named(tmp_path, damage, message):
    _video(tmp_path)
    damage(tmp_path)
    with pytest.raises(InputError, match=message):
        read_video_set(tmp_path)


def test_wrong_units_sizes_and_selections_are_named(tmp_path):
    _video(tmp_path / "mm", mm=True)
    with pytest.raises(InputError, match="expected metres"):
        read_video_set(tmp_path / "mm").vertices(0)
    _video(tmp_path / "ok")
    with pytest.raises(InputError, match=r"views: expected indices in 0..2, got \[7\]"):
        read_video_set(tmp_path / "ok", views=[0, 7])
    cv2.imwrite(str(tmp_path / "ok" / "cam0" / "000005.jpg"), np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(InputError, match="10x10, but annots.npy's camera is 40x30"):
        read_video_set(tmp_path / "ok").image(0, 0)

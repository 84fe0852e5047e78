"""The multi-view video reader (recon.video_set) on small videos written by the test
itself (not by recon synth video), in the ZJU-MoCap and the EasyMocap layouts: cameras
in metres, masks 0/1 or 0/255, frame numbers from image names, undistortion, and every
bad input named."""


import cv2
import numpy as np
import pytest

from recon.camera import PinholeCamera, look_at
from recon.camera_io import write_zju_annots
from recon.errors import InputError
from recon.video_set import read_video_set


def _rig(views, size, D=None):
    """``views`` cameras looking at (0, 1, 0) from about 3 m; K scaled to ``size`` (w, h)."""
    w, h = size
    K = np.array([[1.25 * w, 0, w / 2], [0, 1.25 * w, h / 2], [0, 0, 1]])
    return [PinholeCamera(K, *look_at([np.sin(c), 1.0, 3 * np.cos(c)], [0, 1, 0]), w, h,
                          np.zeros(5) if D is None else D) for c in range(views)]


def _frame_files(root, rng, image, mask, size, f, number, mm=False, mask_value=1):
    """One frame's image and mask of one camera (at ``root``-relative paths), and its
    vertices and params."""
    for rel in (image, mask):
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(root / image), (rng.random((size[1], size[0], 3)) * 255).astype(np.uint8))
    m = np.zeros((size[1], size[0]), np.uint8)
    m[5:25, 10 + f:30] = mask_value  # ZJU's 0/1 masks; renders' 0/255
    cv2.imwrite(str(root / mask), m)
    (root / "vertices").mkdir(exist_ok=True)
    (root / "params").mkdir(exist_ok=True)
    v = rng.normal(0, 0.3, (100, 3)) + [0, 1, 0]
    np.save(root / "vertices" / f"{number}.npy", v * (1000 if mm else 1))
    np.save(root / "params" / f"{number}.npy",
            np.array({"Rh": np.array([[0.0, 0.1 * f, 0.0]]), "Th": np.array([[0.0, 0.0, 0.2 * f]])}, dtype=object),
            allow_pickle=True)


def _video(root, frames=2, views=3, size=(40, 30), mask_dir="mask", numbers=(5, 6), D=None, mm=False):
    """A ZJU-MoCap-layout video: annots.npy (T in mm), cam<c>/<n:06d>.jpg, masks 0/1."""
    cams = _rig(views, size, D)
    ims = [[f"cam{c}/{numbers[f]:06d}.jpg" for c in range(views)] for f in range(frames)]
    rng = np.random.default_rng(0)
    for f in range(frames):
        for c in range(views):
            _frame_files(root, rng, ims[f][c], f"{mask_dir}/{ims[f][c][:-4]}.png", size, f, numbers[f], mm)
    write_zju_annots(root / "annots.npy", cams, ims)
    return cams


def _easymocap(root, cams=None, numbers=(0, 1), pad=6, rot=True, rodrigues=True, no_extri=(), t_scale=1.0):
    """An EasyMocap-layout video of ``cams`` (default: 2 cameras, 16x12): intri.yml and
    extri.yml written with OpenCV (T in metres, times ``t_scale``; Rot_ and/or R_; the
    cameras in ``no_extri`` left out of extri.yml), images/cam<c>/<n>.jpg, masks 0/255."""
    cams = _rig(2, (16, 12)) if cams is None else cams
    names = [f"cam{c}" for c in range(len(cams))]
    root.mkdir(parents=True, exist_ok=True)
    for fname in ("intri.yml", "extri.yml"):
        fs = cv2.FileStorage(str(root / fname), cv2.FILE_STORAGE_WRITE)
        fs.startWriteStruct("names", cv2.FileNode_SEQ)
        for n in names:
            fs.write("", n)
        fs.endWriteStruct()
        for n, cam in zip(names, cams):
            if fname == "intri.yml":
                fs.write(f"K_{n}", cam.K)
                fs.write(f"dist_{n}", cam.D.reshape(1, 5))
            elif n not in no_extri:
                if rodrigues:
                    fs.write(f"R_{n}", cv2.Rodrigues(cam.R)[0])
                if rot:
                    fs.write(f"Rot_{n}", cam.R)
                fs.write(f"T_{n}", cam.t.reshape(3, 1) * t_scale)
        fs.release()
    rng = np.random.default_rng(1)
    size = (cams[0].width, cams[0].height)
    for f, number in enumerate(numbers):
        stem = f"{number:0{pad}d}"
        for n in names:
            _frame_files(root, rng, f"images/{n}/{stem}.jpg", f"mask/{n}/{stem}.png", size, f, number, mask_value=255)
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
    np.testing.assert_allclose(Rh, [0, 0.1, 0])
    np.testing.assert_allclose(Th, [0, 0, 0.2])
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


def test_an_easymocap_video_reads_back(tmp_path):
    cams = _easymocap(tmp_path)
    video = read_video_set(tmp_path)
    assert video.layout == "easymocap" and video.frames == [0, 1] and video.views == [0, 1] and video.number(1) == 1
    for got, want in zip(video.cameras, cams):
        np.testing.assert_allclose(got.K, want.K)
        np.testing.assert_allclose(got.R, want.R, atol=1e-12)
        np.testing.assert_allclose(got.t, want.t, atol=1e-12)  # extri.yml holds metres, kept as they are
        assert (got.width, got.height) == (16, 12) and not got.distorted  # the size of the camera's first image
    assert video.image_path(1, 1) == tmp_path / "images" / "cam1" / "000001.jpg"
    assert video.mask_path(1, 1) == tmp_path / "mask" / "cam1" / "000001.png"
    assert video.image(0, 1).shape == (12, 16, 3) and video.image(0, 1).max() <= 1
    m = video.mask(1, 0)
    assert m.dtype == bool and m.sum() == 7 * 5 and m[5, 11] and not m[5, 10]  # 0/255, rows 5..11, cols 11..15
    assert video.vertices(1).shape == (100, 3)
    Rh, Th = video.pose(1)
    np.testing.assert_allclose(Rh, [0, 0.1, 0])
    np.testing.assert_allclose(Th, [0, 0, 0.2])
    chosen = read_video_set(tmp_path, frames=[1], views=[1])
    assert chosen.frames == [1] and chosen.views == [1] and chosen.mask(1, 1).sum() == 35


def _easymocap_text(path, names, mats):
    """A camera file as EasyMocap's own writer spells it: ``%YAML:1.0``, CRLF, quoted names."""
    lines = ["%YAML:1.0", "---", "names:", *(f'  - "{n}"' for n in names)]
    for key, m in mats.items():
        m = np.atleast_2d(m)
        lines += [f"{key}: !!opencv-matrix", f"  rows: {m.shape[0]}", f"  cols: {m.shape[1]}", "  dt: d",
                  f"  data: [{', '.join(f'{x:.12f}' for x in m.ravel())}]"]
    path.write_bytes(("\r\n".join(lines) + "\r\n").encode())


def test_easymocap_rotations_rodrigues_or_matrix(tmp_path):
    cams = _easymocap(tmp_path / "rvec", rot=False)  # R_ (Rodrigues) only
    for got, want in zip(read_video_set(tmp_path / "rvec").cameras, cams):
        np.testing.assert_allclose(got.R, want.R, atol=1e-12)
    _easymocap(tmp_path / "text")  # the files EasyMocap writes itself, R_ only
    names = ["cam0", "cam1"]
    _easymocap_text(tmp_path / "text" / "intri.yml", names,
                    {f"{k}_{n}": v for n, c in zip(names, cams) for k, v in (("K", c.K), ("dist", c.D.reshape(1, 5)))})
    _easymocap_text(tmp_path / "text" / "extri.yml", names,
                    {f"{k}_{n}": v for n, c in zip(names, cams)
                     for k, v in (("R", cv2.Rodrigues(c.R)[0]), ("T", c.t.reshape(3, 1)))})
    for got, want in zip(read_video_set(tmp_path / "text").cameras, cams):
        np.testing.assert_allclose(got.K, want.K, atol=1e-9)
        np.testing.assert_allclose(got.R, want.R, atol=1e-9)
        np.testing.assert_allclose(got.t, want.t, atol=1e-9)
    _easymocap(tmp_path / "both")
    yml = tmp_path / "both" / "extri.yml"  # Rot_ wins over an R_ that disagrees with it
    fs = cv2.FileStorage(str(yml), cv2.FILE_STORAGE_READ)
    nodes = {k: fs.getNode(k).mat() for k in fs.root().keys() if k != "names"}
    fs.release()
    fs = cv2.FileStorage(str(yml), cv2.FILE_STORAGE_WRITE)
    for k, mat in nodes.items():
        fs.write(k, np.zeros((3, 1)) if k.startswith("R_") else mat)
    fs.release()
    for got, want in zip(read_video_set(tmp_path / "both").cameras, cams):
        np.testing.assert_allclose(got.R, want.R, atol=1e-12)


def test_the_two_layouts_give_the_same_cameras(tmp_path):
    zju = _video(tmp_path / "zju", views=2, size=(16, 12), numbers=(9, 10))
    _easymocap(tmp_path / "emc", zju, numbers=(9, 10), pad=0)  # stems 9, 10: in number order, not by name
    a, b = read_video_set(tmp_path / "zju"), read_video_set(tmp_path / "emc")
    assert a.layout == "zju" and [a.number(f) for f in a.frames] == [b.number(f) for f in b.frames] == [9, 10]
    for ca, cb in zip(a.cameras, b.cameras):  # annots.npy's T is in mm, extri.yml's in m
        for k in ("K", "R", "t", "D"):
            np.testing.assert_allclose(getattr(ca, k), getattr(cb, k), atol=1e-9)
        assert (ca.width, ca.height) == (cb.width, cb.height) == (16, 12)


def _drop_camera_folder(root):
    for p in (root / "images" / "cam0").iterdir():
        p.unlink()
    (root / "images" / "cam0").rmdir()


def _extri_from(**kw):
    """Damage: replace extri.yml by that of an otherwise equal video written with ``kw``."""
    def damage(root):
        _easymocap(root / "other", **kw)
        (root / "other" / "extri.yml").replace(root / "extri.yml")
    return damage


@pytest.mark.parametrize("damage, message", [
    (lambda r: (r / "images" / "cam1" / "000001.jpg").unlink(),
     r"camera 'cam1': images/cam1/ has images of 1 of the cameras' 2 frames; it lacks frame 000001"),
    (_drop_camera_folder, r"camera 'cam0': no folder .*images/cam0"),
    (lambda r: (r / "mask" / "cam1" / "000000.png").unlink(), r"mask .*cam1/000000.png: missing"),
    (lambda r: (r / "vertices" / "1.npy").unlink(), r"vertices .*1.npy: missing"),
    (lambda r: (r / "extri.yml").unlink(),
     r"no annots.npy .* no intri.yml \+ extri.yml .*found intri.yml without extri.yml"),
    (lambda r: (r / "intri.yml").write_text("%YAML:1.0\n---\nnames: [ : :\n {{\n"),
     r"intri.yml: not readable as OpenCV FileStorage YAML \(line \d+: "),
    (_extri_from(no_extri=("cam1",)), r"camera 'cam1' lacks"),
    (_extri_from(t_scale=1000.0), r"T looks like millimetres; EasyMocap's extri.yml stores metres"),
])
def test_bad_easymocap_videos_are_named(tmp_path, damage, message):
    _easymocap(tmp_path)
    damage(tmp_path)
    with pytest.raises(InputError, match=message):
        read_video_set(tmp_path)

"""Single-image dataset writer: files, geometry of the renders, resumability."""

import json

import cv2
import numpy as np
import pytest
import trimesh

from eval.datasets import SingleImageSetConfig, subject_centre, turntable_size, view_name, write_single_image_set
from recon.camera import camera_from_dict
from recon.errors import InputError


@pytest.fixture()
def scan_dirs(tmp_path):
    dirs = []
    for k, mesh in enumerate([trimesh.creation.capsule(height=1.2, radius=0.25), trimesh.creation.box((0.5, 1.6, 0.3))]):
        mesh.apply_translation([0.0, 0.9, 0.0])
        d = tmp_path / "scans" / f"scan_{k:03d}"
        d.mkdir(parents=True)
        mesh.export(d / "scan.ply")
        (d / "meta.json").write_text(json.dumps({"seed": k}))
        dirs.append(d)
    return dirs


def _read(path):
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    return img[..., ::-1] if img.ndim == 3 else img


def test_single_image_set_end_to_end(tmp_path, scan_dirs):
    cfg = SingleImageSetConfig(yaw_step_deg=90, resolutions=(48, 64), workers=2, seed=3)
    out = tmp_path / "set"
    counts = write_single_image_set(scan_dirs, out, cfg, progress=False)
    assert counts == {"scans": 2, "views_per_scan": 4, "views_written": 8, "views_skipped": 0}
    view = out / "scan_000" / "views" / view_name(90.0, 0.0)
    for res in (48, 64):
        for name in ("rgb", "mask", "normal_front", "normal_back", "depth"):
            assert (view / f"{name}_{res}.png").is_file()
    assert (out / "scan_000" / "scan.ply").is_file() and (out / "scan_000" / "meta.json").is_file()

    cam = camera_from_dict(json.loads((view / "camera_64.json").read_text()))
    mask = _read(view / "mask_64.png") > 0
    depth = _read(view / "depth_64.png").astype(np.float64) * 1e-4
    front = _read(view / "normal_front_64.png").astype(np.float64) / 255 * 2 - 1
    back = _read(view / "normal_back_64.png").astype(np.float64) / 255 * 2 - 1
    assert mask.any() and (depth[~mask] == 0).all() and (depth[mask] > 0).all()
    # decoded normals are unit vectors (8-bit quantisation) facing the camera / away from it
    assert np.abs(np.linalg.norm(front[mask], axis=1) - 1).max() < 0.02
    assert (front[mask][:, 2] < 0.05).all() and (back[mask][:, 2] > -0.05).all()
    # the back map covers the same pixels as the front one (orthographic: same rays)
    back_mask = _read(view / "normal_back_64.png").sum(-1) > 0  # background is encoded as 0
    assert (back_mask != mask).sum() <= 0.03 * mask.sum()
    # depth unprojects onto the scan's surface
    mesh = trimesh.load(scan_dirs[0] / "scan.ply", process=False)
    px = cam.pixel_centers()[mask.ravel()]
    X = cam.unproject(px, depth[mask])
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)), o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    dist = scene.compute_distance(o3d.core.Tensor(X.astype(np.float32))).numpy()
    assert dist.max() < 2e-4  # 0.1 mm depth quantisation
    # the camera looks at the subject's centre, written beside it
    look_at = np.array(json.loads((view / "view.json").read_text())["look_at_m"])
    np.testing.assert_allclose(look_at, subject_centre(mesh))
    uv, z = cam.project(look_at[None])
    np.testing.assert_allclose(uv[0], [32.0, 32.0], atol=1e-9)
    assert z[0] == pytest.approx(cam.width / cam.scale)  # where pifu.frame puts the centre plane


def test_subject_centre_stays_with_the_body_when_a_limb_reaches_out():
    """A torso (box) with a thin rod reaching 0.6 m forward: the box centre moves 0.3 m
    towards the rod; the surface median hardly moves, and the turntable image still
    frames the whole subject from every yaw."""
    from eval.datasets import subject_coverage
    from recon.camera import OrthographicCamera

    torso = trimesh.creation.box((0.5, 1.6, 0.3))
    rod = trimesh.creation.box((0.05, 0.05, 0.6))
    rod.apply_translation([0.1, 0.3, 0.15 + 0.3])
    body = trimesh.util.concatenate([torso, rod])
    body.apply_translation([0.2, 0.9, -0.1])
    lo, hi = body.bounds
    c = subject_centre(body)
    assert abs((lo[2] + hi[2]) / 2 - (-0.1)) > 0.29  # the box centre follows the rod
    assert abs(c[2] - (-0.1)) < 0.03 and abs(c[0] - 0.2) < 0.02  # the median stays with the torso
    assert c[1] == pytest.approx((lo[1] + hi[1]) / 2)
    size = turntable_size(body, c, 1.1)
    for yaw in range(0, 360, 30):
        cam = OrthographicCamera.turntable(c, size, float(yaw), 64)
        assert subject_coverage(cam, body.vertices) == 1.0
    # about the box centre the size is the old one: margin x the largest side
    assert turntable_size(torso, np.zeros(3), 1.1) == pytest.approx(1.1 * 1.6)


def test_resume_skips_finished_views_and_ignores_half_written(tmp_path, scan_dirs):
    cfg = SingleImageSetConfig(yaw_step_deg=120, resolutions=(32,), workers=1)
    out = tmp_path / "set"
    write_single_image_set(scan_dirs[:1], out, cfg, progress=False)
    target = out / "scan_000" / "views" / view_name(120.0, 0.0)
    rgb_before = _read(target / "rgb_32.png")
    # a crash mid-view leaves only a hidden temporary folder, never a complete-looking view
    import shutil

    shutil.rmtree(target)
    (out / "scan_000" / "views" / f".{target.name}.crashed").mkdir()
    counts = write_single_image_set(scan_dirs[:1], out, cfg, progress=False)
    assert counts["views_written"] == 1 and counts["views_skipped"] == 2
    np.testing.assert_array_equal(_read(target / "rgb_32.png"), rgb_before)  # same seed -> same view
    assert not (out / "scan_000" / "views" / f".{target.name}.crashed").exists()  # the next run clears it
    assert write_single_image_set(scan_dirs[:1], out, cfg, progress=False)["views_written"] == 0
    # the set's record: another seed or view step is refused by name, before anything is written
    assert json.loads((out / "synth.json").read_text()) == {**cfg.record(), "pitches_deg": [0.0], "resolutions": [32]}
    stamp = (out / "synth.json").stat().st_mtime_ns
    other = SingleImageSetConfig(yaw_step_deg=90, resolutions=(32,), workers=1, seed=4)
    with pytest.raises(InputError, match=r"single-image set .*: made with yaw_step_deg 120 \(this run: 90\), seed 0 "
                                         r"\(this run: 4\)"):
        write_single_image_set(scan_dirs[:1], out, other, progress=False)
    assert (out / "synth.json").stat().st_mtime_ns == stamp and not (out / "scan_000" / "views" / view_name(90.0, 0.0)).exists()
    # more workers render the same set
    assert write_single_image_set(scan_dirs[:1], out, SingleImageSetConfig(yaw_step_deg=120, resolutions=(32,), workers=2),
                                  progress=False)["views_written"] == 0


def test_bad_input(tmp_path, scan_dirs):
    with pytest.raises(InputError, match="expected a complete scan"):
        write_single_image_set([tmp_path], tmp_path / "o", SingleImageSetConfig(resolutions=(32,)), progress=False)
    with pytest.raises(InputError, match="resolutions"):
        write_single_image_set(scan_dirs, tmp_path / "o", SingleImageSetConfig(resolutions=(8,)), progress=False)
    with pytest.raises(InputError, match="parent .* does not exist"):
        write_single_image_set(scan_dirs, tmp_path / "no" / "o", SingleImageSetConfig(resolutions=(32,)), progress=False)


def test_view_that_crops_the_subject_is_flagged(tmp_path, scan_dirs):
    cfg = SingleImageSetConfig(yaw_step_deg=360, resolutions=(32,), workers=1, margin=0.25)
    with pytest.warns(UserWarning, match="outside the image"):
        write_single_image_set(scan_dirs[:1], tmp_path / "set", cfg, progress=False)
    view = json.loads((tmp_path / "set" / "scan_000" / "views" / view_name(0.0, 0.0) / "view.json").read_text())
    assert view["subject_in_view"] < 1 and view["flags"]


def test_photo_like_views(tmp_path, scan_dirs):
    """Photo mode: perspective cameras 2-4 m away whose depth maps unproject onto the scan,
    the subject's depth recorded for weak-perspective digitization, some subjects cut at
    the frame's edge, a cluttered background and a JPEG-like finish; deterministic."""
    from recon.camera import PinholeCamera

    cfg = SingleImageSetConfig(yaw_step_deg=45, resolutions=(64,), workers=1, seed=3, photo=True)
    out = tmp_path / "photo"
    with pytest.warns(UserWarning):  # cut subjects are flagged
        write_single_image_set(scan_dirs[:1], out, cfg, progress=False)
    views = sorted((out / "scan_000" / "views").iterdir())
    records = [json.loads((v / "view.json").read_text()) for v in views]
    assert all(r["camera_model"] == "pinhole" and 2 <= r["photo"]["distance_m"] <= 4 for r in records)
    assert any(r["photo"]["cut_fraction"] != 0 and r["subject_in_view"] < 1 for r in records)
    mesh = trimesh.load(scan_dirs[0] / "scan.ply", process=False)
    view, record = views[0], records[0]
    cam = camera_from_dict(json.loads((view / "camera_64.json").read_text()))
    assert isinstance(cam, PinholeCamera)
    z = cam.world_to_camera(np.array(record["look_at_m"])[None])[0, 2]
    assert record["photo"]["subject_depth_m"] == pytest.approx(z)
    mask = _read(view / "mask_64.png") > 0
    depth = _read(view / "depth_64.png").astype(np.float64) * 1e-4
    X = cam.unproject(cam.pixel_centers()[mask.ravel()], depth[mask])
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)), o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    assert scene.compute_distance(o3d.core.Tensor(X.astype(np.float32))).numpy().max() < 5e-4
    back = _read(view / "normal_back_64.png").astype(np.float64) / 255 * 2 - 1
    back_mask = _read(view / "normal_back_64.png").sum(-1) > 0
    assert (back_mask != mask).sum() <= 0.03 * mask.sum() and (back[back_mask][:, 2] > -0.3).all()
    rgb = _read(view / "rgb_64.png").astype(np.float64)
    assert rgb[~mask].std() > 10  # cluttered, not a plain backdrop
    again = tmp_path / "again"
    with pytest.warns(UserWarning):
        write_single_image_set(scan_dirs[:1], again, cfg, progress=False)
    assert (_read(again / "scan_000" / "views" / view.name / "rgb_64.png") == _read(view / "rgb_64.png")).all()


def test_far_surface_normals_match_the_back_camera():
    from eval.datasets import back_normal_map
    from recon.camera import OrthographicCamera
    from recon.render import Renderer

    r = Renderer(trimesh.creation.capsule(height=1.0, radius=0.3))
    cam = OrthographicCamera.turntable((0, 0, 0), 2.0, 30, 64, pitch_deg=10)
    a, am = back_normal_map(r, cam, (0, 0, 0), 2.0, 30, 10)
    b, bm = r.back_normals(cam)
    assert (am != bm).sum() <= 2 and np.abs(a[am & bm] - b[am & bm]).max() < 1e-4

"""Cameras: projection round trips, conventions, look-at, rigs, JSON form."""

import numpy as np
import pytest

from recon.camera import (
    OrthographicCamera,
    PinholeCamera,
    camera_from_dict,
    load_camera,
    look_at,
    ring_rig,
    save_camera,
)
from recon.errors import InputError, OutputExistsError

RNG = np.random.default_rng(0)


def _pinhole(D=(0, 0, 0, 0, 0)):
    R, t = look_at([1.0, 1.5, 3.0], [0, 1, 0])
    K = np.array([[600.0, 0, 320], [0, 610, 240], [0, 0, 1]])
    return PinholeCamera(K, R, t, 640, 480, np.array(D, float))


def _points(n=200):
    return RNG.uniform(-0.5, 0.5, (n, 3)) + [0, 1, 0]


@pytest.mark.parametrize("D", [(0, 0, 0, 0, 0), (-0.2, 0.05, 0.001, -0.002, 0.01)])
def test_pinhole_project_unproject_round_trip(D):
    cam = _pinhole(D)
    X = _points()
    uv, z = cam.project(X)
    assert (z > 0).all()
    np.testing.assert_allclose(cam.unproject(uv, z), X, atol=1e-7)


def test_orthographic_round_trip_and_scale():
    cam = OrthographicCamera.turntable((0, 1, 0), 2.0, 30.0, 256)
    X = _points()
    uv, z = cam.project(X)
    np.testing.assert_allclose(cam.unproject(uv, z), X, atol=1e-12)
    # one metre across the view direction is `scale` pixels
    a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 0.0]])
    uv, _ = cam.project(a)
    assert np.linalg.norm(uv[0] - uv[1]) == pytest.approx(128.0)


def test_opencv_axes_and_pixel_centres():
    cam = OrthographicCamera.turntable((0, 1, 0), 2.0, 0.0, 4)  # from +Z, looking at -Z
    np.testing.assert_allclose(cam.forward, [0, 0, -1], atol=1e-12)
    uv, _ = cam.project(np.array([[0.5, 1.0, 0.0], [0.0, 1.5, 0.0]]))
    assert uv[0, 0] > 2 and uv[1, 1] < 2  # world +X is image right, world +Y is image up
    centers = cam.pixel_centers()
    np.testing.assert_allclose(centers[0], [0.5, 0.5])
    np.testing.assert_allclose(centers[5], [1.5, 1.5])  # row-major


def test_pinhole_rays_pass_through_their_pixels():
    cam = _pinhole((-0.2, 0.05, 0.001, -0.002, 0.01))
    uv = RNG.uniform([0, 0], [640, 480], (50, 2))
    o, d = cam.rays(uv)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    np.testing.assert_allclose(o, np.broadcast_to(cam.center, o.shape))
    back, _ = cam.project(o + 2.0 * d)
    np.testing.assert_allclose(back, uv, atol=1e-6)


def test_look_at_is_a_rotation_facing_the_target():
    R, t = look_at([2, 2, 2], [0, 0, 0])
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    xc = R @ np.zeros(3) + t
    assert xc[0] == pytest.approx(0, abs=1e-12) and xc[1] == pytest.approx(0, abs=1e-12) and xc[2] > 0


def test_ring_rig_sees_the_target_from_all_sides():
    cams = ring_rig(4, radius=3.0, height=1.0, target=(0, 0.9, 0))
    centers = np.array([c.center for c in cams])
    np.testing.assert_allclose(np.linalg.norm(centers[:, [0, 2]], axis=1), 3.0)
    for c in cams:
        uv, z = c.project(np.array([[0, 0.9, 0]]))
        np.testing.assert_allclose(uv[0], [256, 256], atol=1e-9)
    np.testing.assert_allclose(cams[0].center[[0, 2]], [0, 3], atol=1e-12)


@pytest.mark.parametrize("make", [lambda: _pinhole((-0.1, 0.01, 0, 0, 0)), lambda: OrthographicCamera.turntable((0, 1, 0), 2.0, 90, 64)])
def test_json_round_trip(tmp_path, make):
    cam = make()
    path = tmp_path / "cam.json"
    save_camera(cam, path)
    back = load_camera(path)
    assert type(back) is type(cam) and back.to_dict() == cam.to_dict()
    with pytest.raises(OutputExistsError):
        save_camera(cam, path)


def test_bad_cameras():
    R, t = look_at([0, 0, 3], [0, 0, 0])
    with pytest.raises(InputError, match="expected shape"):
        PinholeCamera(np.eye(2), R, t, 10, 10)
    with pytest.raises(InputError, match="rotation matrix"):
        PinholeCamera(np.eye(3), 2 * R, t, 10, 10)
    with pytest.raises(InputError, match="positive integer width"):
        OrthographicCamera(R, t, 100, 5, 5, 0, 10)
    with pytest.raises(InputError, match="type 'pinhole' or 'orthographic'"):
        camera_from_dict({"type": "fisheye"})
    with pytest.raises(InputError, match="missing field 'K'"):
        camera_from_dict({"type": "pinhole", "R": R.tolist()})
    with pytest.raises(InputError, match=r"expected points of shape \(N, 3\)"):
        _pinhole().project(np.zeros((3, 2)))


@pytest.mark.parametrize("change, message", [
    ({"R": [["a", "b", "c"], [0, 1, 0], [0, 0, 1]]}, r"camera R: expected numbers of shape \(3, 3\), got \[\['a'"),
    ({"R": [[1, 0], [0, 1, 0], [0, 0, 1]]}, r"camera R: expected numbers of shape \(3, 3\)"),
    ({"R": None}, r"camera R: expected numbers of shape \(3, 3\), got None"),
    ({"t": [1, 2]}, r"camera t: expected shape \(3,\), got \(2,\)"),
    ({"scale": "abc"}, r"camera scale \(pixels per metre\): expected a number, got 'abc'"),
    ({"scale": None}, r"camera scale \(pixels per metre\): expected a number, got None"),
    ({"scale": -2}, r"camera scale \(pixels per metre\): expected a positive finite number, got -2.0"),
    ({"cx": float("nan")}, r"camera cx: expected a finite number, got nan"),
    ({"cy": "1"}, r"camera cy: expected a number"),
    ({"width": "x"}, r"camera width: expected a number, got 'x'"),
    ({"height": True}, r"camera height: expected a number, got True"),
])
def test_bad_camera_files_name_the_file_and_the_field(tmp_path, change, message):
    import json

    data = OrthographicCamera.turntable((0, 1, 0), 2.0, 0, 64).to_dict() | change
    path = tmp_path / "cam.json"
    path.write_text(json.dumps(data))  # NaN is written as the JSON extension NaN, which json reads back
    with pytest.raises(InputError, match=rf"camera file {path}: {message}"):
        load_camera(path)


def test_bad_pinhole_distortion_is_named(tmp_path):
    R, t = look_at([0, 0, 3], [0, 0, 0])
    with pytest.raises(InputError, match="camera D: expected 4, 5 or 8 numbers"):
        PinholeCamera(np.eye(3), R, t, 10, 10, D=["a", 0, 0, 0, 0])
    with pytest.raises(InputError, match="camera D: contains NaN"):
        PinholeCamera(np.eye(3), R, t, 10, 10, D=[np.nan, 0, 0, 0, 0])

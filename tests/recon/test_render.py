"""Ray-casting renderer: silhouettes, depth and normals against geometry."""

import numpy as np
import pytest
import trimesh
from scipy.ndimage import binary_erosion
from skimage.draw import polygon

from recon.camera import OrthographicCamera, ring_rig
from recon.errors import InputError
from recon.render import Lighting, Renderer, normal_to_image, render


@pytest.fixture(scope="module")
def sphere():
    m = trimesh.creation.icosphere(subdivisions=4, radius=0.5)
    m.apply_translation([0.1, 1.0, -0.05])
    colors = np.tile(np.array([[200, 100, 50, 255]], np.uint8), (len(m.vertices), 1))
    m.visual.vertex_colors = colors
    return m


def _cameras():
    return [OrthographicCamera.turntable((0, 1, 0), 1.4, 35, 96), ring_rig(3, radius=2.5, width=96, image_height=80)[1]]


@pytest.mark.parametrize("cam", _cameras())
def test_mask_equals_projected_silhouette(sphere, cam):
    out = render(sphere, cam, ("mask",))
    # reference: fill every projected triangle (pixel centres at integer + 0.5)
    uv, _ = cam.project(sphere.vertices)
    covered = np.zeros((cam.height, cam.width), bool)
    for tri in uv[sphere.faces]:
        rr, cc = polygon(tri[:, 1] - 0.5, tri[:, 0] - 0.5, covered.shape)
        covered[rr, cc] = True
    covered = covered.ravel()
    mismatch = (out["mask"].ravel() != covered).sum()
    boundary = (covered.reshape(cam.height, cam.width) ^ binary_erosion(covered.reshape(cam.height, cam.width))).sum()
    assert mismatch <= 0.05 * boundary  # only pixel centres within rounding of a silhouette edge


@pytest.mark.parametrize("cam", _cameras())
def test_depth_and_normals_match_the_sphere(sphere, cam):
    out = render(sphere, cam, ("mask", "depth", "normal"))
    mask = out["mask"]
    assert mask.any() and not mask.all()
    px = cam.pixel_centers()[mask.ravel()]
    X = cam.unproject(px, out["depth"][mask])  # hit points from depth
    center = np.array([0.1, 1.0, -0.05])
    np.testing.assert_allclose(np.linalg.norm(X - center, axis=1), 0.5, atol=2e-3)  # on the (faceted) sphere
    n = out["normal"][mask]
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)
    true_n = (X - center) @ cam.R.T  # analytic normal in the camera frame
    true_n /= np.linalg.norm(true_n, axis=1, keepdims=True)
    assert np.degrees(np.arccos(np.clip((n * true_n).sum(1), -1, 1))).mean() < 0.2
    assert (out["normal"][~mask] == 0).all() and (out["depth"][~mask] == 0).all()


def test_normals_agree_with_face_normals(sphere):
    import open3d as o3d

    cam = _cameras()[1]
    out = render(sphere, cam, ("mask", "normal"))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(sphere.vertices.astype(np.float32)), o3d.core.Tensor(sphere.faces.astype(np.uint32)))
    o, d = cam.rays()
    hit = scene.cast_rays(o3d.core.Tensor(np.concatenate([o, d], 1).astype(np.float32)))
    face_n = hit["primitive_normals"].numpy()[out["mask"].ravel()] @ cam.R.T  # world -> camera
    n = out["normal"][out["mask"]]
    angle = np.degrees(np.arccos(np.clip((n * face_n).sum(1), -1, 1)))
    assert angle.mean() < 2.0 and angle.max() < 6.0  # smooth vs flat normals of a subdivision-4 sphere
    assert (n[:, 2] < 0).all()  # every visible normal faces the camera (camera z points away)


def test_albedo_and_rgb(sphere):
    cam = _cameras()[0]
    out = render(sphere, cam, ("mask", "albedo", "rgb"), lighting=Lighting(), background=(0, 0, 1))
    m = out["mask"]
    np.testing.assert_allclose(out["albedo"][m], np.broadcast_to(np.array([200, 100, 50]) / 255, (m.sum(), 3)), atol=1e-5)
    assert (out["rgb"][~m] == [0, 0, 1]).all()
    assert 0 <= out["rgb"].min() and out["rgb"].max() <= 1
    sh = render(sphere, cam, ("rgb",), lighting=Lighting.random(np.random.default_rng(1), use_sh=True))["rgb"]
    assert np.isfinite(sh).all()


def test_normal_image_is_white_on_background(sphere):
    cam = _cameras()[0]
    out = render(sphere, cam, ("mask", "normal"))
    img = normal_to_image(out["normal"], out["mask"])
    assert (img[~out["mask"]] == 1).all() and img.min() >= 0 and img.max() <= 1


def test_bad_input(sphere):
    with pytest.raises(InputError, match="unknown pass 'shadow'"):
        render(sphere, _cameras()[0], ("shadow",))
    with pytest.raises(InputError, match="non-empty triangle mesh"):
        Renderer(trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), int), process=False))

"""Tests of recon.bodyfit: differentiable anny posing and the single-image body fit.

The fits run on renders of the naked anny body (256 px turntable views), so the mask and
normals are exact; the bounds are measured values with headroom. Four full fits (two at
~12 s each, two short ones) make the file take about a minute."""

from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from recon.body import (  # noqa: E402
    AnnyBody,
    Phenotype,
    Pose,
    _limit_bones,
    joint_angles,
    joint_rotation,
    random_pose,
    walk_pose,
)
from recon.bodyfit import (  # noqa: E402
    FIT_FORMAT,
    MAIN_JOINTS,
    BodyFit,
    FitConfig,
    fit_body,
    load_params,
    pose_vertices,
    render_body,
)
from recon.camera import OrthographicCamera  # noqa: E402
from recon.errors import InputError, OutputExistsError  # noqa: E402

PHENOTYPE = Phenotype(height=0.6, weight=0.4, muscle=0.6, gender=0.3)
# the initial body: one negligible step from the start (facing the camera, neutral pose)
INITIAL = FitConfig(iterations=1, start_iterations=0, global_iterations=0, learning_rate=1e-9, start_yaws_deg=(0.0,))


@pytest.fixture(scope="module")
def body() -> AnnyBody:
    b = AnnyBody()
    b.model
    return b


def _scene(body, yaw):
    """A walking body seen from ``yaw``: (body, camera, mask, normals, depth centre)."""
    gt = body.pose(PHENOTYPE, walk_pose(1.0), on_ground=False, translation=np.array([0.02, 0.0, -0.03]))
    center = 0.5 * (gt.vertices.min(0) + gt.vertices.max(0))
    camera = OrthographicCamera.turntable(center, 2.2, yaw, 256)
    mask, normals = render_body(gt.vertices, gt.faces, camera)
    z = camera.world_to_camera(gt.vertices)[:, 2]
    return gt, camera, mask, normals, 0.5 * float(z.min() + z.max())


def _errors(fit, gt, camera) -> dict[str, float]:
    """MPJPE and mean vertex error (cm), raw and with the mean depth offset removed
    (orthographic depth is unobservable; the fit only holds the depth centre)."""
    idx = [gt.joint_names.index(j) for j in MAIN_JOINTS]
    dj = fit.posed.joints[idx] - gt.joints[idx]
    dv = fit.posed.vertices - gt.vertices
    f = camera.forward

    def aligned(d):
        return d - np.outer(d @ f, f).mean(0)

    return {
        "mpjpe": 100 * float(np.linalg.norm(dj, axis=1).mean()),
        "mpjpe_aligned": 100 * float(np.linalg.norm(aligned(dj), axis=1).mean()),
        "v2v": 100 * float(np.linalg.norm(dv, axis=1).mean()),
        "v2v_aligned": 100 * float(np.linalg.norm(aligned(dv), axis=1).mean()),
    }


@pytest.fixture(scope="module")
def fits(body):
    """{view: (gt, camera, mask, fit, initial fit)} for the front and the side view."""
    out = {}
    for name, yaw in (("front", 0.0), ("side", 90.0)):
        gt, camera, mask, normals, dc = _scene(body, yaw)
        fit = fit_body(mask, camera, normals=normals, depth_center=dc)
        initial = fit_body(mask, camera, normals=normals, depth_center=dc, cfg=INITIAL)
        out[name] = (gt, camera, mask, fit, initial)
    return out


# ---- differentiable posing ----


def test_pose_vertices_matches_anny_body_pose(body):
    pose = random_pose(3, check_self_intersection=False)
    root = np.array([0.2, 0.9, -0.1])
    t = np.array([0.1, -0.3, 0.5])
    pose = pose.updated({"root": root})
    phen = Phenotype(height=0.6, weight=0.3, gender=0.2)
    ref = body.pose(phen, pose, on_ground=False, translation=t)
    angles = np.array([joint_angles(pose, b) for b in _limit_bones()])
    V, J = pose_vertices(body.model, torch.tensor(angles), torch.tensor(root), torch.tensor(t), phen.to_dict())
    assert np.abs(V.detach().numpy() - ref.vertices).max() < 1e-5
    assert np.abs(J.detach().numpy() - ref.joints).max() < 1e-5


def test_gradients_reach_angles_and_phenotype(body):
    angles = torch.zeros(len(_limit_bones()), 3, dtype=torch.float64, requires_grad=True)
    height = torch.tensor(0.5, dtype=torch.float64, requires_grad=True)
    root = torch.tensor([0.0, 0.3, 0.0], dtype=torch.float64, requires_grad=True)
    V, J = pose_vertices(body.model, angles, root, torch.zeros(3), {**Phenotype().to_dict(), "height": height})
    (V[:, 0] ** 2).sum().add((J ** 2).sum()).backward()
    for g in (angles.grad, root.grad, height.grad):
        assert torch.isfinite(g).all() and g.abs().sum() > 0
    assert (angles.grad.abs().sum(1) > 0).sum() > len(_limit_bones()) // 2


# ---- fits to a known body ----


@pytest.mark.parametrize(
    "view, bounds",
    [
        # measured: front mpjpe 5.8 (depth-aligned 5.9) cm, v2v 6.3 cm, IoU 0.91
        ("front", {"mpjpe": 10.0, "mpjpe_aligned": 10.0, "v2v": 11.0, "iou": 0.8}),
        # measured: side mpjpe_aligned 11.3 cm, v2v_aligned 17.7 cm, IoU 0.89; the raw
        # errors (23-28 cm) are dominated by the depth the side view cannot show
        ("side", {"mpjpe_aligned": 16.0, "v2v_aligned": 23.0, "iou": 0.8}),
    ],
)
def test_fit_recovers_a_rendered_walk_pose(fits, view, bounds):
    gt, camera, mask, fit, initial = fits[view]
    err, err0 = _errors(fit, gt, camera), _errors(initial, gt, camera)
    print(view, {k: round(v, 2) for k, v in err.items()}, "initial", {k: round(v, 2) for k, v in err0.items()},
          f"IoU {fit.silhouette_iou:.3f} (initial {initial.silhouette_iou:.3f}) {fit.seconds:.1f} s")
    for key, bound in bounds.items():
        if key != "iou":
            assert err[key] < bound, (key, err[key])
    assert fit.silhouette_iou > bounds["iou"]
    # clearly better than the unfitted start
    assert err["mpjpe_aligned"] < 0.75 * err0["mpjpe_aligned"]
    assert fit.silhouette_iou > initial.silhouette_iou + 0.05
    assert fit.max_limit_excess_deg < 2.0
    assert set(fit.pose.rotations) == set(_limit_bones()) | {"root"}
    assert np.isfinite(list(fit.losses.values())).all()


def test_implausible_masks_give_low_iou(body):
    camera = OrthographicCamera.turntable((0.0, 0.0, 0.0), 2.2, 0.0, 128)
    cheap = FitConfig(iterations=40, start_iterations=10, global_iterations=5, start_yaws_deg=(0.0, 90.0))
    bar = np.zeros((128, 128), bool)
    bar[60:68, 10:118] = True  # a thin horizontal bar
    rng = np.random.default_rng(1)
    blob = rng.random((128, 128)) < 0.3  # scattered noise
    blob[:20] = blob[-20:] = False
    for mask in (bar, blob):
        fit = fit_body(mask, camera, cfg=cheap)
        assert fit.silhouette_iou < 0.4, fit.silhouette_iou  # measured: bar 0.22, blob 0.13


# ---- bad inputs ----


def test_bad_inputs_raise_input_error():
    camera = OrthographicCamera.turntable((0.0, 0.0, 0.0), 2.0, 0.0, 64)
    mask = np.zeros((64, 64), bool)
    mask[10:50, 25:40] = True
    with pytest.raises(InputError, match=r"mask: expected shape .*\(64, 64\).*got \(32, 64\)"):
        fit_body(mask[:32], camera)
    with pytest.raises(InputError, match="mask: expected a silhouette"):
        fit_body(np.zeros((64, 64), bool), camera)
    with pytest.raises(InputError, match=r"normals: expected shape \(H, W, 3\)"):
        fit_body(mask, camera, normals=np.zeros((64, 64, 2)))
    with pytest.raises(InputError, match="camera: expected an OrthographicCamera"):
        fit_body(mask, "front")
    with pytest.raises(InputError, match="FitConfig.learning_rate"):
        fit_body(mask, camera, cfg=FitConfig(learning_rate=-1.0))
    with pytest.raises(InputError, match="init_pose: .*cannot keep"):
        fit_body(mask, camera, init_pose=Pose({"finger1-1.L": [0.1, 0.0, 0.0]}))
    with pytest.raises(InputError, match="pose_vertices: angles: expected shape"):
        pose_vertices(None, torch.zeros(3, 3), torch.zeros(3), torch.zeros(3), {})


# ---- parameters round trip ----


def test_params_round_trip(fits, body, tmp_path):
    fit = fits["front"][3]
    data = json.loads(json.dumps(fit.to_dict()))
    assert data["format"] == FIT_FORMAT
    again = BodyFit.from_dict(data, body)
    assert np.abs(again.posed.vertices - fit.posed.vertices).max() < 1e-6
    assert again.silhouette_iou == pytest.approx(fit.silhouette_iou)
    path = tmp_path / "body.json"
    fit.save_params(path)
    with pytest.raises(OutputExistsError, match="body.json"):
        fit.save_params(path)
    fit.save_params(path, force=True)
    loaded = load_params(path, body)
    assert np.abs(loaded.posed.vertices - fit.posed.vertices).max() < 1e-6
    with pytest.raises(InputError, match="format"):
        BodyFit.from_dict({**data, "format": "other/1"})


def test_facing_yaw_is_the_fit_s_start_yaw_convention_and_turns_with_the_camera():
    from recon.body import AnnyBody, Phenotype, walk_pose
    from recon.bodyfit import FitConfig, facing_yaw_deg, fit_body, render_body
    from recon.camera import OrthographicCamera

    true = AnnyBody().pose(Phenotype(), walk_pose(0.3, stride=0.8))
    yaws = [facing_yaw_deg(true, OrthographicCamera.turntable((0, 0.9, 0), 2.0, a, 96)) for a in (0.0, 30.0, 120.0)]
    turned = np.remainder(np.diff(yaws) + 180, 360) - 180
    np.testing.assert_allclose(np.abs(turned), [30.0, 90.0], atol=1e-6)  # the camera's turn, one sign
    assert np.sign(turned[0]) == np.sign(turned[1])
    cam = OrthographicCamera.turntable((0, 0.9, 0), 2.0, 30.0, 96)
    mask, _ = render_body(true.vertices, true.faces, cam)
    for start in (0.0, 60.0, 180.0, -90.0):  # a fit that has not moved faces its start yaw
        cfg = FitConfig(iterations=1, start_iterations=0, global_iterations=0, learning_rate=1e-9,
                        start_yaws_deg=(start,))
        fit = fit_body(mask, cam, cfg=cfg)
        assert abs(np.remainder(facing_yaw_deg(fit.posed, cam) - start + 180, 360) - 180) < 1e-3


def test_a_given_start_is_placed_as_it_is_and_kept_when_it_explains_the_mask_best(body):
    gt, camera, mask, normals, dc = _scene(body, 30.0)
    truth = gt.pose
    still = FitConfig(iterations=0, start_iterations=0, global_iterations=0, start_yaws_deg=())
    fit = fit_body(mask, camera, depth_center=dc, cfg=still, starts=[truth], phenotype=PHENOTYPE)
    assert fit.start == "given 0" and np.isnan(fit.start_yaw_deg)
    back = BodyFit.from_dict(json.loads(json.dumps(fit.to_dict(), allow_nan=False)))  # no NaN in the JSON
    assert back.start == "given 0" and np.isnan(back.start_yaw_deg)
    # the true pose placed on the mask's box at the depth centre is the true body (to a few mm)
    assert _errors(fit, gt, camera)["mpjpe"] < 1.0
    # beside the four yaws, the true start has the lowest loss: it is the one kept
    short = FitConfig(iterations=0, start_iterations=2, global_iterations=2)
    assert fit_body(mask, camera, depth_center=dc, cfg=short, starts=[truth], phenotype=PHENOTYPE).start == "given 0"
    with pytest.raises(InputError, match="no start"):
        fit_body(mask, camera, cfg=still)
    with pytest.raises(InputError, match=r"starts\[0\]: expected a recon.body.Pose with a root"):
        fit_body(mask, camera, starts=[Pose({"head": [0.1, 0.0, 0.0]})])


def test_the_pose_prior_is_zero_at_the_examples_mean_grows_away_from_it_and_round_trips():
    from recon.bodyfit import PosePrior

    rng = np.random.default_rng(3)
    poses = [random_pose(rng) for _ in range(12)]
    prior = PosePrior.from_poses(poses, floor_deg=10.0)
    assert prior.count == 12 and prior.energy(prior.mean) == pytest.approx(0.0, abs=1e-12)
    d = rng.normal(size=prior.mean.shape)
    e = [prior.energy(prior.mean + s * d) for s in (1.0, 2.0, 4.0)]
    np.testing.assert_allclose(e[1:], [4 * e[0], 16 * e[0]], rtol=1e-9)  # a quadratic form
    # an angle the examples never move is held by the floor alone: (20 deg / 10 deg)^2 / n
    same = [Pose({"root": [0.0, 0.0, 0.0]})] * 3
    flat = PosePrior.from_poses(same, floor_deg=10.0)
    off = flat.mean.copy()
    off[0, 0] += 20.0
    assert flat.energy(off) == pytest.approx(4.0 / off.size)
    back = PosePrior.from_dict(json.loads(json.dumps(prior.to_dict())))
    np.testing.assert_allclose(back.precision, prior.precision)
    with pytest.raises(InputError, match="at least 2"):
        PosePrior.from_poses(poses[:1])
    with pytest.raises(InputError, match="expected mean"):
        PosePrior(np.zeros((3, 3)), np.eye(9))


def test_the_prior_pulls_an_ambiguous_fit_toward_the_example_poses(body):
    """A front view hides how far a knee bends toward the camera: with a prior made of
    poses whose left knee is bent, the fit bends it more than without."""
    from recon.bodyfit import PosePrior

    gt = body.pose(PHENOTYPE, "rest", on_ground=False)
    center = 0.5 * (gt.vertices.min(0) + gt.vertices.max(0))
    camera = OrthographicCamera.turntable(center, 2.2, 0.0, 128)
    mask, _ = render_body(gt.vertices, gt.faces, camera)
    bent = [Pose({"lowerleg01.L": joint_rotation("lowerleg01.L", (a, 0.0, 0.0))}) for a in (55.0, 65.0, 75.0)]
    prior = PosePrior.from_poses(bent, floor_deg=5.0)
    knee = _limit_bones().index("lowerleg01.L")
    cfg = FitConfig(iterations=30, start_iterations=0, global_iterations=0, start_yaws_deg=(0.0,))
    plain = fit_body(mask, camera, cfg=cfg, phenotype=PHENOTYPE)
    held = fit_body(mask, camera, cfg=cfg, phenotype=PHENOTYPE, prior=prior)
    assert held.losses["prior"] >= 0 and "prior" not in plain.losses
    assert abs(held.angles()[knee, 0]) > abs(plain.angles()[knee, 0]) + 5.0

"""Tests of recon.body: the anny adapter (frames, units, presets, walk, random poses).

The model is built once per module; with anny's disk cache warm (~/.cache/anny or
$ANNY_CACHE_DIR) the file takes ~7 s, the very first build adds ~60-90 s."""

from __future__ import annotations

import math

import numpy as np
import pytest

from recon.body import (
    ADULT_AGE_RANGE,
    ANNY_BONE_NAMES,
    ANNY_TO_WORLD,
    JOINT_LIMITS,
    PHENOTYPE_NAMES,
    PRESET_NAMES,
    AnnyBody,
    BodyModel,
    Phenotype,
    Pose,
    PosedBody,
    age_to_years,
    has_self_intersection,
    joint_angles,
    joint_rotation,
    preset_pose,
    random_pose,
    self_intersections,
    walk_cycle,
    walk_pose,
    years_to_age,
)
from recon.errors import InputError


@pytest.fixture(scope="module")
def body() -> AnnyBody:
    b = AnnyBody()
    b.model  # build (or load from anny's cache) once for the module
    return b


@pytest.fixture(scope="module")
def rest(body) -> PosedBody:
    return body.pose(Phenotype(), "rest")


def _direction_angle_below_horizontal(a: np.ndarray, b: np.ndarray) -> float:
    d = b - a
    return math.degrees(math.atan2(-d[1], math.hypot(d[0], d[2])))


# ---- frames and units ---------------------------------------------------------------


def test_conversion_is_a_proper_rotation():
    assert np.allclose(ANNY_TO_WORLD @ ANNY_TO_WORLD.T, np.eye(3))
    assert np.linalg.det(ANNY_TO_WORLD) == pytest.approx(1.0)
    # anny's up (+Z) becomes +Y, anny's front (-Y) becomes +Z
    assert np.allclose(ANNY_TO_WORLD @ [0, 0, 1], [0, 1, 0])
    assert np.allclose(ANNY_TO_WORLD @ [0, -1, 0], [0, 0, 1])


def test_rig_matches_model(body):
    assert isinstance(body, BodyModel)
    assert tuple(body.model.bone_labels) == ANNY_BONE_NAMES
    parents = body.bone_parents
    assert parents[0] == -1 and all(0 <= p < i for i, p in enumerate(parents) if i > 0)


def test_y_up_metres_feet_on_ground(rest):
    v = rest.vertices
    extent = v.max(0) - v.min(0)
    assert 1.4 < extent[1] < 2.1  # a standing adult, metres, along +Y
    assert extent[1] > extent[0] and extent[1] > 3 * extent[2]
    assert abs(float(v[:, 1].min())) < 1e-6  # feet on the ground
    root = rest.joint("root")
    assert abs(root[0]) < 1e-6 and abs(root[2]) < 1e-6 and 0.8 < root[1] < 1.2
    assert rest.joint("head")[1] > rest.joint("neck01")[1] > rest.joint("spine03")[1] > root[1]
    feet = v[v[:, 1] < 0.03]
    assert len(feet) > 50


def test_faces_plus_z_left_on_plus_x(rest):
    v = rest.vertices
    head = rest.joint("head")
    for eye in ("eye.L", "eye.R"):
        assert rest.joint(eye)[2] > head[2] + 0.03  # the eyes are in front of the head joint
    top = v[v[:, 1] > head[1]]
    nose_z, back_z = float(top[:, 2].max()), float(top[:, 2].min())
    assert nose_z - head[2] > 0.05 and nose_z - head[2] > head[2] - back_z - 0.05
    for side in ("L", "R"):
        ankle = rest.joint(f"foot.{side}")
        foot = v[(v[:, 1] < 0.08) & (np.sign(v[:, 0]) == (1 if side == "L" else -1))]
        toes_ahead = float(foot[:, 2].max()) - ankle[2]
        heel_behind = ankle[2] - float(foot[:, 2].min())
        assert toes_ahead > 2 * heel_behind > 0
        assert rest.joint(f"toe3-1.{side}")[2] > ankle[2] + 0.08
    for bone in ("upperarm01", "upperleg01", "wrist"):
        assert rest.joint(f"{bone}.L")[0] > 0.05 and rest.joint(f"{bone}.R")[0] < -0.05


def test_mesh_arrays(body, rest):
    V, F, J = rest.vertices, rest.faces, rest.joints
    assert V.dtype == np.float32 and V.ndim == 2 and V.shape[1] == 3
    assert F.dtype == np.int64 and F.ndim == 2 and F.shape[1] == 3
    assert F.min() == 0 and F.max() == len(V) - 1
    assert J.dtype == np.float32 and J.shape == (len(ANNY_BONE_NAMES), 3)
    assert rest.joint_names == list(ANNY_BONE_NAMES) and len(rest.bone_parents) == len(J)
    W = rest.skinning_weights
    assert W.dtype == np.float32 and W.shape == (len(V), len(J))
    assert W.min() >= 0 and np.allclose(W.sum(axis=1), 1.0, atol=1e-5)
    mesh = rest.to_trimesh()
    assert len(mesh.vertices) == len(V) and len(mesh.faces) == len(F)  # process=False kept them
    assert mesh.is_watertight and mesh.volume > 0.03  # closed and outward-oriented


def test_lbs_transforms_reproduce_vertices(body):
    pose = walk_pose(1.0)
    rot = np.array([0.0, 0.7, 0.0])
    posed = body.pose(Phenotype(weight=0.7), pose, global_rotation=rot, translation=[0.3, 0.1, -2.0])
    rest_h = np.concatenate([posed.rest_vertices, np.ones((len(posed.rest_vertices), 1), np.float32)], 1)
    per_bone = np.einsum("jab,vb->vja", posed.bone_transforms.astype(np.float64), rest_h.astype(np.float64))
    skinned = np.einsum("vj,vja->va", posed.skinning_weights.astype(np.float64), per_bone)[:, :3]
    assert np.abs(skinned - posed.vertices).max() < 1e-4


def test_global_rotation_translation_and_origin(body, rest):
    rot = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # 90 deg about +Y
    t = np.array([1.0, 0.5, -3.0])
    moved = body.pose(Phenotype(), "rest", global_rotation=rot, translation=t)
    assert np.allclose(moved.vertices, rest.vertices @ rot.T + t, atol=1e-5)
    assert np.allclose(moved.joints, rest.joints @ rot.T + t, atol=1e-5)
    as_rotvec = body.pose(Phenotype(), "rest", global_rotation=[0.0, math.pi / 2, 0.0], translation=t)
    assert np.allclose(as_rotvec.vertices, moved.vertices, atol=1e-5)
    floating = body.pose(Phenotype(), "rest", on_ground=False)
    assert np.allclose(floating.joint("root"), 0.0, atol=1e-6)
    assert np.allclose(floating.vertices - np.array([0.0, floating.vertices[:, 1].min(), 0.0]), rest.vertices, atol=1e-5)


def test_neutral_directions_hold_across_phenotypes(body):
    from recon.body import _NEUTRAL_DIRECTIONS_L

    children = {"upperarm01": "lowerarm01", "lowerarm01": "wrist", "wrist": "finger3-1",
                "upperleg01": "lowerleg01", "lowerleg01": "foot"}
    for ph in (Phenotype(), Phenotype(gender=1.0, weight=0.9, height=0.1), Phenotype(gender=0.0, muscle=1.0, age=1.0)):
        posed = body.pose(ph, "rest")
        for base, child in children.items():
            for side, sx in (("L", 1.0), ("R", -1.0)):
                d = posed.joint(f"{child}.{side}") - posed.joint(f"{base}.{side}")
                ref = np.array(_NEUTRAL_DIRECTIONS_L[base]) * [sx, 1, 1]
                cos = float(np.dot(d, ref) / np.linalg.norm(d) / np.linalg.norm(ref))
                assert math.degrees(math.acos(min(1.0, cos))) < 4.0, (ph, base, side)


# ---- presets ------------------------------------------------------------------------


def test_presets(body, rest):
    posed = {name: body.pose(Phenotype(), preset_pose(name)) for name in PRESET_NAMES}
    assert np.allclose(posed["rest"].vertices, rest.vertices)
    height = rest.height
    for side in ("L", "R"):
        t = posed["t-pose"]
        shoulder, wrist = t.joint(f"upperarm01.{side}"), t.joint(f"wrist.{side}")
        assert abs(wrist[1] - shoulder[1]) < 0.05  # wrists at shoulder height
        assert abs(_direction_angle_below_horizontal(shoulder, wrist)) < 4.0
        a = posed["a-pose"]
        assert abs(_direction_angle_below_horizontal(a.joint(f"upperarm01.{side}"), a.joint(f"wrist.{side}")) - 45.0) < 4.0
        assert a.joint(f"wrist.{side}")[1] < t.joint(f"wrist.{side}")[1] - 0.2
        assert abs(a.joint(f"wrist.{side}")[2] - a.joint(f"upperarm01.{side}")[2]) < 0.05  # straight, coronal
    span_t = posed["t-pose"].joint("wrist.L")[0] - posed["t-pose"].joint("wrist.R")[0]
    span_a = posed["a-pose"].joint("wrist.L")[0] - posed["a-pose"].joint("wrist.R")[0]
    assert span_t > 0.75 * height and span_t > span_a > 0.5 * height
    for name in ("a-pose", "t-pose"):
        assert np.abs(posed[name].vertices - rest.vertices).max() > 0.1
    # the rest pose keeps anny's bent elbows: its wrists are well in front of the shoulders
    assert rest.joint("wrist.L")[2] - rest.joint("upperarm01.L")[2] > 0.1
    # the same names work directly, and the lower body does not move
    assert np.allclose(body.pose(None, "t-pose").vertices, posed["t-pose"].vertices)
    legs = rest.vertices[:, 1] < 0.5
    assert np.allclose(posed["t-pose"].vertices[legs], rest.vertices[legs], atol=1e-5)


# ---- walk cycle ---------------------------------------------------------------------


def test_walk_cycle_frames_differ_and_are_periodic(body):
    n = 12
    frames = walk_cycle(n)
    assert len(frames) == n
    posed = [body.pose(Phenotype(), f) for f in frames]
    for i in range(n):
        for j in range(i + 1, n):
            assert np.abs(posed[i].vertices - posed[j].vertices).max() > 0.01
    # periodic: phase 2 pi is phase 0, and the last frame leads smoothly back to the first
    assert walk_pose(2 * math.pi).allclose(walk_pose(0.0), atol=1e-9)
    step = [np.abs(posed[(i + 1) % n].joints - posed[i].joints).max() for i in range(n)]
    assert max(step) < 2.5 * np.median(step)
    # finer sampling of the same cycle: frame 2k of 2n frames is frame k of n
    assert walk_cycle(2 * n)[6].allclose(frames[3])
    # half a period later the walk is the mirror image (left <-> right, x -> -x)
    a, b = posed[0], posed[n // 2]
    mirror = [n.replace(".L", ".X").replace(".R", ".L").replace(".X", ".R") for n in a.joint_names]
    mirrored = np.array([b.joint(m) for m in mirror]) * [-1, 1, 1]
    assert np.abs(mirrored - a.joints).max() < 0.01
    # legs alternate: the left ankle is ahead at a quarter period, behind at three quarters
    q1, q3 = posed[n // 4], posed[3 * n // 4]
    assert q1.joint("foot.L")[2] > q1.joint("foot.R")[2] + 0.2
    assert q3.joint("foot.L")[2] < q3.joint("foot.R")[2] - 0.2
    assert not has_self_intersection(posed[0]) and not has_self_intersection(posed[n // 4])


# ---- joint angles and random poses --------------------------------------------------


def test_joint_rotation_round_trip():
    rng = np.random.default_rng(3)
    for base, limits in JOINT_LIMITS.items():
        for bone in (f"{base}.L", f"{base}.R") if base not in ("spine04", "spine03", "spine02", "spine01", "neck01", "head") else (base,):
            angles = np.array([rng.uniform(lo, hi) for lo, hi in limits])
            pose = Pose({bone: joint_rotation(bone, angles)})
            assert np.allclose(joint_angles(pose, bone), angles, atol=1e-6)
    # mirrored meaning: abducting both hips by the same angle moves the feet apart symmetrically
    left = joint_rotation("upperleg01.L", (0, 0, 30)) @ [0.0, -1.0, 0.0]
    right = joint_rotation("upperleg01.R", (0, 0, 30)) @ [0.0, -1.0, 0.0]
    assert left[0] > 0.4 and np.allclose(right, left * [-1, 1, 1])
    # flexion is forward: a flexed hip brings the knee forward, a flexed knee brings the foot back
    assert (joint_rotation("upperleg01.L", (-40, 0, 0)) @ [0.0, -1.0, 0.0])[2] > 0.5
    assert (joint_rotation("lowerleg01.L", (40, 0, 0)) @ [0.0, -1.0, 0.0])[2] < -0.5


def test_random_poses_deterministic_within_limits_no_intersection(body):
    ph = Phenotype()
    a = random_pose(np.random.default_rng(7), body, ph)
    b = random_pose(np.random.default_rng(7), body, ph)
    c = random_pose(np.random.default_rng(8), body, ph)
    assert a.allclose(b) and not a.allclose(c)
    assert random_pose(11, body, ph, check_self_intersection=False).allclose(
        random_pose(np.random.default_rng(11), body, ph, check_self_intersection=False)
    )
    rng = np.random.default_rng(2024)
    for pose in [a, c] + [random_pose(rng, body, ph) for _ in range(3)]:
        for bone in pose.bones:
            base = bone.split(".")[0]
            assert base in JOINT_LIMITS
            for value, (lo, hi) in zip(joint_angles(pose, bone), JOINT_LIMITS[base]):
                assert lo - 1e-6 <= value <= hi + 1e-6, (bone, value, lo, hi)
        posed = body.pose(ph, pose)
        assert not has_self_intersection(posed)
        assert abs(float(posed.vertices[:, 1].min())) < 1e-6
    small = random_pose(np.random.default_rng(5), body, ph, scale=0.25)
    for bone in small.bones:
        for value, (lo, hi) in zip(joint_angles(small, bone), JOINT_LIMITS[bone.split(".")[0]]):
            assert 0.25 * lo - 1e-6 <= value <= 0.25 * hi + 1e-6


def test_self_intersection_check_flags_gross_intersections(body, rest):
    assert self_intersections(rest) == {}
    assert not has_self_intersection(body.pose(None, "t-pose"))
    arm_in_torso = {"upperarm01.L": joint_rotation("upperarm01.L", (-10, 0, -85))}
    hits = self_intersections(body.pose(None, arm_in_torso))
    assert hits.get(("arm.L", "torso"), 0) > 20
    crossed = {f"upperleg01.{s}": joint_rotation(f"upperleg01.{s}", (0, 0, -25)) for s in "LR"}
    assert has_self_intersection(body.pose(None, crossed))
    hand_in_head = {
        "upperarm01.R": joint_rotation("upperarm01.R", (-80, 0, 60)),
        "lowerarm01.R": joint_rotation("lowerarm01.R", (-100, 0, 0)),
    }
    assert has_self_intersection(body.pose(None, hand_in_head))


# ---- phenotype ----------------------------------------------------------------------


def test_height_parameter_is_monotonic(body):
    heights = [body.pose(Phenotype(height=h), "rest").height for h in (0.0, 0.25, 0.5, 0.75, 1.0)]
    assert all(b > a + 0.05 for a, b in zip(heights, heights[1:]))
    assert 1.2 < heights[0] and heights[-1] < 2.6


def test_age_mapping_and_adult_range():
    assert age_to_years(ADULT_AGE_RANGE[0]) == pytest.approx(18.0)
    assert age_to_years(1.0) == pytest.approx(110.0)
    for years in (18.0, 30.0, 64.0, 80.0):
        assert age_to_years(years_to_age(years)) == pytest.approx(years)
    assert 25 < Phenotype().years < 35


def test_phenotype_random_is_deterministic_adult():
    a = Phenotype.random(np.random.default_rng(1))
    assert a == Phenotype.random(np.random.default_rng(1))
    assert a != Phenotype.random(np.random.default_rng(2))
    rng = np.random.default_rng(0)
    for _ in range(50):
        p = Phenotype.random(rng)
        assert 18.0 - 1e-6 <= p.years <= 80.0 + 1e-6
        assert all(0.0 <= v <= 1.0 for v in p.to_dict().values())
    assert Phenotype.from_dict(a.to_dict()) == a
    assert list(a.to_dict()) == list(PHENOTYPE_NAMES)


def test_random_phenotypes_pose(body):
    rng = np.random.default_rng(4)
    for _ in range(3):
        posed = body.pose(Phenotype.random(rng), "a-pose")
        assert 1.4 < posed.height < 2.2


# ---- bad input ----------------------------------------------------------------------


def test_phenotype_out_of_range():
    with pytest.raises(InputError, match=r"'weight' must be in \[0\.0, 1\.0\].*got 1\.5"):
        Phenotype(weight=1.5)
    with pytest.raises(InputError, match=r"'age' must be in \[0\.77, 1\.0\].*18 years.*got 0\.3"):
        Phenotype(age=0.3)
    assert Phenotype(age=0.3, adult_only=False).years < 18
    with pytest.raises(InputError, match=r"'age' must be in \[0\.0, 1\.0\].*got -0\.1"):
        Phenotype(age=-0.1, adult_only=False)
    with pytest.raises(InputError, match=r"'height'.*got nan"):
        Phenotype(height=float("nan"))
    with pytest.raises(InputError, match=r"'muscle' must be a real number"):
        Phenotype(muscle="strong")
    with pytest.raises(InputError, match=r"unknown parameter\(s\) \['size'\].*gender"):
        Phenotype.from_dict({"size": 0.3})
    with pytest.raises(InputError, match="rng must be a numpy.random.Generator"):
        Phenotype.random("seed")


def test_unknown_preset_and_bone(body):
    with pytest.raises(InputError, match=r"unknown pose preset 'x-pose'; valid presets: rest, a-pose, t-pose"):
        preset_pose("x-pose")
    with pytest.raises(InputError, match="unknown pose preset 'y-pose'"):
        body.pose(None, "y-pose")
    with pytest.raises(InputError, match=r"unknown bone name\(s\) \['elbow.L'\].*valid bone names.*upperarm01\.L"):
        body.pose(None, {"elbow.L": [0.0, 0.0, 0.1]})
    with pytest.raises(InputError, match=r"bone 'wrist.L'.*shape \(4,\)"):
        Pose({"wrist.L": [0.0, 0.0, 0.0, 1.0]})
    with pytest.raises(InputError, match="determinant"):
        Pose({"wrist.L": np.diag([1.0, 1.0, -1.0])})
    with pytest.raises(InputError, match="translation"):
        body.pose(None, "rest", translation=[0.0, 1.0])
    with pytest.raises(InputError, match="global_rotation"):
        body.pose(None, "rest", global_rotation=np.ones((3, 3)))
    with pytest.raises(InputError, match="topology"):
        AnnyBody(topology="smpl")
    with pytest.raises(InputError, match="n_frames"):
        walk_cycle(0)
    with pytest.raises(InputError, match="scale"):
        random_pose(0, body, scale=2.0)

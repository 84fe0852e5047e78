"""Body-model adapter: parametric human bodies (anny) in the toolkit's world frame.

This module is the one place that knows the anny body model (the open, MakeHuman-based
parametric human of NAVER LABS, ``pip install anny``). Everything it hands out is in the
toolkit's conventions:

Frames and units
----------------
* **World frame**: right-handed, metres, **+Y up**, the subject faces **+Z** in its rest pose,
  so the subject's *left* side (anny's ``.L`` bones) is on **+X**.
* **anny's frame**: right-handed, **metres** (anny loads the MakeHuman targets, which are
  in decimetres, and scales them by 0.1 itself), **+Z up**, the subject faces **-Y**, left
  on +X. anny gets there from MakeHuman's native frame (Y up, facing +Z, decimetres) with
  ``0.1 * Rx(+90 deg)``.
* **The conversion** is done once, here, by the fixed rotation :data:`ANNY_TO_WORLD`
  (``Rx(-90 deg)``, no scale)::

      x_world = x_anny,   y_world = z_anny,   z_world = -y_anny

  It was checked on the mesh: the eyes, nose and toes have a larger z than the back of
  the head and the heels, and the ``.L`` joints have x > 0 (tests check it again).
* **Origin** (``on_ground=True``, the default): the body's lowest vertex is at ``y = 0``
  and the root (pelvis) joint lies on the Y axis (``x = z = 0``) -- a "treadmill" origin
  on the ground below the pelvis, per posed body (a walking body stays in place). With
  ``on_ground=False`` the root joint is at the origin. ``global_rotation`` (about the
  origin) and then ``translation`` are applied after that.

Phenotypes
----------
:class:`Phenotype` holds anny's phenotype parameters, each in anny's normalised range
[0, 1]: ``gender`` (0 male, 1 female), ``age``, ``muscle``, ``weight``, ``height``,
``proportions``, ``cupsize``, ``firmness`` and the three ancestry weights ``african``,
``asian``, ``caucasian`` (anny normalises them to sum 1; 0.5 each is anny's default mix).
anny's blend-shape anchors for age are newborn -1/3, baby 0, child 1/3, young 2/3,
old 1. In years, anny's own calibration (``anny/data/shape_calibration``, fitted to the
WHO height-for-age data) maps age piecewise-linearly
``[0, .05, .215, .415, .67, .77, .83, 1] -> [0, 1, 4, 11, 16, 18, 64, 110]`` years
(:func:`age_to_years`). **Adult** means 18 years or older there, i.e. ``age >= 0.77``;
phenotypes are restricted to adults by default (``adult_only=False`` lifts that). With
``age = 0.785`` (30 years) the default body is 1.83 m tall; ``height`` 0 -> 1 spans about
1.36 -> 2.45 m for a man, 1.22 -> 2.31 m for a woman.

Poses
-----
A :class:`Pose` maps bone names (anny's rig, :data:`ANNY_BONE_NAMES`) to **axis-angle
rotation vectors** (radians; 3x3 matrices are accepted and converted). Each rotation is
expressed in **world-aligned axes of the rest pose** and composes down the kinematic
chain like SMPL's: a bone's world rotation is ``G_bone = G_parent @ R_bone`` and its
children are carried along; the rotation pivots about the bone's head (its joint).
(This is anny's ``local-ref`` parameterisation, conjugated into the world frame.)
Unlisted bones keep their neutral orientation. The ``root`` rotation turns the whole body
about the root joint. The neutral pose (all identities, preset ``"rest"``) is anny's
neutral: arms about 49 deg below horizontal with the elbows bent ~45 deg forward (its
bones take anny's phenotype-independent reference orientations, so it differs from
anny's unposed rest mesh, ``PosedBody.rest_vertices``, by about a centimetre).

* :func:`preset_pose`: ``"rest"``, ``"a-pose"`` (straight arms 45 deg below horizontal),
  ``"t-pose"`` (straight arms horizontal).
* :func:`walk_cycle` / :func:`walk_pose`: a **procedural** periodic walk (hip, knee,
  ankle, shoulder, elbow, spine and pelvis swings). anny ships one MakeHuman/MPFB walk cycle
  (``data/mpfb2/walkcycles/crappy_experimental_female.json``) but its limbs are driven
  by IK control bones (``left_foot_ik``, ``left_hand_ik``, ...) that are not part of
  anny's FK rig, and anny has no IK solver, so it is not used.
* :func:`random_pose`: uniform joint angles within :data:`JOINT_LIMITS` (anatomical
  angles in per-joint frames, see :func:`joint_rotation`), rejected and resampled while
  :func:`has_self_intersection` flags the posed mesh.

Body models
-----------
:class:`BodyModel` is the interface (so SMPL via ``smplx`` can be added later);
:class:`AnnyBody` implements it and :meth:`AnnyBody.pose` returns a :class:`PosedBody`.

Caching
-------
Building anny's model the first time takes about 60-90 s on a 2-core CPU (it parses
~1000 MakeHuman targets). **anny caches the built model data itself** as safetensors
files (plain tensors, no pickles) under ``$ANNY_CACHE_DIR`` (default ``~/.cache/anny``,
~0.85 GB for the configuration used here); a warm build then takes ~0.01 s (plus ~3 s
to import torch and anny) and posing ~15-20 ms. This module
relies on that cache and adds no disk cache of its own (``RECON_CACHE_DIR`` is not
used). In-process, one built model is kept per build option set (the topology) in a
module-level cache, shared by every :class:`AnnyBody`.
"""

from __future__ import annotations

import abc
import dataclasses
import logging
import math
import threading
import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from recon.checks import is_number
from recon.errors import InputError, ReconError, require
from recon.meshquery import MeshQuery

logger = logging.getLogger(__name__)

__all__ = [
    "ANNY_TO_WORLD",
    "ANNY_BONE_NAMES",
    "PHENOTYPE_NAMES",
    "PHENOTYPE_RANGE",
    "ADULT_AGE_RANGE",
    "ADULT_MIN_YEARS",
    "age_to_years",
    "years_to_age",
    "Phenotype",
    "Pose",
    "PRESET_NAMES",
    "preset_pose",
    "walk_pose",
    "walk_cycle",
    "JOINT_LIMITS",
    "joint_rotation",
    "joint_angles",
    "random_pose",
    "self_intersections",
    "has_self_intersection",
    "PosedBody",
    "BodyModel",
    "AnnyBody",
]

# --------------------------------------------------------------------------------------
# Frames
# --------------------------------------------------------------------------------------

#: Rotation taking anny's frame (Z up, facing -Y, metres) to the world frame (Y up,
#: facing +Z, metres): ``x_world = ANNY_TO_WORLD @ x_anny`` (Rx(-90 deg), det +1).
ANNY_TO_WORLD = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
ANNY_TO_WORLD.setflags(write=False)

_MIRROR_X = np.diag([-1.0, 1.0, 1.0])  # the left/right mirror of the body (x -> -x)

# --------------------------------------------------------------------------------------
# Phenotype
# --------------------------------------------------------------------------------------

#: anny's phenotype parameters, in the order anny lists them (``phenotypes="all"``).
PHENOTYPE_NAMES: tuple[str, ...] = (
    "gender",
    "age",
    "muscle",
    "weight",
    "height",
    "proportions",
    "cupsize",
    "firmness",
    "african",
    "asian",
    "caucasian",
)
#: The allowed range of every phenotype parameter (anny's normalised range).
PHENOTYPE_RANGE: tuple[float, float] = (0.0, 1.0)

# anny's calibrated age mapping (anny/data/shape_calibration/{boys,girls}.pth,
# 'morphological_age_mapping'; identical for both).
_AGE_ANCHORS = np.array([0.0, 0.05, 0.215, 0.415, 0.67, 0.77, 0.83, 1.0])
_YEARS_ANCHORS = np.array([0.0, 1.0, 4.0, 11.0, 16.0, 18.0, 64.0, 110.0])
#: Adults are 18 years or older by anny's calibration.
ADULT_MIN_YEARS = 18.0
#: The range of ``age`` allowed for adults: 18 years (0.77) and older.
ADULT_AGE_RANGE: tuple[float, float] = (0.77, 1.0)
_DEFAULT_AGE = 0.785  # 30 years (0.77 + 12/46 * 0.06 = 0.7857)

# anny's calibrated adult height distributions (Beta(alpha, beta) of the 'height'
# parameter at its last age anchor, 0.67, which holds for all adults), same files.
_ADULT_HEIGHT_BETA = {"male": (16.4956, 25.6562), "female": (13.6839, 25.7476)}


def age_to_years(age: float) -> float:
    """anny's ``age`` parameter -> age in years by anny's calibration (piecewise linear,
    extrapolated like anny does outside [0, 1])."""
    return float(_interp_extrapolate(float(age), _AGE_ANCHORS, _YEARS_ANCHORS))


def years_to_age(years: float) -> float:
    """Age in years -> anny's ``age`` parameter (inverse of :func:`age_to_years`)."""
    return float(_interp_extrapolate(float(years), _YEARS_ANCHORS, _AGE_ANCHORS))


def _interp_extrapolate(x: float, xp: np.ndarray, fp: np.ndarray) -> float:
    if x < xp[0]:
        return fp[0] + (x - xp[0]) * (fp[1] - fp[0]) / (xp[1] - xp[0])
    if x > xp[-1]:
        return fp[-1] + (x - xp[-1]) * (fp[-1] - fp[-2]) / (xp[-1] - xp[-2])
    return float(np.interp(x, xp, fp))


def _is_positive_int(value: Any) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool) and value >= 1


def _as_generator(rng: Any, what: str) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool):
        return np.random.default_rng(int(rng))
    raise InputError(
        f"{what}: rng must be a numpy.random.Generator (np.random.default_rng(seed)) or an "
        f"int seed, got {type(rng).__name__}"
    )


@dataclasses.dataclass(frozen=True)
class Phenotype:
    """anny's phenotype (body shape) parameters, each in anny's normalised range [0, 1].

    ``gender``: 0 male .. 1 female. ``age``: see the module docstring / :func:`age_to_years`
    (0.77 = 18 years, 0.785 = 30 years, 0.83 = 64 years). ``muscle``, ``weight``,
    ``height``, ``proportions`` (ideal 0 .. uncommon 1), ``cupsize``, ``firmness`` (breast
    shape, female bodies): 0 min .. 0.5 average .. 1 max. ``african``, ``asian``,
    ``caucasian``: ancestry weights, normalised to sum 1 by anny (all 0.5: an even mix).
    Defaults are anny's (0.5), except ``age`` (30 years).

    Validated on construction: a value that is not a finite real number or lies outside
    [0, 1] raises :class:`~recon.errors.InputError` naming the parameter, the range and
    the value. With ``adult_only=True`` (the default) ``age`` must lie in
    :data:`ADULT_AGE_RANGE` (18 years and older).
    """

    gender: float = 0.5
    age: float = _DEFAULT_AGE
    muscle: float = 0.5
    weight: float = 0.5
    height: float = 0.5
    proportions: float = 0.5
    cupsize: float = 0.5
    firmness: float = 0.5
    african: float = 0.5
    asian: float = 0.5
    caucasian: float = 0.5
    adult_only: bool = dataclasses.field(default=True, kw_only=True, compare=False)

    def __post_init__(self) -> None:
        for name in PHENOTYPE_NAMES:
            value = getattr(self, name)
            if not is_number(value):
                raise InputError(
                    f"phenotype parameter '{name}' must be a real number in "
                    f"[{PHENOTYPE_RANGE[0]}, {PHENOTYPE_RANGE[1]}], got {value!r} "
                    f"({type(value).__name__})"
                )
            value = float(value)
            lo, hi = PHENOTYPE_RANGE
            if name == "age" and self.adult_only:
                lo, hi = ADULT_AGE_RANGE
            if not (math.isfinite(value) and lo <= value <= hi):
                extra = ""
                if name == "age" and self.adult_only:
                    extra = (
                        f" (adults: {ADULT_MIN_YEARS:g} years or older by anny's age "
                        f"calibration; {value!r} is {age_to_years(value):.1f} years"
                        if math.isfinite(value)
                        else " (adults: 18 years or older by anny's age calibration"
                    ) + "; pass adult_only=False to allow [0.0, 1.0])"
                raise InputError(
                    f"phenotype parameter '{name}' must be in [{lo}, {hi}]{extra}, got {value!r}"
                )
            object.__setattr__(self, name, value)

    @property
    def years(self) -> float:
        """The age in years by anny's calibration (:func:`age_to_years`)."""
        return age_to_years(self.age)

    def to_dict(self) -> dict[str, float]:
        """The parameters as a plain (JSON-able) dict, in :data:`PHENOTYPE_NAMES` order."""
        return {name: float(getattr(self, name)) for name in PHENOTYPE_NAMES}

    @classmethod
    def from_dict(cls, values: Mapping[str, float], *, adult_only: bool = True) -> "Phenotype":
        """Build from a mapping of parameter names (missing ones take the defaults);
        unknown names raise :class:`~recon.errors.InputError` listing the valid ones."""
        if not isinstance(values, Mapping):
            raise InputError(
                f"phenotype: expected a mapping of parameters, got {type(values).__name__}"
            )
        unknown = sorted(set(values) - set(PHENOTYPE_NAMES))
        if unknown:
            raise InputError(
                f"phenotype: unknown parameter(s) {unknown}; "
                f"valid names: {', '.join(PHENOTYPE_NAMES)}"
            )
        return cls(**dict(values), adult_only=adult_only)

    @classmethod
    def random(
        cls,
        rng: np.random.Generator | int,
        *,
        min_years: float = ADULT_MIN_YEARS,
        max_years: float = 80.0,
    ) -> "Phenotype":
        """A random adult phenotype, deterministic given ``rng`` (a numpy Generator or seed).

        gender ~ U(0, 1) (as anny's ``SimpleShapeDistribution``); age: years ~
        U(min_years, max_years) mapped by :func:`years_to_age`; height ~ anny's calibrated
        adult Beta for the sex (``gender <= 0.5``: male, as anny does), giving realistic
        statures (~1.78 m men, ~1.60 m women on average); muscle, weight ~ Beta(2, 2)
        (moderate bodies, extremes rare -- anny's calibrated adult muscle/weight Betas are
        strongly U-shaped, i.e. mostly extreme bodies); proportions, cupsize, firmness and
        the three ancestry weights ~ U(0, 1).
        """
        rng = _as_generator(rng, "Phenotype.random")
        for label, value in (("min_years", min_years), ("max_years", max_years)):
            if not (is_number(value) and math.isfinite(value)):
                raise InputError(
                    f"Phenotype.random: {label} must be a finite number, got {value!r}"
                )
        if not (ADULT_MIN_YEARS <= min_years <= max_years <= _YEARS_ANCHORS[-1]):
            raise InputError(
                f"Phenotype.random: need {ADULT_MIN_YEARS:g} <= min_years <= max_years <= "
                f"{_YEARS_ANCHORS[-1]:g} (adults), got min_years={min_years!r}, "
                f"max_years={max_years!r}"
            )
        gender = float(rng.uniform(0.0, 1.0))
        age = years_to_age(float(rng.uniform(min_years, max_years)))
        a, b = _ADULT_HEIGHT_BETA["male" if gender <= 0.5 else "female"]
        height = float(rng.beta(a, b))
        muscle = float(rng.beta(2.0, 2.0))
        weight = float(rng.beta(2.0, 2.0))
        uniform = [float(x) for x in rng.uniform(0.0, 1.0, 6)]
        proportions, cupsize, firmness, african, asian, caucasian = uniform
        return cls(
            gender=gender,
            age=min(max(age, ADULT_AGE_RANGE[0]), ADULT_AGE_RANGE[1]),
            muscle=muscle,
            weight=weight,
            height=height,
            proportions=proportions,
            cupsize=cupsize,
            firmness=firmness,
            african=african,
            asian=asian,
            caucasian=caucasian,
        )


# --------------------------------------------------------------------------------------
# Rig and rotations
# --------------------------------------------------------------------------------------

#: The bones of anny's default rig (``rig="anny"``: MakeHuman's default skeleton without
#: tongue, breast and facial-expression bones), in anny's order; a test checks it against
#: the built model.
ANNY_BONE_NAMES: tuple[str, ...] = tuple(
    ["root"]
    + [
        f"{b}.{s}"
        for s in ("L", "R")
        for b in [
            "pelvis", "upperleg01", "upperleg02", "lowerleg01", "lowerleg02", "foot",
            "toe1-1", "toe1-2", "toe2-1", "toe2-2", "toe2-3", "toe3-1", "toe3-2", "toe3-3",
            "toe4-1", "toe4-2", "toe4-3", "toe5-1", "toe5-2", "toe5-3",
        ]
    ]
    + ["spine05", "spine04", "spine03", "spine02", "spine01"]
    + [
        f"{b}.{s}"
        for s in ("L", "R")
        for b in [
            "clavicle", "shoulder01", "upperarm01", "upperarm02", "lowerarm01", "lowerarm02",
            "wrist", "finger1-1", "finger1-2", "finger1-3", "metacarpal1", "finger2-1",
            "finger2-2", "finger2-3", "metacarpal2", "finger3-1", "finger3-2", "finger3-3",
            "metacarpal3", "finger4-1", "finger4-2", "finger4-3", "metacarpal4", "finger5-1",
            "finger5-2", "finger5-3",
        ]
    ]
    + ["neck01", "neck02", "neck03", "head", "eye.L", "eye.R"]
)


def _rotation_cls():
    from scipy.spatial.transform import Rotation

    return Rotation


def _rotvec_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    return _rotation_cls().from_rotvec(np.array(rotvec, dtype=np.float64)).as_matrix()


def _matrix_to_rotvec(matrix: np.ndarray) -> np.ndarray:
    return _rotation_cls().from_matrix(np.array(matrix, dtype=np.float64)).as_rotvec()


def _as_rotation_matrix(value: Any, what: str) -> np.ndarray:
    """A (3,) axis-angle vector (radians) or a (3, 3) rotation matrix -> (3, 3) matrix."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(
            f"{what}: expected an axis-angle vector (3,) or a rotation matrix (3, 3), got {value!r}"
        ) from exc
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{what}: rotation has non-finite values: {arr.tolist()}")
    if arr.shape == (3,):
        return _rotvec_to_matrix(arr)
    if arr.shape == (3, 3):
        err = float(np.abs(arr @ arr.T - np.eye(3)).max())
        det = float(np.linalg.det(arr))
        if err > 1e-4 or det < 0:
            raise InputError(
                f"{what}: a 3x3 rotation must be orthonormal with determinant +1, got "
                f"|R R^T - I|max = {err:.2e}, det = {det:.4f}"
            )
        return arr
    raise InputError(
        f"{what}: expected an axis-angle vector of shape (3,) or a rotation matrix of shape "
        f"(3, 3), got shape {arr.shape}"
    )


def _align(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation (3, 3) taking direction ``a`` onto direction ``b``."""
    a = np.asarray(a, float) / np.linalg.norm(a)
    b = np.asarray(b, float) / np.linalg.norm(b)
    axis = np.cross(a, b)
    s = np.linalg.norm(axis)
    if s < 1e-12:
        if np.dot(a, b) > 0:
            return np.eye(3)
        # opposite directions: not reachable for the directions used here
        raise ValueError("opposite directions have no unique smallest rotation")
    return _rotvec_to_matrix(axis / s * math.atan2(s, float(np.dot(a, b))))


def _rx(deg: float) -> np.ndarray:
    return _rotvec_to_matrix([math.radians(deg), 0.0, 0.0])


def _rz(deg: float) -> np.ndarray:
    return _rotvec_to_matrix([0.0, 0.0, math.radians(deg)])


# --------------------------------------------------------------------------------------
# Pose
# --------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, eq=False)
class Pose:
    """Per-bone rotations of the rig.

    ``rotations`` maps a bone name to its rotation: an axis-angle vector (3,) in radians,
    or a (3, 3) rotation matrix (converted). Stored as read-only (3,) float64 axis-angle
    vectors. Axes are the world frame's (Y up, facing +Z) in the rest pose; rotations
    compose down the chain (``G_bone = G_parent @ R_bone``) and pivot about each bone's
    joint. Bone names are checked by the body model (:meth:`AnnyBody.pose`) against its
    rig (:data:`ANNY_BONE_NAMES` for anny).
    """

    rotations: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    name: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.rotations, Mapping):
            raise InputError(
                "pose: rotations must be a mapping bone name -> rotation, got "
                f"{type(self.rotations).__name__}"
            )
        clean: dict[str, np.ndarray] = {}
        for bone, value in self.rotations.items():
            if not isinstance(bone, str):
                raise InputError(f"pose: bone names must be strings, got {bone!r}")
            what = f"pose: bone '{bone}'"
            try:
                arr = np.array(value, dtype=np.float64)
            except (TypeError, ValueError) as exc:
                raise InputError(
                    f"{what}: expected an axis-angle vector (3,) or a rotation matrix (3, 3), "
                    f"got {value!r}"
                ) from exc
            if arr.shape == (3,) and np.all(np.isfinite(arr)):
                rotvec = arr
            else:
                rotvec = _matrix_to_rotvec(_as_rotation_matrix(arr, what))
            rotvec.setflags(write=False)
            clean[bone] = rotvec
        object.__setattr__(self, "rotations", clean)

    @property
    def bones(self) -> tuple[str, ...]:
        """The bones this pose rotates."""
        return tuple(self.rotations)

    def matrix(self, bone: str) -> np.ndarray:
        """The (3, 3) rotation of ``bone`` (identity for a bone the pose does not list)."""
        rotvec = self.rotations.get(bone)
        return np.eye(3) if rotvec is None else _rotvec_to_matrix(rotvec)

    def as_matrices(self) -> dict[str, np.ndarray]:
        """Bone -> (3, 3) rotation matrix."""
        return {bone: _rotvec_to_matrix(v) for bone, v in self.rotations.items()}

    def to_dict(self) -> dict[str, list[float]]:
        """Bone -> axis-angle ``[x, y, z]`` (radians), JSON-able."""
        return {bone: [float(x) for x in v] for bone, v in self.rotations.items()}

    @classmethod
    def from_dict(cls, rotations: Mapping[str, Any], name: str = "") -> "Pose":
        """Inverse of :meth:`to_dict` (accepts (3,) axis-angle or (3, 3) matrices)."""
        return cls(rotations, name=name)

    def updated(self, rotations: Mapping[str, Any], name: str | None = None) -> "Pose":
        """A copy with ``rotations`` replacing (or adding) the given bones' rotations."""
        merged: dict[str, Any] = dict(self.rotations)
        merged.update(Pose(rotations).rotations)
        return Pose(merged, name=self.name if name is None else name)

    def allclose(self, other: "Pose", atol: float = 1e-9) -> bool:
        """Whether both poses give the same rotation to every bone (identity if unlisted)."""
        bones = set(self.rotations) | set(other.rotations)
        return all(np.allclose(self.matrix(b), other.matrix(b), atol=atol) for b in bones)


def _check_bone_names(pose: Pose, valid: Sequence[str], what: str = "pose") -> None:
    valid_set = set(valid)
    unknown = [b for b in pose.rotations if b not in valid_set]
    if unknown:
        raise InputError(
            f"{what}: unknown bone name(s) {unknown}; valid bone names ({len(valid)}): "
            f"{', '.join(valid)}"
        )


# Neutral-pose bone directions in world axes (left side; the right side is the mirror
# image, x -> -x), measured on anny's neutral pose (identity rotations) for the default
# adult; they vary by < 2 deg with the phenotype (a test checks them on the model).
_NEUTRAL_DIRECTIONS_L = {
    "upperarm01": (0.6573, -0.7531, 0.0263),  # shoulder -> elbow: 48.9 deg below horizontal
    "lowerarm01": (0.5091, -0.5225, 0.6840),  # elbow -> wrist: bent ~45 deg forward
    "wrist": (0.4189, -0.5071, 0.7532),  # wrist -> middle-finger base
    "upperleg01": (0.0821, -0.9941, 0.0713),  # hip -> knee
    "lowerleg01": (0.0999, -0.9925, -0.0710),  # knee -> ankle
}


def _limb_frame(direction: Sequence[float]) -> np.ndarray:
    """Joint frame (columns x, y, z in world axes) of a limb joint whose bone points along
    ``direction``: y = -direction (back up the limb, like the world's +Y for a hanging
    leg), z = the world's forward (+Z) made orthogonal to y, x = y x z."""
    y = -np.asarray(direction, float)
    y /= np.linalg.norm(y)
    z = np.array([0.0, 0.0, 1.0]) - y[2] * y
    z /= np.linalg.norm(z)
    return np.column_stack([np.cross(y, z), y, z])


_JOINT_FRAMES_L = {base: _limb_frame(d) for base, d in _NEUTRAL_DIRECTIONS_L.items()}

#: Per-joint limits of :func:`random_pose`, in degrees: ``(x, y, z)`` ranges of the
#: anatomical angles of :func:`joint_rotation` (Euler angles in the joint's frame), the
#: same for the left and the right side (mirrored). Signs:
#:
#: * trunk (``spine04``..``spine01``, each segment), ``neck01``, ``head`` and ``foot``
#:   (ankle) use the world axes: x > 0 bends forward (ankle: toes down), y > 0 turns
#:   toward the subject's left, z > 0 bends toward the subject's right;
#: * shoulders (``upperarm01``), elbows (``lowerarm01``), ``wrist``, hips
#:   (``upperleg01``) and knees (``lowerleg01``) use a limb frame (y along the bone,
#:   z forward): x < 0 swings the limb forward (shoulder/hip flexion, elbow flexion),
#:   x > 0 backward (knee flexion), z > 0 abducts (away from the midline), y twists
#:   (y > 0: outward).
#:
#: Angles are relative to anny's neutral pose (e.g. the neutral elbow is already bent
#: ~45 deg, so x in [-100, 30] spans nearly straight to fully bent).
JOINT_LIMITS: dict[str, tuple[tuple[float, float], tuple[float, float], tuple[float, float]]] = {
    "spine04": ((-6.0, 10.0), (-8.0, 8.0), (-5.0, 5.0)),
    "spine03": ((-6.0, 10.0), (-8.0, 8.0), (-5.0, 5.0)),
    "spine02": ((-6.0, 10.0), (-8.0, 8.0), (-5.0, 5.0)),
    "spine01": ((-6.0, 10.0), (-8.0, 8.0), (-5.0, 5.0)),
    "neck01": ((-20.0, 25.0), (-30.0, 30.0), (-15.0, 15.0)),
    "head": ((-15.0, 15.0), (-20.0, 20.0), (-10.0, 10.0)),
    "upperarm01": ((-80.0, 40.0), (-40.0, 40.0), (-30.0, 70.0)),
    "lowerarm01": ((-100.0, 30.0), (-30.0, 30.0), (-5.0, 5.0)),
    "wrist": ((-40.0, 40.0), (-10.0, 10.0), (-20.0, 20.0)),
    "upperleg01": ((-80.0, 20.0), (-30.0, 30.0), (-15.0, 40.0)),
    "lowerleg01": ((0.0, 100.0), (-5.0, 5.0), (-3.0, 3.0)),
    "foot": ((-20.0, 30.0), (-15.0, 15.0), (-15.0, 15.0)),
}
_SIDED_JOINTS = {"upperarm01", "lowerarm01", "wrist", "upperleg01", "lowerleg01", "foot"}


def _joint_base(bone: str) -> tuple[str, str]:
    base, _, side = bone.partition(".")
    return base, side


def _limit_bones() -> list[str]:
    bones = []
    for base in JOINT_LIMITS:
        bones += [f"{base}.L", f"{base}.R"] if base in _SIDED_JOINTS else [base]
    return bones


def joint_rotation(bone: str, angles_deg: Sequence[float]) -> np.ndarray:
    """The world-aligned rotation (3, 3) of ``bone`` for anatomical angles
    ``(x, y, z)`` in degrees.

    ``R = F @ Rx(x) @ Rz(z) @ Ry(y) @ F.T`` (scipy's intrinsic ``"XZY"`` Euler angles in the
    joint frame ``F``: the world frame for trunk/neck/head/ankle joints, the limb frame of
    :data:`JOINT_LIMITS` otherwise). For ``.R`` bones the left-side rotation is mirrored
    (``M R M`` with ``M = diag(-1, 1, 1)``), so that angles mean the same anatomically on
    both sides. Works for any bone (unlisted ones use the world frame).
    """
    angles = np.asarray(angles_deg, dtype=np.float64)
    if angles.shape != (3,) or not np.all(np.isfinite(angles)):
        raise InputError(
            f"joint_rotation: angles must be 3 finite numbers (degrees), got {angles_deg!r}"
        )
    base, side = _joint_base(bone)
    frame = _JOINT_FRAMES_L.get(base, np.eye(3))
    x, y, z = angles
    local = _rotation_cls().from_euler("XZY", [x, z, y], degrees=True).as_matrix()
    rot = frame @ local @ frame.T
    if side == "R":
        rot = _MIRROR_X @ rot @ _MIRROR_X
    return rot


def joint_angles(pose: Pose, bone: str) -> np.ndarray:
    """The anatomical angles ``(x, y, z)`` in degrees of ``bone`` in ``pose``: the inverse
    of :func:`joint_rotation` (unique while |z| < 90 deg)."""
    rot = pose.matrix(bone)
    base, side = _joint_base(bone)
    if side == "R":
        rot = _MIRROR_X @ rot @ _MIRROR_X
    frame = _JOINT_FRAMES_L.get(base, np.eye(3))
    x, z, y = _rotation_cls().from_matrix(frame.T @ rot @ frame).as_euler("XZY", degrees=True)
    return np.array([x, y, z])


# ---- presets ----

#: Names accepted by :func:`preset_pose` (and by :meth:`AnnyBody.pose` as a pose).
PRESET_NAMES: tuple[str, ...] = ("rest", "a-pose", "t-pose")


def _straight_arms(
    target_l: np.ndarray, clavicle_deg: float, shoulder_deg: float
) -> dict[str, np.ndarray]:
    """Rotations putting both arms straight along ``target_l`` (left side; mirrored for
    the right), raising the clavicle and shoulder bones by the given angles first."""
    rotations: dict[str, np.ndarray] = {}
    for side, sign in (("L", 1.0), ("R", -1.0)):
        mirror = np.diag([sign, 1.0, 1.0])
        target = mirror @ target_l
        upper = mirror @ np.asarray(_NEUTRAL_DIRECTIONS_L["upperarm01"])
        fore = mirror @ np.asarray(_NEUTRAL_DIRECTIONS_L["lowerarm01"])
        g = np.eye(3)
        for bone, deg in ((f"clavicle.{side}", clavicle_deg), (f"shoulder01.{side}", shoulder_deg)):
            if deg:
                rotations[bone] = _rz(sign * deg)
                g = g @ rotations[bone]
        rotations[f"upperarm01.{side}"] = _align(upper, g.T @ target)
        g = g @ rotations[f"upperarm01.{side}"]
        rotations[f"lowerarm01.{side}"] = _align(fore, g.T @ target)
    return rotations


def preset_pose(name: str) -> Pose:
    """A named pose: ``"rest"`` (anny's neutral, all identities), ``"a-pose"`` (straight
    arms 45 deg below horizontal, in the coronal plane) or ``"t-pose"`` (straight arms
    horizontal; clavicles and shoulders raised 8 deg each, as MakeHuman's T-pose does).
    Unknown names raise :class:`~recon.errors.InputError` listing the valid ones."""
    if name == "rest":
        return Pose({}, name="rest")
    if name == "a-pose":
        c = math.sqrt(0.5)
        return Pose(_straight_arms(np.array([c, -c, 0.0]), 0.0, 0.0), name="a-pose")
    if name == "t-pose":
        return Pose(_straight_arms(np.array([1.0, 0.0, 0.0]), 8.0, 8.0), name="t-pose")
    raise InputError(f"unknown pose preset {name!r}; valid presets: {', '.join(PRESET_NAMES)}")


# ---- walk cycle ----


def walk_pose(phase: float, *, stride: float = 1.0) -> Pose:
    """The pose of the procedural walk cycle at ``phase`` (radians; period 2 pi; phase 0:
    the left thigh passes the vertical going forward, the right one going back).

    Sinusoidal joint curves (anatomical angles of :func:`joint_rotation`, degrees; ``p`` is
    the phase of the left leg, ``p + pi`` of the right one): hip ``x = -(5 + 20 sin p)``
    (flexion forward), knee ``x = 5 + 55 ((1 + cos p) / 2)^3`` (peaks in mid-swing), ankle
    ``x = 8 cos p``, shoulder ``x = 18 sin p`` (the arm swings against the same-side leg)
    with the arms lowered toward the body (``z = -25``), elbow ``x = -10 (1 - sin p)``,
    counter-rotation of the pelvis (``root``, +-4 deg about Y) and of the thorax
    (``spine02``, -+3 deg, with a 2 deg forward lean). ``stride`` in [0, 2] scales the swings
    (0: standing with lowered arms). Half a period later the pose is the mirror image.
    """
    if not (is_number(phase) and math.isfinite(phase)):
        raise InputError(f"walk_pose: phase must be a finite number (radians), got {phase!r}")
    if not (is_number(stride) and 0.0 <= stride <= 2.0):
        raise InputError(f"walk_pose: stride must be a number in [0, 2], got {stride!r}")
    s = float(stride)
    p = float(phase)
    rot: dict[str, np.ndarray] = {}
    for side, ph in (("L", p), ("R", p + math.pi)):
        sp, cp = math.sin(ph), math.cos(ph)
        knee = 5.0 + 55.0 * ((1.0 + cp) / 2.0) ** 3
        angles = {
            "upperleg01": (-(5.0 + 20.0 * sp) * s, 0.0, 0.0),
            "lowerleg01": (knee * s, 0.0, 0.0),
            "foot": (8.0 * cp * s, 0.0, 0.0),
            # the arm swings with the opposite leg: forward (x < 0) while this leg is back
            "upperarm01": (18.0 * sp * s, 0.0, -25.0),
            "lowerarm01": (-10.0 * (1.0 - sp) * s, 0.0, 0.0),
        }
        for base, xyz in angles.items():
            rot[f"{base}.{side}"] = joint_rotation(f"{base}.{side}", xyz)
    sp = math.sin(p)
    rot["root"] = joint_rotation("root", (0.0, 4.0 * sp * s, 0.0))
    rot["spine02"] = joint_rotation("spine02", (2.0, -3.0 * sp * s, 0.0))
    return Pose(rot, name=f"walk phase {p:.4f}")


def walk_cycle(n_frames: int = 30, *, stride: float = 1.0) -> list[Pose]:
    """``n_frames`` poses of one period of the procedural walk (:func:`walk_pose`) at
    phases ``2 pi k / n_frames``, k = 0 .. n_frames - 1; the cycle is periodic (frame
    ``n_frames`` would be frame 0 again). Procedural, not from motion data: anny's shipped
    MPFB walk cycle drives the limbs through IK bones anny cannot solve (module docstring).
    """
    if not _is_positive_int(n_frames):
        raise InputError(f"walk_cycle: n_frames must be a positive integer, got {n_frames!r}")
    frames = []
    for k in range(int(n_frames)):
        pose = walk_pose(2.0 * math.pi * k / n_frames, stride=stride)
        frames.append(Pose(pose.rotations, name=f"walk {k}/{n_frames}"))
    return frames


# ---- random poses ----


def _sample_pose(rng: np.random.Generator, scale: float) -> Pose:
    rot = {}
    for bone in _limit_bones():
        base, _ = _joint_base(bone)
        angles = [rng.uniform(lo * scale, hi * scale) for lo, hi in JOINT_LIMITS[base]]
        rot[bone] = joint_rotation(bone, angles)
    return Pose(rot, name="random")


def random_pose(
    rng: np.random.Generator | int,
    body: "BodyModel | None" = None,
    phenotype: "Phenotype | None" = None,
    *,
    scale: float = 1.0,
    check_self_intersection: bool = True,
    max_tries: int = 100,
) -> Pose:
    """A random plausible pose, deterministic given ``rng`` (numpy Generator or seed).

    Every joint of :data:`JOINT_LIMITS` gets angles drawn uniformly from its ranges,
    shrunk toward the neutral pose by ``scale`` in [0, 1]. Unless
    ``check_self_intersection`` is False, the pose is applied to ``body`` (default: the
    shared :class:`AnnyBody`) with ``phenotype`` (default: :class:`Phenotype()`) and
    rejected and resampled while :func:`has_self_intersection` flags it; after
    ``max_tries`` rejections a :class:`~recon.errors.ReconError` is raised.
    """
    rng = _as_generator(rng, "random_pose")
    if not (is_number(scale) and 0.0 <= scale <= 1.0):
        raise InputError(f"random_pose: scale must be a number in [0, 1], got {scale!r}")
    if not _is_positive_int(max_tries):
        raise InputError(f"random_pose: max_tries must be a positive integer, got {max_tries!r}")
    if phenotype is not None and not isinstance(phenotype, Phenotype):
        raise InputError(
            f"random_pose: phenotype must be a Phenotype, got {type(phenotype).__name__}"
        )
    if body is not None and not isinstance(body, BodyModel):
        raise InputError(f"random_pose: body must be a BodyModel, got {type(body).__name__}")
    if not check_self_intersection:
        return _sample_pose(rng, float(scale))
    body = AnnyBody() if body is None else body
    phenotype = Phenotype() if phenotype is None else phenotype
    for _ in range(int(max_tries)):
        pose = _sample_pose(rng, float(scale))
        if not has_self_intersection(body.pose(phenotype, pose)):
            return pose
    raise ReconError(
        f"random_pose: every one of {max_tries} sampled poses self-intersects for {phenotype}; "
        "lower scale or raise max_tries"
    )


# --------------------------------------------------------------------------------------
# Self-intersection
# --------------------------------------------------------------------------------------

_PARTS = ("torso", "head", "arm.L", "arm.R", "leg.L", "leg.R")
# the joint where each part hangs from the torso (its neighbourhood is excluded)
_PART_ATTACHMENT = {"head": "neck01", "arm.L": "upperarm01.L", "arm.R": "upperarm01.R",
                    "leg.L": "upperleg01.L", "leg.R": "upperleg01.R"}
_ARM_PREFIXES = ("upperarm", "lowerarm", "wrist", "finger", "metacarpal")
_LEG_PREFIXES = ("upperleg", "lowerleg", "foot", "toe")


def _bone_part(bone: str) -> str:
    base, side = _joint_base(bone)
    if side in ("L", "R"):
        if base.startswith(_ARM_PREFIXES):
            return f"arm.{side}"
        if base.startswith(_LEG_PREFIXES):
            return f"leg.{side}"
    if base.startswith(("neck", "head", "eye")):
        return "head"
    return "torso"


def self_intersections(
    posed: "PosedBody",
    *,
    margin: float = 0.08,
    stride: int = 2,
) -> dict[tuple[str, str], int]:
    """Count vertices of one body part lying inside another part.

    The mesh is split into parts (torso, head + neck, each arm from the upper arm down,
    each leg from the thigh down) by each vertex's dominant skinning bone. For every
    ordered pair (A, B), the vertices of A whose skinning weights lie entirely on A's
    bones (every ``stride``-th one), farther than ``margin`` metres from the joints where
    A and B hang from the torso (where parts legitimately meet), are tested against B's
    triangles with the generalised winding number (libigl's fast winding number through
    :class:`recon.meshquery.MeshQuery`, > 0.5: inside; B's open cuts toward its
    neighbours are tolerated by the winding number).
    Returns ``{(A, B): count}`` for the pairs with a count > 0. Takes ~0.1 s.
    """
    V = np.ascontiguousarray(posed.vertices, dtype=np.float64)
    F = np.ascontiguousarray(posed.faces, dtype=np.int64)
    W = posed.skinning_weights
    W = W.toarray() if hasattr(W, "toarray") else np.asarray(W)
    bone_part = np.array([_PARTS.index(_bone_part(b)) for b in posed.joint_names])
    # weight of every part per vertex
    part_w = np.zeros((len(V), len(_PARTS)))
    for p in range(len(_PARTS)):
        part_w[:, p] = W[:, bone_part == p].sum(axis=1)
    vpart = part_w.argmax(axis=1)
    pure = part_w[np.arange(len(V)), vpart] >= 0.999 * W.sum(axis=1)
    joint_index = {n: i for i, n in enumerate(posed.joint_names)}
    attach = {
        p: np.asarray(posed.joints[joint_index[j]], dtype=np.float64)
        for p, j in _PART_ATTACHMENT.items()
        if j in joint_index
    }
    sample = np.zeros(len(V), dtype=bool)
    sample[:: max(1, int(stride))] = True
    result: dict[tuple[str, str], int] = {}
    for b, part_b in enumerate(_PARTS):
        faces_b = F[np.all(vpart[F] == b, axis=1)]
        if len(faces_b) == 0:
            continue
        near_b = np.zeros(len(V), dtype=bool)
        if part_b in attach:
            near_b = np.linalg.norm(V - attach[part_b], axis=1) < margin
        queries, owners = [], []
        for a, part_a in enumerate(_PARTS):
            if a == b:
                continue
            mask = (vpart == a) & pure & sample & ~near_b
            if part_a in attach:
                mask &= np.linalg.norm(V - attach[part_a], axis=1) >= margin
            idx = np.nonzero(mask)[0]
            queries.append(idx)
            owners.append(np.full(len(idx), a))
        idx = np.concatenate(queries)
        if len(idx) == 0:
            continue
        wn = MeshQuery(V, faces_b, name=f"body part {part_b}").winding_number(V[idx])
        inside_owner = np.concatenate(owners)[wn > 0.5]
        for a in np.unique(inside_owner):
            result[(_PARTS[a], part_b)] = int((inside_owner == a).sum())
    return result


def has_self_intersection(posed: "PosedBody", *, min_vertices: int = 8, **kwargs: Any) -> bool:
    """Whether some body part has at least ``min_vertices`` sampled vertices inside another
    (a gross self-intersection; see :func:`self_intersections` for ``kwargs``)."""
    return any(n >= min_vertices for n in self_intersections(posed, **kwargs).values())


# --------------------------------------------------------------------------------------
# Posed body and body models
# --------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, eq=False)
class PosedBody:
    """A posed body mesh in the world frame (Y up, metres).

    * ``vertices`` (V, 3) float32, world metres.
    * ``faces`` (F, 3) int64 triangles, outward-oriented (positive signed volume).
    * ``joints`` (J, 3) float32: the posed joint (bone head) positions, world metres.
    * ``joint_names``: J bone names; ``bone_parents``: J parent indices (-1 for the root).
    * ``skinning_weights`` (V, J) float32, **dense**, rows summing to 1 (LBS weights).
    * ``rest_vertices`` (V, 3) float32: the same body in the model's rest mesh (unposed,
      world axes, model origin); ``bone_transforms`` (J, 4, 4) float32: the LBS
      transforms, ``vertices[i] = sum_j skinning_weights[i, j] * (bone_transforms[j] @
      [rest_vertices[i], 1])``.
    * ``faces`` and ``skinning_weights`` are shared, read-only arrays.
    * ``phenotype``, ``pose``: what produced it.
    """

    vertices: np.ndarray
    faces: np.ndarray
    joints: np.ndarray
    joint_names: list[str]
    skinning_weights: np.ndarray
    bone_parents: list[int]
    rest_vertices: np.ndarray | None = None
    bone_transforms: np.ndarray | None = None
    phenotype: Any = None
    pose: Pose | None = None

    @property
    def height(self) -> float:
        """Extent of the mesh along world +Y, metres."""
        return float(self.vertices[:, 1].max() - self.vertices[:, 1].min())

    def joint(self, name: str) -> np.ndarray:
        """Position (3,) of the joint ``name``."""
        try:
            return self.joints[self.joint_names.index(name)]
        except ValueError:
            raise InputError(
                f"unknown joint {name!r}; valid joint names: {', '.join(self.joint_names)}"
            ) from None

    def to_trimesh(self):
        """The mesh as ``trimesh.Trimesh(vertices, faces, process=False)``."""
        trimesh = require("trimesh", "PosedBody.to_trimesh")
        return trimesh.Trimesh(vertices=self.vertices, faces=self.faces, process=False)


class BodyModel(abc.ABC):
    """A parametric body model posed into the world frame (Y up, metres, facing +Z)."""

    #: A short identifier of the model (e.g. ``"anny"``).
    name: str = ""

    @property
    @abc.abstractmethod
    def bone_names(self) -> tuple[str, ...]:
        """The rig's bone names, the keys a :class:`Pose` may use."""

    @abc.abstractmethod
    def pose(
        self,
        phenotype: Any = None,
        pose: Pose | Mapping[str, Any] | str | None = None,
        *,
        global_rotation: Any = None,
        translation: Any = None,
    ) -> PosedBody:
        """The body of shape ``phenotype`` in ``pose`` (a :class:`Pose`, a mapping bone ->
        rotation, a preset name, or None for the rest pose), rotated by
        ``global_rotation`` ((3,) axis-angle or (3, 3)) about the origin and moved by
        ``translation`` ((3,) metres)."""


# ---- the shared anny models ----

_MODELS: dict[tuple, Any] = {}
_MODELS_LOCK = threading.Lock()


def _anny_model(topology: str):
    key = ("anny", topology, "all", "lbs", "local-ref")
    with _MODELS_LOCK:
        model = _MODELS.get(key)
        if model is None:
            anny = require("anny", "the anny body model")
            torch = require("torch", "the anny body model")
            logger.info(
                "building the anny body model (topology %r); the first build takes ~1.5 min, "
                "then anny's disk cache ($ANNY_CACHE_DIR, default ~/.cache/anny) makes it fast",
                topology,
            )
            t0 = time.perf_counter()
            with torch.no_grad():
                model = anny.Anny(
                    rig="anny",
                    topology=topology,
                    phenotypes="all",
                    skinning_method="lbs",
                    pose_parameterization="local-ref",
                )
            model.eval()
            logger.info("anny body model ready in %.1f s", time.perf_counter() - t0)
            _MODELS[key] = model
    return model


class AnnyBody(BodyModel):
    """The anny body model (``anny.Anny``, rig ``"anny"``, all 11 phenotype parameters,
    linear blend skinning) in the world frame.

    ``topology``: ``"anny"`` (default; 13718 vertices, 27420 triangles: the watertight
    body plus the two eyeballs and the tongue as separate closed components),
    ``"anny-noeyes"``, ``"anny-notongue"`` or ``"anny-noeyes-notongue"``. The model is
    built on first use and shared per topology (see the module docstring on caching).
    """

    name = "anny"
    TOPOLOGIES: tuple[str, ...] = ("anny", "anny-noeyes", "anny-notongue", "anny-noeyes-notongue")

    def __init__(self, topology: str = "anny") -> None:
        if topology not in self.TOPOLOGIES:
            raise InputError(
                f"AnnyBody: unknown topology {topology!r}; "
                f"valid topologies: {', '.join(self.TOPOLOGIES)}"
            )
        self.topology = topology
        self._static: dict[str, Any] | None = None

    def __repr__(self) -> str:
        return f"AnnyBody(topology={self.topology!r})"

    @property
    def model(self):
        """The underlying ``anny.Anny`` module (built on first access)."""
        return _anny_model(self.topology)

    @property
    def bone_names(self) -> tuple[str, ...]:
        return ANNY_BONE_NAMES

    def _static_data(self) -> dict[str, Any]:
        """Phenotype- and pose-independent arrays: faces, weights, parents."""
        if self._static is None:
            model = self.model
            faces = model.faces
            if faces.shape[1] != 3:
                faces = model.get_triangular_faces()
            if tuple(model.bone_labels) != ANNY_BONE_NAMES:  # pragma: no cover - anny changed
                raise ReconError(
                    "anny's rig differs from the bones recon.body knows (ANNY_BONE_NAMES); "
                    f"anny {getattr(require('anny', 'anny'), '__version__', '?')} is not supported"
                )
            faces_np = np.ascontiguousarray(faces.detach().cpu().numpy().astype(np.int64))
            weights = np.ascontiguousarray(
                model.dense_vertex_bone_weights.detach().cpu().numpy().astype(np.float32)
            )
            faces_np.setflags(write=False)  # shared by every PosedBody
            weights.setflags(write=False)
            self._static = {
                "faces": faces_np,
                "weights": weights,
                "parents": [int(p) for p in model.bone_parents],
            }
        return self._static

    @property
    def bone_parents(self) -> list[int]:
        """Parent index of each bone of :attr:`bone_names` (-1 for the root)."""
        return list(self._static_data()["parents"])

    @property
    def faces(self) -> np.ndarray:
        """(F, 3) int64 triangles (the same for every phenotype and pose)."""
        return self._static_data()["faces"]

    def pose(
        self,
        phenotype: Phenotype | Mapping[str, float] | None = None,
        pose: Pose | Mapping[str, Any] | str | None = None,
        *,
        global_rotation: Any = None,
        translation: Any = None,
        on_ground: bool = True,
    ) -> PosedBody:
        """Pose the body.

        ``phenotype``: a :class:`Phenotype`, a mapping of its parameters, or None (the
        default adult). ``pose``: a :class:`Pose`, a mapping bone -> rotation, a preset
        name (:data:`PRESET_NAMES`) or None (``"rest"``). With ``on_ground`` the lowest
        vertex is put at y = 0 with the root joint above the origin, else the root joint
        is at the origin; then ``global_rotation`` ((3,) axis-angle or (3, 3), about the
        origin) and ``translation`` ((3,) metres) are applied. All inputs are checked
        before the model is built or run.
        """
        # ---- check the inputs up front ----
        if phenotype is None:
            phenotype = Phenotype()
        elif isinstance(phenotype, Mapping):
            phenotype = Phenotype.from_dict(phenotype)
        elif not isinstance(phenotype, Phenotype):
            raise InputError(
                "AnnyBody.pose: phenotype must be a Phenotype or a mapping, got "
                f"{type(phenotype).__name__}"
            )
        if pose is None:
            pose = preset_pose("rest")
        elif isinstance(pose, str):
            pose = preset_pose(pose)
        elif isinstance(pose, Mapping):
            pose = Pose(pose)
        elif not isinstance(pose, Pose):
            raise InputError(
                f"AnnyBody.pose: pose must be a Pose, a mapping bone -> rotation or a preset name "
                f"({', '.join(PRESET_NAMES)}), got {type(pose).__name__}"
            )
        _check_bone_names(pose, ANNY_BONE_NAMES)
        g_rot = np.eye(3)
        if global_rotation is not None:
            g_rot = _as_rotation_matrix(global_rotation, "global_rotation")
        if translation is None:
            t = np.zeros(3)
        else:
            try:
                t = np.asarray(translation, dtype=np.float64)
            except (TypeError, ValueError) as exc:
                raise InputError(
                    f"translation: expected 3 numbers (metres), got {translation!r}"
                ) from exc
            if t.shape != (3,) or not np.all(np.isfinite(t)):
                raise InputError(
                    f"translation: expected 3 finite numbers (metres), got {translation!r}"
                )

        # ---- run anny ----
        torch = require("torch", "the anny body model")
        model = self.model
        static = self._static_data()
        names = ANNY_BONE_NAMES
        C = ANNY_TO_WORLD
        deltas = np.tile(np.eye(4), (1, len(names), 1, 1))
        for bone, rotvec in pose.rotations.items():
            if bone == "root":
                continue  # applied below, about the root joint, in world axes
            deltas[0, names.index(bone), :3, :3] = C.T @ _rotvec_to_matrix(rotvec) @ C
        with torch.no_grad():
            out = model(
                pose_parameters=torch.as_tensor(deltas, dtype=model.dtype),
                phenotype_kwargs={k: float(v) for k, v in phenotype.to_dict().items()},
            )
        v_anny = out["vertices"][0].double().cpu().numpy()
        bone_poses = out["bone_poses"][0].double().cpu().numpy()
        rest_poses = out["rest_bone_poses"][0].double().cpu().numpy()
        rest_anny = out["rest_vertices"][0].double().cpu().numpy()

        # ---- to the world frame: axes, root rotation about the root joint, ground, global ----
        # anny puts the root joint at its origin (identity root delta), so the root
        # rotation is a rotation about the origin.
        r_root = pose.matrix("root")
        lin = r_root @ C
        verts = v_anny @ lin.T
        joints = bone_poses[:, :3, 3] @ lin.T
        offset = np.zeros(3)
        if on_ground:
            offset[1] = -verts[:, 1].min()
        lin_world = g_rot @ lin
        shift = g_rot @ offset + t
        verts = verts @ g_rot.T + shift
        joints = joints @ g_rot.T + shift
        # LBS transforms from the rest mesh in world axes (C @ rest_anny) to the posed mesh
        a4 = np.eye(4)
        a4[:3, :3] = lin_world
        a4[:3, 3] = shift
        c4_inv = np.eye(4)
        c4_inv[:3, :3] = C.T
        transforms = a4 @ (bone_poses @ np.linalg.inv(rest_poses)) @ c4_inv

        return PosedBody(
            vertices=np.ascontiguousarray(verts, dtype=np.float32),
            faces=static["faces"],
            joints=np.ascontiguousarray(joints, dtype=np.float32),
            joint_names=list(names),
            skinning_weights=static["weights"],
            bone_parents=list(static["parents"]),
            rest_vertices=np.ascontiguousarray(rest_anny @ C.T, dtype=np.float32),
            bone_transforms=np.ascontiguousarray(transforms, dtype=np.float32),
            phenotype=phenotype,
            pose=pose,
        )

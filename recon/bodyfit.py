"""Body estimation from one image: fit anny (phenotype, pose, placement) to a silhouette
mask and, optionally, a front normal map, by optimisation through anny's differentiable
forward pass (torch).

This is the body-estimation step of ICON-style body-guided digitization::

    fit = fit_body(mask, camera, normals=normals)   # OrthographicCamera of the image
    fit.posed                  # recon.body.PosedBody in the camera's world frame
    fit.silhouette_iou         # low: the fit is not to be trusted (fall back)
    fit.save_params("body.json")

Parameters
----------
* **Pose**: the anatomical angles (degrees, :func:`recon.body.joint_rotation`'s
  convention) of the bones of :data:`recon.body.JOINT_LIMITS` (``_limit_bones()``
  order), plus the ``root`` rotation (about the root joint, world axes); every other bone
  keeps anny's neutral orientation.
* **Phenotype**: ``height``, ``weight``, ``gender``, ``muscle`` and ``proportions``
  (:data:`FIT_PHENOTYPE_NAMES`), each kept in [0, 1] through a sigmoid; the others
  (``age`` included) stay at their initial values. anny takes tensor phenotype values
  with gradients, so these are fitted jointly with the pose.
* **Placement**: the root joint's translation (metres). An orthographic image does not
  show depth, so the body's depth centre (mid of its vertices' min and max camera z) is
  held at ``depth_center``.

Losses (distances in centimetres, the camera's ``scale`` converting pixels)
---------------------------------------------------------------------------
* ``outside``: projected body vertices outside the mask, by a bilinear lookup of the
  distance transform of the mask's complement (plus the distance beyond the image).
* ``coverage``: mask pixels (a fixed sample) far from every projected vertex, robust
  (Geman-McClure with scale ``coverage_scale_cm``): clothing makes the mask larger than the
  body, so far pixels must not inflate it.
* ``normals`` (with a normal map): ``1 - cos`` between the body's vertex normals and the
  map at the vertices a per-cell z-buffer sees (the selection is not differentiated).
* priors: squared excess of the angles beyond ``JOINT_LIMITS`` (per 10 degrees), a small
  pull of the angles toward the neutral pose, of the phenotype toward its initial value.

The subject's yaw is unknown: the fit starts upright, facing the camera, turned by each
of ``FitConfig.start_yaws_deg`` about the image's up axis, runs ``start_iterations`` from
each, and from any start poses the caller gives (a regressor's estimate,
:mod:`pifu.body_regressor`), and goes on from the start with the lowest loss (without
the normal term there). A :class:`PosePrior` (a Gaussian over the angles of example
poses) can replace the neutral pull's guesswork about which poses are likely.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from recon.body import (
    ANNY_TO_WORLD,
    JOINT_LIMITS,
    PHENOTYPE_NAMES,
    AnnyBody,
    Phenotype,
    Pose,
    PosedBody,
    _JOINT_FRAMES_L,
    _MIRROR_X,
    _joint_base,
    _limit_bones,
    _matrix_to_rotvec,
    joint_angles,
    joint_rotation,
)
from recon.camera import OrthographicCamera
from recon.checks import is_number
from recon.errors import InputError, require
from recon.meshquery import MeshQuery, face_components

__all__ = [
    "FIT_FORMAT",
    "FIT_PHENOTYPE_NAMES",
    "MAIN_JOINTS",
    "FitConfig",
    "BodyFit",
    "limit_bones",
    "pose_vertices",
    "pose_from_angles",
    "render_body",
    "silhouette_iou",
    "max_limit_excess",
    "fit_body",
    "facing_yaw_deg",
    "load_params",
    "PosePrior",
]

#: The format string of :meth:`BodyFit.to_dict`.
FIT_FORMAT = "recon-body-fit/1"
#: The phenotype parameters :func:`fit_body` optimises (with ``fit_phenotype``).
FIT_PHENOTYPE_NAMES: tuple[str, ...] = ("height", "weight", "gender", "muscle", "proportions")
#: The joints of the joint-position error (MPJPE): hips, knees, ankles, shoulders,
#: elbows, wrists, neck, head.
MAIN_JOINTS: tuple[str, ...] = tuple(
    [f"{b}.{s}" for b in ("upperleg01", "lowerleg01", "foot", "upperarm01", "lowerarm01", "wrist")
     for s in ("L", "R")]
    + ["neck01", "head"]
)

_ANGLE_UNIT_DEG = 30.0  # Adam steps are ~lr units: lr 0.03 -> 0.9 deg, 0.015 rad, 6 mm, 0.03 logit
_ROOT_UNIT_RAD = 0.5
_TRANSLATION_UNIT_M = 0.2
_LOGIT_UNIT = 1.0


def limit_bones() -> list[str]:
    """The bones whose angles :func:`pose_vertices` takes, in the order of its rows."""
    return _limit_bones()


# --------------------------------------------------------------------------------------
# Config
# --------------------------------------------------------------------------------------


@dataclass
class FitConfig:
    """How :func:`fit_body` optimises."""

    iterations: int = field(default=90, metadata={"help": "Adam steps after the best start is chosen (all three "
                                                            "counts 0: the best start, placed, as it is)"})
    start_iterations: int = field(default=20, metadata={"help": "Adam steps from each start yaw"})
    global_iterations: int = field(
        default=10, metadata={"help": "Adam steps of root, translation and phenotype alone before each start's"}
    )
    start_yaws_deg: tuple[float, ...] = field(
        default=(0.0, 90.0, 180.0, 270.0),
        metadata={"help": "yaws (degrees, about the image's up axis; 0: facing the camera) the fit starts from"},
    )
    learning_rate: float = field(
        default=0.03,
        metadata={"help": "Adam step in parameter units: 30 deg per joint angle, 0.5 rad of root rotation, "
                          "0.2 m of translation, 1 phenotype logit (cosine decay to 10 % over the final steps)"},
    )
    mask_samples: int = field(default=1500, metadata={"help": "mask pixels sampled for the coverage loss"})
    vertex_stride: int = field(default=2, metadata={"help": "every n-th body vertex enters the image losses"})
    outside_weight: float = field(default=1.0, metadata={"help": "weight of the outside-the-mask loss (cm)"})
    coverage_weight: float = field(default=3.0, metadata={"help": "weight of the mask-coverage loss"})
    coverage_scale_cm: float = field(
        default=6.0, metadata={"help": "scale (cm) of the robust coverage loss: farther mask pixels pull less"}
    )
    normal_weight: float = field(default=6.0, metadata={"help": "weight of the normal-map loss (1 - cos)"})
    limit_weight: float = field(
        default=1.0, metadata={"help": "weight of the squared excess beyond JOINT_LIMITS (per 10 deg)"}
    )
    neutral_weight: float = field(
        default=0.1, metadata={"help": "weight of the pull of the angles toward neutral (sum of (angle / 90 deg)^2)"}
    )
    phenotype_weight: float = field(
        default=0.1, metadata={"help": "weight of the pull of the phenotype toward its initial value (squared)"}
    )
    prior_weight: float = field(
        default=1.0, metadata={"help": "weight of the pose prior (with one: its squared Mahalanobis distance per "
                                       "angle, PosePrior)"}
    )
    fit_phenotype: bool = field(
        default=True, metadata={"help": "optimise height, weight, gender, muscle and proportions"}
    )
    seed: int = field(default=0, metadata={"help": "seed of the mask-pixel sample"})

    def validate(self) -> None:
        """Raise :class:`~recon.errors.InputError` naming the first bad field."""
        for name in ("iterations", "start_iterations", "global_iterations", "mask_samples", "vertex_stride", "seed"):
            value = getattr(self, name)
            low = 1 if name in ("mask_samples", "vertex_stride") else 0
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
                raise InputError(f"FitConfig.{name}: expected an integer >= {low}, got {value!r}")
        yaws = self.start_yaws_deg
        if not isinstance(yaws, (tuple, list)) or not all(is_number(y) and math.isfinite(y) for y in yaws):
            raise InputError(f"FitConfig.start_yaws_deg: expected finite degrees, got {yaws!r}")
        for name in ("learning_rate", "coverage_scale_cm"):
            value = getattr(self, name)
            if not (is_number(value) and math.isfinite(value) and value > 0):
                raise InputError(f"FitConfig.{name}: expected a positive number, got {value!r}")
        for name in ("outside_weight", "coverage_weight", "normal_weight", "limit_weight",
                     "neutral_weight", "phenotype_weight", "prior_weight"):
            value = getattr(self, name)
            if not (is_number(value) and math.isfinite(value) and value >= 0):
                raise InputError(f"FitConfig.{name}: expected a weight >= 0, got {value!r}")
        if not isinstance(self.fit_phenotype, bool):
            raise InputError(f"FitConfig.fit_phenotype: expected True or False, got {self.fit_phenotype!r}")


# --------------------------------------------------------------------------------------
# Differentiable posing
# --------------------------------------------------------------------------------------


def _torch():
    return require("torch", "body fitting")


def _bone_frames() -> np.ndarray:
    """(B_limit, 3, 3) ``G = C^T M F`` per limit bone, so that anny's local-ref delta of
    :func:`joint_rotation`'s ``R`` is ``C^T R C = G L G^T`` with ``L = Rx Rz Ry``."""
    C = ANNY_TO_WORLD
    out = []
    for bone in _limit_bones():
        base, side = _joint_base(bone)
        F = _JOINT_FRAMES_L.get(base, np.eye(3))
        M = _MIRROR_X if side == "R" else np.eye(3)
        out.append(C.T @ M @ F)
    return np.stack(out)


def _axis_rotations(angles_rad, axis: int):
    """(N,) angles -> (N, 3, 3) rotations about the x, y or z axis."""
    torch = _torch()
    c, s = torch.cos(angles_rad), torch.sin(angles_rad)
    one, zero = torch.ones_like(c), torch.zeros_like(c)
    if axis == 0:
        rows = [one, zero, zero, zero, c, -s, zero, s, c]
    elif axis == 1:
        rows = [c, zero, s, zero, one, zero, -s, zero, c]
    else:
        rows = [c, -s, zero, s, c, zero, zero, zero, one]
    return torch.stack(rows, -1).reshape(-1, 3, 3)


def _rotvec_matrix(rotvec):
    """(3,) axis-angle (radians) -> (3, 3), differentiable at zero as well."""
    torch = _torch()
    theta2 = (rotvec * rotvec).sum()
    theta = torch.sqrt(theta2 + 1e-24)  # the epsilon keeps the gradient finite at 0
    a = torch.sin(theta) / theta
    b = (1.0 - torch.cos(theta)) / (theta2 + 1e-24)
    b = torch.where(theta < 1e-4, 0.5 - theta2 / 24.0, b)  # 1 - cos loses digits near 0
    x, y, z = rotvec[0], rotvec[1], rotvec[2]
    zero = torch.zeros_like(x)
    K = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero]).reshape(3, 3)
    return torch.eye(3, dtype=rotvec.dtype) + a * K + b * (K @ K)


def _pose_matrix(model, angles, root_matrix, translation, phenotype_values):
    torch = _torch()
    dtype = model.dtype
    names = list(model.bone_labels)
    idx = torch.as_tensor([names.index(b) for b in _limit_bones()])
    rad = torch.deg2rad(angles.to(dtype))
    local = _axis_rotations(rad[:, 0], 0) @ _axis_rotations(rad[:, 2], 2) @ _axis_rotations(rad[:, 1], 1)
    G = torch.as_tensor(_bone_frames(), dtype=dtype)
    deltas = torch.eye(4, dtype=dtype).repeat(1, len(names), 1, 1)
    deltas[0, idx, :3, :3] = G @ local @ G.transpose(1, 2)
    kwargs = {k: (v.to(dtype) if torch.is_tensor(v) else float(v)) for k, v in phenotype_values.items()}
    out = model(pose_parameters=deltas, phenotype_kwargs=kwargs)
    # anny's root joint is its origin (identity root delta): the root rotation turns about it
    lin = root_matrix.to(dtype) @ torch.tensor(np.array(ANNY_TO_WORLD), dtype=dtype)
    t = translation.to(dtype)
    vertices = out["vertices"][0] @ lin.T + t
    joints = out["bone_poses"][0, :, :3, 3] @ lin.T + t
    return vertices, joints


def pose_vertices(model, angles, root_rotvec, translation, phenotype_values):
    """Pose anny differentiably in the world frame (Y up, metres).

    ``model``: the ``anny.Anny`` module (``AnnyBody().model``). ``angles`` (B_limit, 3)
    tensor: anatomical angles (degrees, :func:`recon.body.joint_rotation`'s convention)
    of the bones of :func:`limit_bones`, in that order. ``root_rotvec`` (3,): the root
    rotation (axis-angle, radians, world axes, about the root joint). ``translation``
    (3,) metres. ``phenotype_values``: phenotype name -> float or 0-dim tensor (anny's
    defaults for missing ones; pass ``Phenotype().to_dict()`` values to match
    :meth:`AnnyBody.pose`). Returns ``(vertices (V, 3), joints (J, 3))`` in the model's
    dtype, equal to ``AnnyBody().pose(phenotype, pose, on_ground=False,
    translation=translation)`` for the same parameters (see :func:`pose_from_angles`).
    """
    torch = _torch()
    as_t = lambda x: x if torch.is_tensor(x) else torch.as_tensor(np.asarray(x, dtype=np.float64))  # noqa: E731
    angles, root_rotvec, translation = as_t(angles), as_t(root_rotvec), as_t(translation)
    n = len(_limit_bones())
    if tuple(angles.shape) != (n, 3):
        raise InputError(f"pose_vertices: angles: expected shape ({n}, 3) (degrees), got {tuple(angles.shape)}")
    for name, value in (("root_rotvec", root_rotvec), ("translation", translation)):
        if tuple(value.shape) != (3,):
            raise InputError(f"pose_vertices: {name}: expected shape (3,), got {tuple(value.shape)}")
    root = _rotvec_matrix(root_rotvec.to(model.dtype))
    return _pose_matrix(model, angles, root, translation, phenotype_values)


def pose_from_angles(angles: np.ndarray, root_rotvec: Sequence[float]) -> Pose:
    """The :class:`recon.body.Pose` of ``angles`` (B_limit, 3) degrees and ``root_rotvec``
    (3,) radians: what :func:`pose_vertices` poses."""
    angles = np.asarray(angles, dtype=np.float64)
    rot = {bone: joint_rotation(bone, angles[i]) for i, bone in enumerate(_limit_bones())}
    rot["root"] = np.asarray(root_rotvec, dtype=np.float64)
    return Pose(rot, name="fit")


# --------------------------------------------------------------------------------------
# Rendering and scores
# --------------------------------------------------------------------------------------


def _facing_basis(camera: OrthographicCamera) -> np.ndarray:
    """(3, 3) world columns: the body's left (+x), the image's up (+y) and the horizontal
    direction toward the viewer (+z): a body at yaw 0 faces the camera."""
    up_world = -np.asarray(camera.R, np.float64)[1]
    toward_viewer = -np.asarray(camera.R, np.float64)[2]
    toward_viewer = toward_viewer - up_world * float(up_world @ toward_viewer)
    if np.linalg.norm(toward_viewer) < 1e-6:  # looking straight down the up axis
        toward_viewer = np.cross(np.asarray(camera.R, np.float64)[0], up_world)
    toward_viewer /= np.linalg.norm(toward_viewer)
    return np.column_stack([np.cross(up_world, toward_viewer), up_world, toward_viewer])


def facing_yaw_deg(posed: PosedBody, camera: OrthographicCamera) -> float:
    """The yaw (degrees in (-180, 180], about the image's up axis) a posed body faces in
    ``camera``'s image, in :attr:`FitConfig.start_yaws_deg`'s convention: 0 facing the
    camera, 90 turned to show its left side... The facing direction is the horizontal
    normal of the hips' left-right axis."""
    basis = _facing_basis(camera)
    left = posed.joint("upperleg01.L") - posed.joint("upperleg01.R")
    forward = np.cross(left, basis[:, 1])
    x, z = float(forward @ basis[:, 0]), float(forward @ basis[:, 2])
    if math.hypot(x, z) < 1e-9:
        raise InputError("posed body: its hips' left-right axis is along the image's up axis (no facing yaw)")
    return math.degrees(math.atan2(x, z))


def render_body(vertices: np.ndarray, faces: np.ndarray, camera: OrthographicCamera) -> tuple[np.ndarray, np.ndarray]:
    """Ray-cast a mesh into an orthographic camera's image.

    Returns ``mask`` (H, W) bool and ``normals`` (H, W, 3) float32: the unit normal of
    the first surface hit, in the camera frame (x right, y down, z away from the viewer:
    a surface facing the camera has n_z < 0), zero where no ray hits.
    """
    V = np.asarray(vertices, dtype=np.float64)
    origins, direction = camera.rays()
    z = camera.world_to_camera(V)[:, 2]
    back = max(0.0, -float(z.min())) + 0.1  # start in front of the whole mesh
    hits = MeshQuery(V, np.asarray(faces), origin=V.mean(0)).cast_rays(origins - back * direction, direction)
    mask = np.isfinite(hits.t).reshape(camera.height, camera.width)
    normals = np.where(mask.reshape(-1, 1), hits.normal.astype(np.float64) @ camera.R.T, 0.0)
    return mask, normals.reshape(camera.height, camera.width, 3).astype(np.float32)


def silhouette_iou(vertices: np.ndarray, faces: np.ndarray, camera: OrthographicCamera, mask: np.ndarray) -> float:
    """IoU of the mesh's ray-cast silhouette in ``camera`` with ``mask`` (H, W) bool."""
    mask = _check_mask(mask, camera)
    rendered, _ = render_body(vertices, faces, camera)
    union = np.logical_or(rendered, mask).sum()
    return float(np.logical_and(rendered, mask).sum() / union) if union else 0.0


def max_limit_excess(angles: np.ndarray) -> float:
    """The largest amount (degrees) by which an angle of ``angles`` (B_limit, 3) lies
    beyond :data:`recon.body.JOINT_LIMITS` (0 inside)."""
    lo, hi = _limit_arrays()
    angles = np.asarray(angles, dtype=np.float64)
    return float(np.max(np.maximum(lo - angles, 0.0) + np.maximum(angles - hi, 0.0)))


def _limit_arrays() -> tuple[np.ndarray, np.ndarray]:
    lims = np.array([JOINT_LIMITS[_joint_base(b)[0]] for b in _limit_bones()])  # (B, 3, 2)
    return lims[..., 0], lims[..., 1]


# --------------------------------------------------------------------------------------
# Result
# --------------------------------------------------------------------------------------


@dataclass(eq=False)
class BodyFit:
    """The result of :func:`fit_body`.

    ``phenotype`` and ``pose`` (with ``root``) and ``translation`` (3,) metres reproduce
    ``posed`` exactly: ``AnnyBody().pose(phenotype, pose, on_ground=False,
    translation=translation)``, in the camera's world frame. ``silhouette_iou``: IoU of
    ``posed``'s silhouette with the mask; ``max_limit_excess_deg``: the largest angle
    beyond ``JOINT_LIMITS``; ``seconds``: the fit's wall time; ``losses``: the final loss
    terms (name -> value; ``total`` included); ``start_yaw_deg``: the start kept (NaN
    for a start pose given to the fit), ``start``: its name (``"yaw 90"``, ``"given 0"``).
    """

    phenotype: Phenotype
    pose: Pose
    translation: np.ndarray
    posed: PosedBody
    silhouette_iou: float
    max_limit_excess_deg: float
    seconds: float
    losses: dict[str, float]
    start_yaw_deg: float = 0.0
    start: str = ""

    def angles(self) -> np.ndarray:
        """(B_limit, 3) anatomical angles (degrees) of :func:`limit_bones`."""
        return np.array([joint_angles(self.pose, b) for b in _limit_bones()])

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able dict (format :data:`FIT_FORMAT`)."""
        return {
            "format": FIT_FORMAT,
            "phenotype": self.phenotype.to_dict(),
            "pose": self.pose.to_dict(),
            "translation": [float(x) for x in self.translation],
            "silhouette_iou": float(self.silhouette_iou),
            "max_limit_excess_deg": float(self.max_limit_excess_deg),
            "seconds": float(self.seconds),
            "losses": {k: float(v) for k, v in self.losses.items()},
            # a given start has no yaw: null, as JSON has no NaN
            "start_yaw_deg": float(self.start_yaw_deg) if math.isfinite(self.start_yaw_deg) else None,
            "start": self.start,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], body: AnnyBody | None = None) -> "BodyFit":
        """Inverse of :meth:`to_dict`; ``posed`` is posed again (with ``body``, default
        :class:`AnnyBody()`)."""
        if not isinstance(data, Mapping):
            raise InputError(f"body fit: expected a mapping, got {type(data).__name__}")
        if data.get("format") != FIT_FORMAT:
            raise InputError(f"body fit: expected format {FIT_FORMAT!r}, got {data.get('format')!r}")
        missing = [k for k in ("phenotype", "pose", "translation") if k not in data]
        if missing:
            raise InputError(f"body fit: missing field(s) {missing}")
        phenotype = Phenotype.from_dict(data["phenotype"])
        pose = Pose.from_dict(data["pose"], name="fit")
        t = np.asarray(data["translation"], dtype=np.float64)
        if t.shape != (3,) or not np.all(np.isfinite(t)):
            raise InputError(f"body fit: translation: expected 3 finite numbers, got {data['translation']!r}")
        posed = (body or AnnyBody()).pose(phenotype, pose, on_ground=False, translation=t)
        return cls(
            phenotype=phenotype,
            pose=pose,
            translation=t,
            posed=posed,
            silhouette_iou=float(data.get("silhouette_iou", float("nan"))),
            max_limit_excess_deg=float(data.get("max_limit_excess_deg", float("nan"))),
            seconds=float(data.get("seconds", 0.0)),
            losses={str(k): float(v) for k, v in dict(data.get("losses", {})).items()},
            start_yaw_deg=float("nan") if data.get("start_yaw_deg", 0.0) is None else float(data.get("start_yaw_deg", 0.0)),
            start=str(data.get("start", "")),
        )

    def save_params(self, path: str | Path, *, force: bool = False) -> Path:
        """Write :meth:`to_dict` as JSON to ``path`` (``.json``); an existing file is
        refused (:class:`~recon.errors.OutputExistsError`) unless ``force``."""
        from recon.io import write_json

        return write_json(self.to_dict(), path, force=force)


def load_params(path: str | Path, body: AnnyBody | None = None) -> BodyFit:
    """Read a :meth:`BodyFit.save_params` file (``posed`` is posed again)."""
    import json

    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError as exc:
        raise InputError(f"body fit file {path} does not exist") from exc
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"body fit file {path}: expected JSON, could not read it ({exc})") from exc
    try:
        return BodyFit.from_dict(data, body)
    except InputError as exc:
        raise InputError(f"body fit file {path}: {exc}") from exc


@dataclass(eq=False)
class PosePrior:
    """A Gaussian over the anatomical angles of :func:`limit_bones`, from example poses
    (a training set's): ``mean`` (B_limit, 3) degrees and ``precision`` (3 B_limit,
    3 B_limit) per squared degree. :func:`fit_body` adds ``d^T P d / (3 B_limit)`` for
    the angles' offset ``d`` from the mean (weight ``FitConfig.prior_weight``): about 1
    for a pose like the examples, more for one unlike them."""

    mean: np.ndarray
    precision: np.ndarray
    count: int = 0

    def __post_init__(self) -> None:
        n = len(_limit_bones())
        self.mean = np.asarray(self.mean, np.float64)
        self.precision = np.asarray(self.precision, np.float64)
        if self.mean.shape != (n, 3) or self.precision.shape != (3 * n, 3 * n):
            raise InputError(f"pose prior: expected mean ({n}, 3) and precision ({3 * n}, {3 * n}), got "
                             f"{self.mean.shape} and {self.precision.shape}")
        if not (np.isfinite(self.mean).all() and np.isfinite(self.precision).all()):
            raise InputError("pose prior: expected finite mean and precision")

    @classmethod
    def from_poses(cls, poses: Sequence[Pose], floor_deg: float = 10.0) -> "PosePrior":
        """The prior of ``poses``: their mean angles and the inverse of their covariance
        plus ``floor_deg`` squared on the diagonal (few examples leave directions they never
        vary in; the floor keeps those from being forbidden)."""
        if len(poses) < 2:
            raise InputError(f"pose prior: expected at least 2 example poses, got {len(poses)}")
        if not floor_deg > 0:
            raise InputError(f"pose prior: floor_deg: expected > 0, got {floor_deg!r}")
        a = np.array([[joint_angles(p, b) for b in _limit_bones()] for p in poses]).reshape(len(poses), -1)
        cov = np.cov(a, rowvar=False) + floor_deg**2 * np.eye(a.shape[1])
        return cls(a.mean(0).reshape(-1, 3), np.linalg.inv(cov), len(poses))

    def energy(self, angles_deg: np.ndarray) -> float:
        """The prior's term (without weight) for angles (B_limit, 3) in degrees."""
        d = (np.asarray(angles_deg, np.float64) - self.mean).reshape(-1)
        return float(d @ self.precision @ d) / d.size

    def to_dict(self) -> dict[str, Any]:
        return {"bones": list(_limit_bones()), "mean_deg": self.mean.tolist(),
                "precision_per_deg2": self.precision.tolist(), "count": int(self.count)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "PosePrior":
        if not isinstance(data, Mapping) or list(data.get("bones", [])) != list(_limit_bones()):
            raise InputError(f"pose prior: expected a mapping over the bones {list(_limit_bones())}")
        try:
            return cls(np.asarray(data["mean_deg"], np.float64), np.asarray(data["precision_per_deg2"], np.float64),
                       int(data.get("count", 0)))
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"pose prior: expected mean_deg and precision_per_deg2 numbers ({exc})") from None


# --------------------------------------------------------------------------------------
# Fitting
# --------------------------------------------------------------------------------------


def _check_mask(mask: Any, camera: OrthographicCamera) -> np.ndarray:
    arr = np.asarray(mask)
    shape = (camera.height, camera.width)
    if arr.shape != shape:
        raise InputError(
            f"mask: expected shape (H, W) = {shape} of the camera's image, got {arr.shape}"
        )
    if arr.dtype != bool:
        if not np.issubdtype(arr.dtype, np.number) or not np.isin(arr, (0, 1)).all():
            raise InputError(f"mask: expected a boolean (or 0/1) array, got dtype {arr.dtype}")
        arr = arr.astype(bool)
    return arr


def _check_fit_bones(pose: Pose, what: str) -> None:
    extra = sorted(set(pose.rotations) - set(_limit_bones()) - {"root"})
    if extra:
        raise InputError(f"{what}: the fit poses only root and the bones of JOINT_LIMITS; it cannot keep {extra}")


def _check_inputs(mask, camera, normals, depth_center, cfg, init_pose, phenotype, starts=(), prior=None):
    if not isinstance(camera, OrthographicCamera):
        raise InputError(f"camera: expected an OrthographicCamera, got {type(camera).__name__}")
    mask = _check_mask(mask, camera)
    count = int(mask.sum())
    if count < 16:
        raise InputError(f"mask: expected a silhouette of at least 16 pixels, got {count}")
    if normals is not None:
        normals = np.asarray(normals)
        shape = (camera.height, camera.width, 3)
        if normals.shape != shape:
            raise InputError(f"normals: expected shape (H, W, 3) = {shape} like the camera's image, got {normals.shape}")
        if not np.issubdtype(normals.dtype, np.number) or not np.isfinite(normals).all():
            raise InputError("normals: expected finite numbers (unit normals, zero off the subject)")
        normals = normals.astype(np.float64)
    if depth_center is None:
        depth_center = camera.width / camera.scale
    if not (is_number(depth_center) and math.isfinite(depth_center)):
        raise InputError(f"depth_center: expected a finite camera depth in metres, got {depth_center!r}")
    if not isinstance(cfg, FitConfig):
        raise InputError(f"cfg: expected a FitConfig, got {type(cfg).__name__}")
    cfg.validate()
    if init_pose is not None:
        if not isinstance(init_pose, Pose):
            raise InputError(f"init_pose: expected a recon.body.Pose, got {type(init_pose).__name__}")
        _check_fit_bones(init_pose, "init_pose")
    starts = list(starts)
    for i, start in enumerate(starts):
        if not isinstance(start, Pose) or "root" not in start.rotations:
            raise InputError(f"starts[{i}]: expected a recon.body.Pose with a root rotation")
        _check_fit_bones(start, f"starts[{i}]")
    if prior is not None and not isinstance(prior, PosePrior):
        raise InputError(f"prior: expected a recon.bodyfit.PosePrior, got {type(prior).__name__}")
    if phenotype is not None and not isinstance(phenotype, Phenotype):
        raise InputError(f"phenotype: expected a recon.body.Phenotype, got {type(phenotype).__name__}")
    return mask, normals, float(depth_center), starts


class _Problem:
    """The image-side data of one fit, as torch tensors, and the loss of a parameter set."""

    def __init__(self, model, mask, camera, normals, depth_center, cfg, phen_init, body_vertices, faces,
                 prior=None):
        torch = _torch()
        from scipy.ndimage import distance_transform_edt

        self.torch, self.model, self.cfg = torch, model, cfg
        dt = torch.float64
        self.dt = dt
        self.camera = camera
        self.H, self.W = mask.shape
        self.cm_per_px = 100.0 / camera.scale
        self.R = torch.as_tensor(camera.R, dtype=dt)
        self.t_cam = torch.as_tensor(camera.t, dtype=dt)
        self.center = torch.as_tensor([camera.cx, camera.cy], dtype=dt)
        self.scale = float(camera.scale)
        self.depth_center = depth_center
        outside_px = distance_transform_edt(~mask)
        self.outside_dt = torch.as_tensor(outside_px, dtype=dt)[None, None]
        rng = np.random.default_rng(cfg.seed)
        rows, cols = np.nonzero(mask)
        pick = rng.choice(len(rows), size=min(cfg.mask_samples, len(rows)), replace=False)
        self.samples_np = np.stack([cols[pick] + 0.5, rows[pick] + 0.5], 1)
        self.samples = torch.as_tensor(self.samples_np, dtype=dt)
        self.normals = None
        if normals is not None:
            self.normals = torch.as_tensor(normals, dtype=dt).permute(2, 0, 1)[None]
            self.normal_valid = np.linalg.norm(normals, axis=2) > 0.5
        self.body_vertices = torch.as_tensor(body_vertices)
        self.loss_vertices = torch.as_tensor(body_vertices[:: cfg.vertex_stride])
        self.faces = torch.as_tensor(np.array(faces))
        self.phen_init = phen_init
        lo, hi = _limit_arrays()
        self.lo, self.hi = torch.as_tensor(lo, dtype=dt), torch.as_tensor(hi, dtype=dt)
        self.cell_px = max(1.0, 0.02 * self.scale)  # z-buffer cells of ~2 cm
        self.prior = None
        if prior is not None:
            self.prior = (torch.as_tensor(prior.mean.reshape(-1), dtype=dt), torch.as_tensor(prior.precision, dtype=dt))

    def _sample(self, image, uv):
        """Bilinear lookup of ``image`` (1, C, H, W) at pixel coordinates ``uv`` (N, 2)."""
        F = self.torch.nn.functional
        grid = (uv / self.torch.as_tensor([self.W, self.H], dtype=self.dt)) * 2.0 - 1.0
        out = F.grid_sample(image, grid[None, None], mode="bilinear", padding_mode="border", align_corners=False)
        return out[0, :, 0].T  # (N, C)

    def pose(self, params, phenotype_values):
        """World vertices (V, 3), joints (J, 3) and the translation used (3,)."""
        torch = self.torch
        root = _rotvec_matrix(params["root"] * _ROOT_UNIT_RAD) @ params["root_init"]
        t_plane = params["t_init"] + params["trans"] * _TRANSLATION_UNIT_M
        V, J = _pose_matrix(self.model, params["angles"] * _ANGLE_UNIT_DEG, root, t_plane, phenotype_values)
        # hold the depth centre (orthographic depth is unobservable; not differentiated)
        with torch.no_grad():
            z = V[self.body_vertices] @ self.R[2] + self.t_cam[2]
            dz = self.depth_center - 0.5 * float(z.min() + z.max())
        shift = self.R[2] * dz
        return V + shift, J + shift, t_plane + shift

    def phenotype_values(self, params):
        values = dict(self.phen_init)
        if "logits" in params:
            for i, name in enumerate(FIT_PHENOTYPE_NAMES):
                values[name] = self.torch.sigmoid(params["logits"][i] * _LOGIT_UNIT)
        return values

    def losses(self, params):
        from scipy.spatial import cKDTree

        torch, cfg = self.torch, self.cfg
        phen = self.phenotype_values(params)
        V, J, t = self.pose(params, phen)
        xc = V @ self.R.T + self.t_cam
        uv_all = xc[:, :2] * self.scale + self.center
        uv = uv_all[self.loss_vertices]
        out: dict[str, Any] = {}
        # (a) outside the mask (cm), including the distance beyond the image border
        beyond = (torch.relu(-uv[:, 0]) + torch.relu(uv[:, 0] - self.W)
                  + torch.relu(-uv[:, 1]) + torch.relu(uv[:, 1] - self.H))
        out["outside"] = ((self._sample(self.outside_dt, uv)[:, 0] + beyond) * self.cm_per_px).mean()
        # (b) coverage: each sampled mask pixel to its nearest projected vertex, robust
        with torch.no_grad():
            nearest = torch.as_tensor(cKDTree(uv.numpy()).query(self.samples_np)[1])
        d2 = ((self.samples - uv[nearest]) ** 2).sum(1) * self.cm_per_px**2
        s2 = cfg.coverage_scale_cm**2
        out["coverage"] = (s2 * d2 / (d2 + s2)).mean() / cfg.coverage_scale_cm
        # (c) normals at the vertices the z-buffer sees
        if self.normals is not None:
            out["normals"] = self._normal_loss(V, xc, uv_all)
        # (d) priors
        angles = params["angles"] * _ANGLE_UNIT_DEG
        excess = torch.relu(self.lo - angles) + torch.relu(angles - self.hi)
        out["limits"] = ((excess / 10.0) ** 2).sum()
        out["neutral"] = ((angles / 90.0) ** 2).sum()
        if self.prior is not None:
            d = angles.reshape(-1) - self.prior[0]
            out["prior"] = d @ self.prior[1] @ d / d.numel()
        if "logits" in params:
            p = torch.stack([phen[n] for n in FIT_PHENOTYPE_NAMES])
            p0 = torch.as_tensor([self.phen_init[n] for n in FIT_PHENOTYPE_NAMES], dtype=self.dt)
            out["phenotype"] = ((p - p0) ** 2).sum()
        weights = {"outside": cfg.outside_weight, "coverage": cfg.coverage_weight, "normals": cfg.normal_weight,
                   "limits": cfg.limit_weight, "neutral": cfg.neutral_weight, "phenotype": cfg.phenotype_weight,
                   "prior": cfg.prior_weight}
        out["total"] = sum(weights[k] * v for k, v in out.items())
        return out, (V, J, t, phen)

    def _normal_loss(self, V, xc, uv_all):
        torch = self.torch
        F = self.faces
        fn = torch.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]], dim=1)
        vn = torch.zeros_like(V).index_add_(0, F.reshape(-1), fn.repeat_interleave(3, 0))
        vn = vn / (vn.norm(dim=1, keepdim=True) + 1e-12)
        n_cam = vn @ self.R.T
        with torch.no_grad():
            # a z-buffer over all body vertices in ~2 cm cells: the nearest depth per cell,
            # a vertex counts as seen within 2 cm of it (the cells leave no gaps to see through)
            bv = self.body_vertices.numpy()
            uvn = uv_all[self.body_vertices].numpy()
            zc = xc[self.body_vertices, 2].numpy()
            cu = np.floor(uvn[:, 0] / self.cell_px).astype(np.int64)
            cv = np.floor(uvn[:, 1] / self.cell_px).astype(np.int64)
            nu = int(math.ceil(self.W / self.cell_px)) + 1
            inside = (uvn[:, 0] >= 0) & (uvn[:, 0] < self.W) & (uvn[:, 1] >= 0) & (uvn[:, 1] < self.H)
            key = np.where(inside, cv * nu + cu, -1)
            zbuf = np.full(int(key.max()) + 2, np.inf)
            np.minimum.at(zbuf, key[inside], zc[inside])
            seen = inside & (zc <= zbuf[key] + 0.02) & (n_cam[self.body_vertices, 2].numpy() < 0)
            px = np.clip(uvn.astype(np.int64), 0, [self.W - 1, self.H - 1])
            seen &= self.normal_valid[px[:, 1], px[:, 0]]
            sel = bv[seen][:: self.cfg.vertex_stride]
        if len(sel) == 0:
            return torch.zeros((), dtype=self.dt)
        sel = torch.as_tensor(sel)
        target = self._sample(self.normals, uv_all[sel])
        target = target / (target.norm(dim=1, keepdim=True) + 1e-12)
        return (1.0 - (n_cam[sel] * target).sum(1)).mean()


def _logit(p: float) -> float:
    p = min(max(p, 0.02), 0.98)
    return math.log(p / (1.0 - p))


def _initial_height(model, phen: dict[str, float], target_m: float) -> float:
    """The ``height`` parameter whose neutral body spans ``target_m`` along the image's up."""
    torch = _torch()
    grid = np.linspace(0.0, 1.0, 5)
    ext = []
    C = torch.tensor(np.array(ANNY_TO_WORLD), dtype=model.dtype)
    with torch.no_grad():
        for h in grid:
            out = model(phenotype_kwargs={**phen, "height": float(h)})
            y = (out["vertices"][0] @ C.T).numpy()[:, 1]
            ext.append(float(y.max() - y.min()))
    return float(np.interp(target_m, ext, grid))


def fit_body(
    mask: np.ndarray,
    camera: OrthographicCamera,
    *,
    normals: np.ndarray | None = None,
    depth_center: float | None = None,
    cfg: FitConfig = FitConfig(),
    init_pose: Pose | None = None,
    phenotype: Phenotype | None = None,
    starts: Sequence[Pose] = (),
    prior: PosePrior | None = None,
) -> BodyFit:
    """Fit anny to one image's silhouette ``mask`` (H, W) bool and, optionally, its front
    ``normals`` (H, W, 3) (unit normals in the camera frame, n_z < 0 facing the camera,
    zero off the subject), seen by the orthographic ``camera``.

    ``depth_center``: the camera depth (m) of the body's depth centre (default
    ``camera.width / camera.scale``, the turntable convention). ``init_pose``: starting
    angles (only root and the bones of ``JOINT_LIMITS``; a ``root`` in it replaces the
    start yaws). ``starts``: further start poses tried beside the start yaws (each with
    its ``root``, world axes, and only the bones of ``JOINT_LIMITS``; e.g. a regressor's
    estimate). ``phenotype``: the starting (and, without ``cfg.fit_phenotype``, fixed)
    phenotype; default: anny's default adult with its height set from the mask's
    vertical extent. ``prior``: a :class:`PosePrior` of the angles (weight
    ``cfg.prior_weight``). See the module docstring for the losses. A low
    :attr:`BodyFit.silhouette_iou` flags an input the body cannot explain.
    """
    t0 = time.perf_counter()
    mask, normals, depth_center, starts = _check_inputs(mask, camera, normals, depth_center, cfg, init_pose,
                                                        phenotype, starts, prior)
    torch = _torch()
    body = AnnyBody()
    model = body.model
    faces = body.faces
    _, labels = face_components(faces, int(faces.max()) + 1)
    main = np.bincount(labels).argmax()
    body_vertices = np.unique(faces[labels == main])  # the skin, not the eyeballs or the tongue

    # ---- the start: upright along the image's up, facing the viewer, placed on the mask's box ----
    rows, cols = np.nonzero(mask)
    root_base = _facing_basis(camera)
    phen0 = (phenotype or Phenotype()).to_dict()
    if phenotype is None:
        target = (rows.max() - rows.min() + 1) / camera.scale
        phen0["height"] = _initial_height(model, phen0, target)
    angles0 = np.zeros((len(_limit_bones()), 3))
    # (name, yaw or NaN, root matrix, angles (B_limit, 3) degrees) of each start
    candidates: list[tuple[str, float, np.ndarray, np.ndarray]]
    if init_pose is not None:
        angles0 = np.array([joint_angles(init_pose, b) for b in _limit_bones()])
    if init_pose is not None and "root" in init_pose.rotations:
        candidates = [("given", float("nan"), init_pose.matrix("root"), angles0)]
    else:
        candidates = []
        for yaw in cfg.start_yaws_deg:
            a = math.radians(yaw)
            ry = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
            candidates.append((f"yaw {yaw:g}", float(yaw), root_base @ ry, angles0))
    for i, start in enumerate(starts):
        candidates.append((f"given {i}", float("nan"), start.matrix("root"),
                           np.array([joint_angles(start, b) for b in _limit_bones()])))
    if not candidates:
        raise InputError("fit_body: no start (FitConfig.start_yaws_deg is empty and no starts or init_pose root "
                         "were given)")

    problem = _Problem(model, mask, camera, normals, depth_center, cfg,
                       {k: float(v) for k, v in phen0.items()}, body_vertices, faces, prior)
    mask_center_px = np.array([(cols.min() + cols.max() + 1) / 2, (rows.min() + rows.max() + 1) / 2])

    def make_params(root_init: np.ndarray, angles0: np.ndarray) -> dict[str, Any]:
        dt = torch.float64
        with torch.no_grad():
            V, _ = _pose_matrix(model, torch.as_tensor(angles0, dtype=dt), torch.as_tensor(root_init, dtype=dt),
                                torch.zeros(3, dtype=dt), phen0)
            uv, _ = camera.project(V[body_vertices].numpy())
        box_center = 0.5 * (uv.min(0) + uv.max(0))
        shift = (mask_center_px - box_center) / camera.scale
        t_init = camera.R[0] * shift[0] + camera.R[1] * shift[1]
        params = {
            "angles": torch.as_tensor(angles0 / _ANGLE_UNIT_DEG, dtype=dt).requires_grad_(True),
            "root": torch.zeros(3, dtype=dt, requires_grad=True),
            "trans": torch.zeros(3, dtype=dt, requires_grad=True),
            "root_init": torch.as_tensor(root_init, dtype=dt),
            "t_init": torch.as_tensor(t_init, dtype=dt),
        }
        if cfg.fit_phenotype:
            logits = [_logit(phen0[n]) / _LOGIT_UNIT for n in FIT_PHENOTYPE_NAMES]
            params["logits"] = torch.as_tensor(logits, dtype=dt).requires_grad_(True)
        return params

    def run(params, optimizer, steps, decay=False):
        for i in range(steps):
            if decay:  # cosine decay to 10 %: the last steps settle instead of jittering
                frac = i / max(1, steps - 1)
                for g in optimizer.param_groups:
                    g["lr"] = g["base_lr"] * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * frac)))
            optimizer.zero_grad()
            losses, _ = problem.losses(params)
            losses["total"].backward()
            optimizer.step()

    def make_optimizer(params):
        groups = [{"params": [params["angles"], params["root"], params["trans"]]}]
        if "logits" in params:
            groups.append({"params": [params["logits"]]})
        opt = torch.optim.Adam(groups, lr=cfg.learning_rate)
        for g in opt.param_groups:
            g["base_lr"] = g["lr"]
        return opt

    best = None
    for name, yaw, root_init, start_angles in candidates:
        params = make_params(root_init, start_angles)
        opt = make_optimizer(params)
        # the placement and the shape first: limbs bend to fit a body that is in place
        params["angles"].requires_grad_(False)
        run(params, opt, cfg.global_iterations)
        params["angles"].requires_grad_(True)
        run(params, opt, cfg.start_iterations)
        with torch.no_grad():
            parts = problem.losses(params)[0]
            # the start is chosen without the normal term: a predicted normal map of
            # clothing tends to match a body's flatter back better than its front, which
            # turns the body around
            loss = float(parts["total"]) - cfg.normal_weight * float(parts.get("normals", 0.0))
        if best is None or loss < best[0]:
            best = (loss, name, yaw, params, opt)
    _, name, yaw, params, opt = best
    run(params, opt, cfg.iterations, decay=True)

    with torch.no_grad():
        final, (V, J, t, phen) = problem.losses(params)
        root = _rotvec_matrix(params["root"] * _ROOT_UNIT_RAD) @ params["root_init"]
        angles = (params["angles"] * _ANGLE_UNIT_DEG).numpy().copy()
    phen_dict = {k: float(v) for k, v in phen.items()}
    fit_phen = Phenotype.from_dict(phen_dict, adult_only=phenotype.adult_only if phenotype else True)
    pose = pose_from_angles(angles, _matrix_to_rotvec(root.numpy()))
    translation = t.numpy().astype(np.float64).copy()
    posed = body.pose(fit_phen, pose, on_ground=False, translation=translation)
    iou = silhouette_iou(posed.vertices, posed.faces, camera, mask)
    return BodyFit(
        phenotype=fit_phen,
        pose=pose,
        translation=translation,
        posed=posed,
        silhouette_iou=iou,
        max_limit_excess_deg=max_limit_excess(angles),
        seconds=time.perf_counter() - t0,
        losses={k: float(v) for k, v in final.items()},
        start_yaw_deg=yaw,
        start=name,
    )

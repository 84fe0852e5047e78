"""A body estimate from one image: a small CNN that regresses anny's pose and phenotype
from the person's crop, the start of the body fit (:func:`recon.bodyfit.fit_body`).

:class:`BodyRegressor` reads the crop (the RGB inside the mask, and the mask: the square
around the mask's box, :func:`person_crop`) and predicts

* the anatomical angles (degrees) of :func:`recon.bodyfit.limit_bones`;
* the root's rotation in the camera's *facing basis* (:func:`facing_basis`: x the
  image's right, y its up, z toward the viewer), as the 6-D representation of Zhou et
  al. (CVPR 2019): the first two columns, orthonormalised;
* the phenotype parameters of :data:`recon.bodyfit.FIT_PHENOTYPE_NAMES`, each in [0, 1].

None of these depends on where the person stands in the image or how large the crop
is (an orthographic view), so the crop is the only input; placement and depth are the
fit's. :meth:`BodyEstimate.pose` turns an estimate into a :class:`recon.body.Pose` in a
camera's world frame, a start for the fit.

Trained on the toolkit's own renders, whose bodies are known (``recon train
body-regressor``, :mod:`pifu.body_regressor_training`); the model file also carries the
:class:`recon.bodyfit.PosePrior` of its training poses. Shipped as
``pifu/weights/body_regressor.safetensors``.

Shapes: network input (B, 4, S, S) (RGB in [-1, 1] zeroed off the mask, then the mask
in {-1, 1}); output (B, 3 B_limit + 6 + P).
"""

from __future__ import annotations

import functools
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from recon.checks import check_int
from recon.errors import InputError

__all__ = ["BodyRegressorConfig", "BodyRegressor", "BodyEstimate", "person_crop", "facing_basis", "rotation_6d",
           "rotation_from_6d", "pose_labels", "mirror_labels", "predict_body", "save_regressor", "load_regressor",
           "shipped_regressor", "REGRESSOR_FORMAT", "SHIPPED_REGRESSOR", "ANGLE_UNIT_DEG"]

REGRESSOR_FORMAT = "recon-body-regressor/1"
SHIPPED_REGRESSOR = Path(__file__).parent / "weights" / "body_regressor.safetensors"
#: The network's angle outputs are in units of this many degrees (outputs of order 1).
ANGLE_UNIT_DEG = 30.0
_MIRROR = np.diag([-1.0, 1.0, 1.0])


def _bones() -> list[str]:
    from recon.bodyfit import limit_bones

    return limit_bones()


def _phenotype_names() -> tuple[str, ...]:
    from recon.bodyfit import FIT_PHENOTYPE_NAMES

    return FIT_PHENOTYPE_NAMES


@dataclass
class BodyRegressorConfig:
    """A small CNN regressor of anny's pose and phenotype."""

    input_side: int = field(default=128, metadata={"help": "the crop's side (pixels) the network sees"})
    base_channels: int = field(default=16, metadata={"help": "channels of the first stage (doubled per stage)"})
    stages: int = field(default=5, metadata={"help": "stride-2 convolution stages"})
    max_channels: int = field(default=128, metadata={"help": "cap on the doubled channels"})
    hidden: int = field(default=256, metadata={"help": "width of the hidden layer of the head"})

    def validate(self) -> None:
        for name in ("input_side", "base_channels", "stages", "max_channels", "hidden"):
            check_int(f"BodyRegressorConfig.{name}", getattr(self, name), minimum=1)
        if self.input_side % 2 ** self.stages:
            raise InputError(f"BodyRegressorConfig.input_side: expected a multiple of 2 ** stages = "
                             f"{2 ** self.stages}, got {self.input_side}")

    @property
    def outputs(self) -> int:
        return 3 * len(_bones()) + 6 + len(_phenotype_names())


class BodyRegressor(nn.Module):
    """Strided 3×3 convolutions with batch norm and ReLU, global average pooling, and an
    MLP head giving angles (in :data:`ANGLE_UNIT_DEG`), the root's 6-D rotation and
    phenotype logits."""

    def __init__(self, cfg: BodyRegressorConfig) -> None:
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        layers, c_in = [], 4
        for i in range(cfg.stages):
            c = min(cfg.max_channels, cfg.base_channels * 2**i)
            layers += [nn.Conv2d(c_in, c, 3, stride=2, padding=1, bias=False), nn.BatchNorm2d(c), nn.ReLU(True),
                       nn.Conv2d(c, c, 3, padding=1, bias=False), nn.BatchNorm2d(c), nn.ReLU(True)]
            c_in = c
        self.trunk = nn.Sequential(*layers)
        self.head = nn.Sequential(nn.Linear(c_in, cfg.hidden), nn.ReLU(True), nn.Linear(cfg.hidden, cfg.outputs))

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """``angles`` (B, B_limit, 3) in :data:`ANGLE_UNIT_DEG`, ``root6`` (B, 6), ``phenotype`` (B, P) in [0, 1]."""
        S = self.cfg.input_side
        if x.ndim != 4 or x.shape[1] != 4 or x.shape[2:] != (S, S):
            raise InputError(f"body regressor input: expected (B, 4, {S}, {S}), got {tuple(x.shape)}")
        out = self.head(self.trunk(x).mean((2, 3)))
        nb = len(_bones())
        return {"angles": out[:, : 3 * nb].reshape(-1, nb, 3), "root6": out[:, 3 * nb : 3 * nb + 6],
                "phenotype": torch.sigmoid(out[:, 3 * nb + 6 :])}


def person_crop(rgb: np.ndarray, mask: np.ndarray, side: int, margin: float = 0.1) -> torch.Tensor:
    """The network's input (4, side, side) for one person: the square around the mask's
    box (``margin`` of its longer side added all round), ``rgb`` (H, W, 3) in [0, 1]
    zeroed off the mask and mapped to [-1, 1], then the mask. A mirrored image gives the
    mirrored crop."""
    import cv2

    mask = np.asarray(mask, bool)
    rgb = np.asarray(rgb, np.float32)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.shape[:2] != mask.shape:
        raise InputError(f"body regressor input: expected rgb (H, W, 3) and mask (H, W) of one size, got "
                         f"{rgb.shape} and {mask.shape}")
    rows, cols = np.nonzero(mask)
    if len(rows) == 0:
        raise InputError("body regressor input: the mask is empty (expected the person's pixels)")
    half = 0.5 * max(rows.max() - rows.min() + 1, cols.max() - cols.min() + 1) * (1 + 2 * margin)
    scale = side / (2 * half)
    image = rgb * mask[..., None]
    fmask = mask.astype(np.float32)
    if scale < 0.5:  # a large photo: area-average first, so the warp below does not alias
        f = 2 * scale
        size = (max(1, round(mask.shape[1] * f)), max(1, round(mask.shape[0] * f)))
        fx, fy = size[0] / mask.shape[1], size[1] / mask.shape[0]
        image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
        fmask = cv2.resize(fmask, size, interpolation=cv2.INTER_AREA)
        rows, cols, scale = (rows + 0.5) * fy - 0.5, (cols + 0.5) * fx - 0.5, scale / f
    # pixel centres at integer coordinates (OpenCV's): the box's centre goes to the crop's
    cy, cx = (rows.min() + rows.max()) / 2, (cols.min() + cols.max()) / 2
    c = (side - 1) / 2
    m = np.array([[scale, 0, c - scale * cx], [0, scale, c - scale * cy]], np.float32)
    crop = cv2.warpAffine(image, m, (side, side), flags=cv2.INTER_LINEAR, borderValue=0)
    mcrop = cv2.warpAffine(fmask, m, (side, side), flags=cv2.INTER_LINEAR, borderValue=0)
    out = np.concatenate([crop.transpose(2, 0, 1) * 2 - 1, (mcrop > 0.5)[None] * 2.0 - 1], 0)
    return torch.from_numpy(np.ascontiguousarray(out, np.float32))


def facing_basis(camera) -> np.ndarray:
    """(3, 3) world columns of ``camera``'s facing basis (:func:`recon.bodyfit.fit_body`'s
    start frame): the image's right, its up, the horizontal direction toward the viewer."""
    from recon.bodyfit import _facing_basis

    return _facing_basis(camera)


def rotation_6d(matrix: np.ndarray) -> np.ndarray:
    """(6,) the first two columns of a rotation matrix (3, 3)."""
    m = np.asarray(matrix, np.float64)
    return np.concatenate([m[:, 0], m[:, 1]])


def rotation_from_6d(six: torch.Tensor) -> torch.Tensor:
    """(B, 3, 3) rotation matrices from (B, 6) by Gram-Schmidt (the columns a, b, a × b)."""
    a, b = six[:, :3], six[:, 3:]
    a = a / (a.norm(dim=1, keepdim=True) + 1e-9)
    b = b - (a * b).sum(1, keepdim=True) * a
    b = b / (b.norm(dim=1, keepdim=True) + 1e-9)
    return torch.stack([a, b, torch.cross(a, b, dim=1)], dim=2)


def pose_labels(pose, phenotype: dict, camera) -> dict[str, np.ndarray]:
    """A view's targets: ``angles`` (B_limit, 3) degrees, ``root6`` (6,) of the root in
    the camera's facing basis, ``phenotype`` (P,)."""
    from recon.body import joint_angles

    root = facing_basis(camera).T @ pose.matrix("root")
    return {"angles": np.array([joint_angles(pose, b) for b in _bones()]), "root6": rotation_6d(root),
            "phenotype": np.array([float(phenotype[n]) for n in _phenotype_names()])}


def _mirror_bone(bone: str) -> str:
    if bone.endswith(".L"):
        return bone[:-2] + ".R"
    if bone.endswith(".R"):
        return bone[:-2] + ".L"
    return bone


def mirror_labels(pose) -> tuple[object, np.ndarray]:
    """The pose of the mirror image (the body mirrored left to right; left and right
    bones swapped) and the map of root rotations ``X -> M X M`` (``M = diag(-1, 1, 1)``)
    it implies in a facing basis: ``(mirrored pose, M)``."""
    from recon.body import Pose

    rot = {_mirror_bone(b): _MIRROR @ pose.matrix(b) @ _MIRROR for b in pose.rotations}
    return Pose(rot, name=f"{pose.name} mirrored"), _MIRROR


@dataclass
class BodyEstimate:
    """One image's estimate: ``angles_deg`` (B_limit, 3), ``root_facing`` (3, 3) (the
    root in the camera's facing basis), ``phenotype`` (name -> [0, 1])."""

    angles_deg: np.ndarray
    root_facing: np.ndarray
    phenotype: dict

    def pose(self, camera):
        """The :class:`recon.body.Pose` (root and the bones of ``JOINT_LIMITS``) in the
        world frame of ``camera``."""
        from recon.body import _matrix_to_rotvec
        from recon.bodyfit import pose_from_angles

        root = facing_basis(camera) @ self.root_facing
        return pose_from_angles(self.angles_deg, _matrix_to_rotvec(root))


@torch.no_grad()
def predict_body(net: BodyRegressor, rgb: np.ndarray, mask: np.ndarray) -> BodyEstimate:
    """The estimate of one person (``rgb`` (H, W, 3) in [0, 1], ``mask`` (H, W))."""
    device = next(net.parameters()).device
    x = person_crop(rgb, mask, net.cfg.input_side)[None].to(device)
    out = net.eval()(x)
    root = rotation_from_6d(out["root6"].double())[0].cpu().numpy()
    angles = out["angles"][0].double().cpu().numpy() * ANGLE_UNIT_DEG
    phen = dict(zip(_phenotype_names(), (float(v) for v in out["phenotype"][0])))
    return BodyEstimate(angles, root, phen)


def save_regressor(path: Path, net: BodyRegressor, prior=None, info: dict | None = None) -> Path:
    """Write the regressor atomically (:mod:`recon.modelfile`): weights, config, the
    :class:`recon.bodyfit.PosePrior` of its training poses, ``info``."""
    from recon.modelfile import write_model_file

    records = {"config": asdict(net.cfg), "info": info or {}}
    if prior is not None:
        records["pose_prior"] = prior.to_dict()
    return write_model_file(path, net, REGRESSOR_FORMAT, records)


def load_regressor(path: Path, device: str | torch.device = "cpu"):
    """``(regressor in eval mode, PosePrior or None, info)`` from a file :func:`save_regressor` wrote."""
    from recon.bodyfit import PosePrior
    from recon.modelfile import load_weights, read_model_file

    file = read_model_file(path, REGRESSOR_FORMAT, ("config",), what="body regressor",
                           expected="model.safetensors as `recon train body-regressor` writes it")
    cfg = file.config(BodyRegressorConfig)
    net = load_weights(lambda: BodyRegressor(cfg), file, device)
    prior = None
    if "pose_prior" in file.records:
        try:
            prior = PosePrior.from_dict(file.records["pose_prior"])
        except InputError as exc:
            raise InputError(f"body regressor {path}: {exc}") from None
    return net, prior, dict(file.records.get("info", {}))


@functools.lru_cache(maxsize=2)
def shipped_regressor(path: Path | None = None):
    """``(regressor, prior)``: the shipped one (or the one at ``path``), loaded once per process."""
    path = Path(path) if path is not None else SHIPPED_REGRESSOR
    if path == SHIPPED_REGRESSOR and not path.is_file():
        raise InputError(f"body regressor {path}: the shipped weights are missing from this checkout "
                         "(expected the file `recon train body-regressor` writes)")
    net, prior, _ = load_regressor(path)
    return net, prior

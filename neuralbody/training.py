"""Training Neural Body on one subject's multi-view video, on the shared trainer.

``recon video train VIDEO -o RUN`` (or ``recon train neuralbody``): every step takes
one frame (rays from all of its training views; the sparse CNN runs once for it),
samples each ray between its entry and exit of the body's box, evaluates only the
samples where the person can be (``--region``, :mod:`neuralbody.region`: near the
posed body or inside the training views' visual hull; the rest are empty), composites
them over a black background and fits the masked image (colour MSE), the mask (opacity
MSE, ``--mask-loss-weight``) and opaque-or-empty rays (opacity entropy,
``--opacity-entropy-weight``, 0.01 by default; 0 turns it off). With ``--geometry sdf`` the network predicts a signed
distance (VolSDF's density of it is rendered) and an eikonal loss keeps it a distance
(``--eikonal-weight``). Loop, run folder, resume and DDP are :mod:`recon.train`'s.
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Literal, Optional

import torch
from torch.profiler import record_function

from recon.errors import InputError
from recon.train.config import TrainerConfig

from .data import RayConfig
from .region import REGION_KINDS, RegionKind

__all__ = ["TrainConfig", "NeuralBodyTask", "train", "render_rays", "training_views", "binary_entropy", "main"]


@dataclass
class TrainConfig:
    """Train a Neural Body model on a multi-view video (ZJU-MoCap layout)."""

    data: Path = field(metadata={"help": "the video (ZJU-MoCap layout, e.g. recon synth video)", "positional": True,
                                 "metavar": "VIDEO"})
    # one frame a step, as Neural Body trains on one image a step
    trainer: TrainerConfig = field(metadata={"group": "run", "defaults": {"batch_size": 1}})
    config: Literal["cpu", "paper"] = field(default="cpu", metadata={"help": "named model config"})
    geometry: Literal["density", "sdf"] = field(
        default="density",
        metadata={"help": "the geometry head: a density (Neural Body's) or a signed distance rendered through "
                          "VolSDF's Laplace density (sdf; meshed at its zero level, with an eikonal loss)"})
    frames: tuple[int, ...] = field(default=(), metadata={"help": "frames to train on (default: every frame)"})
    views: tuple[int, ...] = field(
        default=(), metadata={"help": "training cameras (default: splits.json's train_views, else every camera)"})
    samples_per_ray: int = field(default=64, metadata={"help": "stratified samples per ray inside the body's box"})
    region: RegionKind = field(
        default="band+hull",
        metadata={"help": "samples the network evaluates: near the body or inside the training views' visual hull "
                          "(band+hull), near the body only (band), or all (box: Neural Body's); the rest are empty"})
    band_m: float = field(default=0.1, metadata={"help": "the band's reach (m) around the posed body"})
    hull_dilate_px: int = field(default=3, metadata={"help": "grow the training masks by this many pixels for the hull"})
    lr: float = field(default=5e-4, metadata={"help": "Adam learning rate"})
    lr_final_fraction: float = field(
        default=0.1, metadata={"help": "the rate decays exponentially to this fraction of --lr over the run"})
    mask_loss_weight: float = field(default=0.1, metadata={"help": "weight of the opacity-vs-mask MSE (0: off)"})
    opacity_entropy_weight: float = field(
        default=0.01, metadata={"help": "weight of the rays' opacity binary entropy, which favours opaque or empty "
                                        "rays (0: off; 0.01 took the benchmark's Chamfer from 1.39 to 1.1 cm)"})
    eikonal_weight: float = field(
        default=0.1, metadata={"help": "sdf: weight of the eikonal loss (|grad d| - 1)^2 (0: off)"})
    eikonal_points: int = field(
        default=1024, metadata={"help": "sdf: evaluated samples a step whose distance gradient is penalised"})
    eikonal_step_m: float = field(
        default=0.005, metadata={"help": "sdf: step (m) of the central differences that give the gradient"})
    rays: RayConfig = field(default_factory=RayConfig, metadata={"group": "rays"})

    def validate(self) -> None:
        self.trainer.validate()
        if self.samples_per_ray < 2 or not self.band_m > 0 or not self.lr > 0 or not 0 < self.lr_final_fraction <= 1:
            raise InputError(f"samples_per_ray >= 2, band_m > 0, lr > 0 and lr_final_fraction in (0, 1]: got "
                             f"{self.samples_per_ray}, {self.band_m}, {self.lr}, {self.lr_final_fraction}")
        if self.geometry not in ("density", "sdf"):
            raise InputError(f"geometry: expected density or sdf, got {self.geometry!r}")
        if not isinstance(self.eikonal_points, int) or self.eikonal_points < 1 or not self.eikonal_step_m > 0:
            raise InputError(f"eikonal_points >= 1 and eikonal_step_m > 0: got {self.eikonal_points!r} and "
                             f"{self.eikonal_step_m}")
        for name in ("mask_loss_weight", "opacity_entropy_weight", "eikonal_weight"):
            if not getattr(self, name) >= 0:
                raise InputError(f"{name}: expected a weight >= 0, got {getattr(self, name)}")
        if self.region not in REGION_KINDS:
            raise InputError(f"region: expected one of {list(REGION_KINDS)}, got {self.region!r}")
        if not isinstance(self.hull_dilate_px, int) or self.hull_dilate_px < 0:
            raise InputError(f"hull_dilate_px: expected pixels >= 0, got {self.hull_dilate_px!r}")
        self.rays.validate()

    def main(self) -> int:
        train(self)
        return 0


def training_views(cfg, root: Path) -> Optional[list[int]]:
    """``cfg.views``, else the video's ``splits.json`` ``train_views``, else None (every camera)."""
    if cfg.views:
        return list(cfg.views)
    splits = root / "splits.json"
    if splits.is_file():
        try:
            return [int(v) for v in json.loads(splits.read_text(encoding="utf-8"))["train_views"]]
        except (ValueError, KeyError, TypeError) as e:
            raise InputError(f"{splits}: expected a JSON record with train_views ({e})") from None
    return None


#: The six central-difference offsets (unit steps along ±x, ±y, ±z) of the eikonal gradient.
_STEPS = torch.tensor([[1.0, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]])


def render_rays(model, batch: dict, samples: int, region, *, stratified: bool, generator=None,
                eikonal: tuple[int, float] | None = None):
    """Render a batch's rays for its frame: ``(Composite, evaluated share)``. Samples
    outside ``region`` (a :class:`neuralbody.region.SampleRegion` of the frame, or a
    callable ``verts_body -> SampleRegion``) are empty and skip the network.

    ``eikonal=(count, step_m)`` (SDF models) adds a third result: the mean of
    ``(|∇d| - 1)²`` at ``count`` of the evaluated samples, the gradient by central
    differences of ``step_m`` (numerical, as Neuralangelo's: the analytic gradient of
    trilinear features sees one cell only), evaluated in the same forward call."""
    from .model import rotation_matrix
    from .render import composite, sample_depths

    o, d, near, far = batch["origins"], batch["directions"], batch["near"], batch["far"]
    R = rotation_matrix(batch["Rh"])
    verts_body = (batch["vertices"] - batch["Th"]) @ R
    t = sample_depths(near, far, samples, stratified=stratified, generator=generator)
    world = (o[:, None, :] + t[..., None] * d[:, None, :]).reshape(-1, 3)
    pts = (world - batch["Th"]) @ R
    dirs = (d @ R)[:, None, :].expand(-1, samples, -1).reshape(-1, 3)
    with record_function("nb.region"):
        if callable(region):
            region = region(verts_body)
        keep = region.contains(world, pts)
    everything = bool(keep.all())  # nothing to skip (the "box" region): no scatter
    inside = pts if everything else pts[keep]
    extra = ()
    if eikonal is not None:
        count, step = eikonal
        pick = torch.randint(len(inside), (min(count, len(inside)),), generator=generator) if len(inside) else \
            torch.zeros(0, dtype=torch.int64)
        extra = ((inside[pick.to(inside.device)][:, None, :] + step * _STEPS.to(inside)[None]).reshape(-1, 3),)
    # the network runs even on no samples, so that the loss always has a graph
    result = model(verts_body, inside, dirs if everything else dirs[keep], int(batch["frame"]), *extra)
    s_in, c_in = result[0], result[1]
    if everything:
        sigma, rgb = s_in.to(pts.dtype), c_in.to(pts.dtype)
    else:
        index = (torch.nonzero(keep)[:, 0],)
        sigma = pts.new_zeros(len(pts)).index_put(index, s_in.to(pts.dtype))
        rgb = pts.new_zeros(len(pts), 3).index_put(index, c_in.to(pts.dtype))
    with record_function("nb.composite"):
        out = composite(sigma.reshape(t.shape), rgb.reshape(*t.shape, 3), t, far)
    if eikonal is None:
        return out, float(keep.float().mean())
    d = result[2].float().reshape(-1, 3, 2)
    grad = (d[..., 0] - d[..., 1]) / (2 * eikonal[1])
    penalty = ((grad.norm(dim=1) - 1.0) ** 2).mean() if len(grad) else d.sum()
    return out, float(keep.float().mean()), penalty


def binary_entropy(p: torch.Tensor, eps: float = 1e-4) -> torch.Tensor:
    """Mean binary entropy (nats) of probabilities ``p``: 0 where each is 0 or 1, largest
    at 0.5; pushes ray opacities to either side of the silhouette."""
    p = p.clamp(eps, 1 - eps)
    return -(p * torch.log(p) + (1 - p) * torch.log1p(-p)).mean()


class NeuralBodyTask:
    """Neural Body's part of a training run (:class:`recon.train.TrainTask`)."""

    resume_exempt = frozenset({"data"})
    # runs saved before the SDF head trained a density, and the SDF settings were at their defaults
    resume_added = {"geometry": "density", "eikonal_weight": 0.1, "eikonal_points": 1024, "eikonal_step_m": 0.005,
                    "model": {"geometry": "density", "sdf_beta_init_m": 0.02, "sdf_beta_min_m": 0.002}}

    def __init__(self, cfg: TrainConfig) -> None:
        from recon.video_set import read_video_set

        cfg.validate()
        self.cfg = cfg
        from .config import named_config

        self.model_cfg = named_config(cfg.config, cfg.geometry)
        root = Path(cfg.data)
        self.video = read_video_set(root, list(cfg.frames) or None, training_views(cfg, root))
        self.vertex_count = len(self.video.vertices(self.video.frames[0]))

    def config_record(self) -> dict:
        rec = {k: v for k, v in asdict(self.cfg).items() if k != "trainer"}
        return {**rec, "model": asdict(self.model_cfg), "video_frames": self.video.frames,
                "video_views": self.video.views, "vertices": self.vertex_count}

    def build_model(self):
        from .model import NeuralBody

        return NeuralBody(self.model_cfg, self.vertex_count, len(self.video.frames))

    def build_optimizer(self, model):
        return torch.optim.Adam(model.parameters(), lr=self.cfg.lr)

    def learning_rate(self, step: int) -> float:
        return self.cfg.lr * self.cfg.lr_final_fraction ** (step / self.cfg.trainer.steps)

    def dataset(self):
        from .data import VideoRays

        if not hasattr(self, "_rays"):
            self._rays = VideoRays(self.video, self.cfg.rays, seed=self.cfg.trainer.seed)
        return self._rays

    def collate(self, items: list[dict]) -> list[dict]:
        return items  # frames differ in their ray counts: each is rendered on its own

    def region(self, index: int):
        """``verts_body -> SampleRegion`` of item ``index`` (the band needs the frame's body)."""
        from .region import frame_region

        hull = self.dataset().hull(index, self.cfg.hull_dilate_px) if self.cfg.region == "band+hull" else None
        return lambda verts_body: frame_region(self.cfg.region, verts_body, self.cfg.band_m, hull)

    def start_info(self) -> dict:
        return {"skipped_views": self.dataset().skipped}

    def loss(self, model, batch: list[dict], device) -> tuple[torch.Tensor, dict[str, float]]:
        """The mean over the step's frames (``--batch-size`` frames a step) of colour MSE
        plus the weighted opacity-vs-mask MSE, opacity entropy and (SDF models) eikonal
        loss."""
        total, parts = 0.0, {"colour_mse": 0.0, "mask_mse": 0.0, "opacity_entropy": 0.0, "evaluated_share": 0.0}
        sdf = self.model_cfg.geometry == "sdf"
        if sdf:
            parts["eikonal"] = 0.0
        for item in batch:
            item = {k: v.to(device) if torch.is_tensor(v) else v for k, v in item.items()}
            eikonal = (self.cfg.eikonal_points, self.cfg.eikonal_step_m) if sdf and self.cfg.eikonal_weight else None
            out, share, *eik = render_rays(model, item, self.cfg.samples_per_ray, self.region(item["frame"]),
                                           stratified=True, eikonal=eikonal)
            colour = torch.mean((out.rgb.float() - item["rgb"]) ** 2)
            mask = torch.mean((out.opacity.float() - item["mask"]) ** 2)
            entropy = binary_entropy(out.opacity.float())
            loss = colour
            if self.cfg.mask_loss_weight:
                loss = loss + self.cfg.mask_loss_weight * mask
            if self.cfg.opacity_entropy_weight:
                loss = loss + self.cfg.opacity_entropy_weight * entropy
            terms = [("colour_mse", colour), ("mask_mse", mask), ("opacity_entropy", entropy), ("evaluated_share", share)]
            if eik:
                loss = loss + self.cfg.eikonal_weight * eik[0]
                terms.append(("eikonal", eik[0]))
            total = total + loss / len(batch)
            for k, v in terms:
                parts[k] += float(v.detach() if torch.is_tensor(v) else v) / len(batch)
        if sdf:
            parts["beta_m"] = float(getattr(model, "module", model).beta().detach())
        return total, parts

    @torch.no_grad()
    def validate(self, model, device) -> dict[str, float]:
        """PSNR and opacity error of fixed rays (frame 0's item at epoch 0), deterministic samples."""
        batch = {k: v.to(device) if torch.is_tensor(v) else v for k, v in self.dataset().item(0, 0).items()}
        out, share = render_rays(model, batch, self.cfg.samples_per_ray, self.region(0), stratified=False)
        mse = float(torch.mean((out.rgb.float() - batch["rgb"]) ** 2))
        return {"psnr": -10 * math.log10(max(mse, 1e-12)),
                "mask_mse": float(torch.mean((out.opacity.float() - batch["mask"]) ** 2)), "evaluated_share": share}

    def save_model(self, path: Path, model, info: dict) -> None:
        from .checkpoint import save_model

        save_model(path, model, self.model_cfg, vertices=self.vertex_count, frames=len(self.video.frames),
                   info={**info, "video": str(self.cfg.data), "video_frames": self.video.frames,
                         "video_views": self.video.views, "region": self.cfg.region, "band_m": self.cfg.band_m,
                         "hull_dilate_px": self.cfg.hull_dilate_px, "box_margin_m": self.cfg.rays.box_margin_m})


def train(cfg: TrainConfig) -> dict:
    """Run (or resume) training; returns the last validation scores."""
    from recon.train import train as run

    return run(NeuralBodyTask(cfg), cfg.trainer)


def main(argv: list[str] | None = None) -> int:
    """``python -m neuralbody.training`` (what ``torchrun`` launches): one flag per field of :class:`TrainConfig`."""
    from recon.train.launch import main_of

    return main_of(TrainConfig, train, "neuralbody.training", argv)


if __name__ == "__main__":
    sys.exit(main())

"""Training PIFuHD's fine level (``recon train pifuhd DATA --coarse COARSE -o RUN``).

The coarse level is a trained PIFu model (``recon train pifu``, with normal maps for the
``small`` config); by default it stays frozen and Ω is detached, PIFuHD's first fine
stage; ``--end-to-end`` trains both, the coarse level also on its own losses. Each item
is a view at the fine size; the fine encoder sees a random window of it
(``--crop-size``: PIFuHD's 512² of 1024²), placed on a multiple of the encoder's stride
and poolings so that its maps line up with those of the whole image, and the points are
drawn inside that window. The coarse level always sees the whole crop. Validation
scores both levels on the same points of whole, unaugmented views: the fine level's
``iou`` and ``loss`` and the coarse level's ``coarse_iou`` and ``coarse_loss``.
"""

from __future__ import annotations

import functools
import sys
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import torch

from recon.errors import InputError

from ..checkpoint import load_model
from ..data import SingleImageDataset
from ..training import _split, binary_scores, depth_map_loss, occupancy_loss
from .checkpoint import load_hd_model, save_hd_model
from .config import HD_CONFIG_FORMAT, hd_config_to_dict, named_hd_config
from .inputs import level_inputs
from .model import MultiLevelIF, Window
from .train_config import HDTrainConfig

__all__ = ["HDTrainConfig", "HDTask", "train", "main", "window_items"]


def window_items(points: np.ndarray, labels: np.ndarray, full: int, size: int, step: int, count: int,
                 rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A window of side ``size`` of a ``full``² fine image, and ``count`` of the points
    (N, 3) (normalised view coordinates) with their labels that project into it:
    ``(origin (2,) int (x0, y0), points (count, 3), labels (count,))``. The window is
    placed about a random point (so it always holds some) at a multiple of ``step``."""
    if size >= full:
        idx = rng.choice(len(points), count, replace=len(points) < count)
        return np.zeros(2, np.int64), points[idx], labels[idx]
    px = (points[:, :2] + 1) * (full / 2)
    anchor = px[rng.integers(len(points))]
    lo = np.clip(np.floor((anchor - size) / step) + 1, 0, (full - size) // step)
    hi = np.clip(np.floor(anchor / step), 0, (full - size) // step)
    origin = (rng.integers(lo.astype(np.int64), hi.astype(np.int64) + 1) * step).astype(np.int64)
    inside = np.flatnonzero(((px >= origin) & (px < origin + size)).all(1))
    idx = rng.choice(inside, count, replace=len(inside) < count)
    return origin, points[idx], labels[idx]


class _WindowedItems:
    """The dataset's items with a fine-level window and the points inside it."""

    def __init__(self, ds: SingleImageDataset, count: int, full: int, size: int, step: int, seed: int) -> None:
        self.ds, self.count, self.full, self.size, self.step, self.seed = ds, count, full, size, step, seed

    def __len__(self) -> int:
        return len(self.ds)

    def item(self, index: int, epoch: int) -> dict:
        it = self.ds.item(index, epoch)
        it.pop("frame")
        rng = np.random.default_rng([self.seed, epoch, index, 17])  # apart from the dataset's own stream
        origin, pts, lab = window_items(it["points"].numpy(), it["labels"].numpy(), self.full, self.size, self.step,
                                        self.count, rng)
        it["points"], it["labels"] = torch.from_numpy(pts), torch.from_numpy(lab)
        it["origin"] = torch.from_numpy(origin)
        return it


def _collate(items: list[dict]) -> dict:
    out = {k: torch.stack([it[k] for it in items]) for k in ("image", "points", "labels", "input_mask")}
    out["metres_per_unit"] = torch.tensor([it["metres_per_unit"] for it in items], dtype=torch.float64)
    for k in ("depth", "normals", "origin"):
        if k in items[0]:
            out[k] = torch.stack([it[k] for it in items])
    return out


def _named_or_file(cfg: HDTrainConfig):
    if cfg.model_config is None:
        return named_hd_config(cfg.config)
    import json

    from .config import PifuHDConfig
    from recon.configdict import dataclass_from_dict

    path = Path(cfg.model_config)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as e:
        raise InputError(f"model_config {path}: not a readable JSON file ({e})") from None
    if not isinstance(data, dict) or data.get("format") != HD_CONFIG_FORMAT:
        raise InputError(f"model_config {path}: expected a PIFuHD config of format {HD_CONFIG_FORMAT!r}")
    # validated once the coarse level and the normal net are --coarse's and --normal-net's
    return dataclass_from_dict(PifuHDConfig, {k: v for k, v in data.items() if k != "format"},
                               f"model_config {path}")


class HDTask:
    """PIFuHD's part of a training run (:class:`recon.train.TrainTask`)."""

    resume_exempt = frozenset({"data"})

    def __init__(self, cfg: HDTrainConfig) -> None:
        cfg.validate()
        self.cfg = cfg
        coarse, self.coarse_inference, _ = load_model(cfg.coarse)
        model_cfg = replace(_named_or_file(cfg), coarse=coarse.cfg)
        self._coarse_state = coarse.state_dict()
        self._normal_state = None
        if model_cfg.normal_maps:
            from ..normals_training import load_normal_net

            net, _ = load_normal_net(cfg.normal_net)
            model_cfg.normal_net, self._normal_state = net.cfg, net.state_dict()
        else:
            model_cfg.normal_net = None
        try:
            model_cfg.validate()
        except InputError as e:
            raise InputError(f"coarse {cfg.coarse}: does not fit config {cfg.config!r}: {e}") from None
        self.model_cfg = model_cfg
        full = model_cfg.fine.image_size
        self.crop = cfg.crop_size or full
        step = model_cfg.fine.crop_step
        if self.crop > full or self.crop % step:
            raise InputError(f"crop_size: expected a multiple of {step} up to the fine size {full} (or 0), "
                             f"got {cfg.crop_size}")
        from recon.single_image_set import list_views

        small = min(v.resolution for v in list_views(cfg.data, full))
        if small < full:  # upsampled renders would teach the fine level blur
            raise InputError(f"data {cfg.data}: has views rendered at {small} px, below the fine level's {full}; "
                             f"render them at least that large (recon synth single-image --resolutions {full})")
        self.train_scans, self.val_scans = _split(cfg.data, full, cfg.val_scans, cfg.val_scan_names)

    def _dataset(self, scans, augment, seed: int, points: int) -> SingleImageDataset:
        m, c = self.model_cfg, self.model_cfg.coarse
        depth = c.image_size // c.encoder.downsample if (c.depth_maps and self.cfg.end_to_end) else 0
        normals = c.image_size if (m.normal_maps and self.cfg.normal_source == "gt") else 0
        return SingleImageDataset(self.cfg.data, m.fine.image_size, c.margin,
                                  replace(self.cfg.sampling, points_per_view=points), augment, scans=scans, seed=seed,
                                  depth_map_size=depth, normal_map_size=normals)

    @functools.cached_property
    def ds(self) -> SingleImageDataset:
        # enough candidates that the window holds the points asked for
        oversample = int(np.ceil((self.model_cfg.fine.image_size / self.crop) ** 2))
        return self._dataset(self.train_scans, self.cfg.augment, self.cfg.trainer.seed,
                             self.cfg.sampling.points_per_view * oversample)

    @functools.cached_property
    def val_items(self) -> list[dict]:
        ds = self._dataset(self.val_scans, None, self.cfg.trainer.seed + 1, self.cfg.sampling.points_per_view)
        return [ds.item(i, 0) for i in range(len(ds))]

    def config_record(self) -> dict:
        rec = {k: v for k, v in asdict(self.cfg).items() if k != "trainer"}
        return {**rec, "model": hd_config_to_dict(self.model_cfg), "train_scans": self.train_scans,
                "val_scans": self.val_scans}

    def build_model(self) -> torch.nn.Module:
        model = MultiLevelIF(self.model_cfg)
        model.coarse.load_state_dict(self._coarse_state)
        if model.normal_net is not None:
            model.normal_net.load_state_dict(self._normal_state)
            model.normal_net.requires_grad_(False)
        model.detach_omega = not self.cfg.end_to_end
        model.coarse.requires_grad_(self.cfg.end_to_end)
        return model

    def init_weights(self, model) -> None:
        if self.cfg.init_weights is None:
            return
        init, _, _ = load_hd_model(self.cfg.init_weights)
        if hd_config_to_dict(init.cfg) != hd_config_to_dict(self.model_cfg):
            raise InputError(f"init_weights {self.cfg.init_weights}: another PIFuHD config ({init.cfg.name!r}, or "
                             f"another coarse level or normal net than --coarse and --normal-net)")
        model.load_state_dict(init.state_dict())

    def build_optimizer(self, model) -> torch.optim.Optimizer:
        return torch.optim.Adam(model.trainable_parameters(), lr=self.cfg.lr)

    def learning_rate(self, step: int) -> float:
        steps = self.cfg.trainer.steps
        return self.cfg.lr * 0.1 ** sum(step >= f * steps for f in self.cfg.lr_decay_at)

    def dataset(self):
        m = self.model_cfg
        return _WindowedItems(self.ds, self.cfg.sampling.points_per_view, m.fine.image_size, self.crop,
                              m.fine.crop_step, self.cfg.trainer.seed)

    def collate(self, items: list[dict]) -> dict:
        return _collate(items)

    def _inputs(self, plain: MultiLevelIF, batch: dict, device):
        img, mask = batch["image"].to(device, non_blocking=True), batch["input_mask"].to(device, non_blocking=True)
        normals = batch["normals"].to(device, non_blocking=True) if "normals" in batch else None
        return level_inputs(self.model_cfg, img, mask, normal_net=plain.normal_net, normals=normals)

    def loss(self, model, batch: dict, device) -> tuple[torch.Tensor, dict[str, float]]:
        plain = getattr(model, "module", model)
        coarse_in, fine_in = self._inputs(plain, batch, device)
        window = None
        if self.crop < self.model_cfg.fine.image_size:
            origin = batch["origin"]
            c = self.crop
            fine_in = torch.stack([fine_in[b, :, y:y + c, x:x + c] for b, (x, y) in enumerate(origin.tolist())])
            window = Window(origin.to(device), c, self.model_cfg.fine.image_size)
        pts, lab = batch["points"].to(device, non_blocking=True), batch["labels"].to(device, non_blocking=True)
        fine, coarse, depth = model(coarse_in, fine_in, pts, window)
        loss = occupancy_loss([fine], lab, self.cfg.loss)
        parts = {"fine_loss": float(loss.detach())}
        if coarse:
            c_loss = occupancy_loss(coarse, lab, self.cfg.loss)
            if depth:
                c_loss = c_loss + self.cfg.depth_loss_weight * depth_map_loss(
                    depth, batch["depth"].to(device), self.model_cfg.coarse.depth_gap_unit)
            parts["coarse_loss"] = float(c_loss.detach())
            loss = loss + self.cfg.coarse_loss_weight * c_loss
        return loss, parts

    @torch.no_grad()
    def validate(self, model, device) -> dict[str, float]:
        fine, coarse, labels = [], [], []
        for s in range(0, len(self.val_items), 4):
            b = _collate(self.val_items[s:s + 4])
            maps = model.encode(*self._inputs(model, b, device))
            f, c = model.query_levels(maps, b["points"].to(device), logits=True)
            fine.append(f.float().cpu())
            coarse.append(c.float().cpu())
            labels.append(b["labels"])
        labels, fine, coarse = torch.cat(labels), torch.cat(fine), torch.cat(coarse)
        scores = binary_scores(fine > 0, labels > 0.5)
        scores["coarse_iou"] = binary_scores(coarse > 0, labels > 0.5)["iou"]
        # the loss says what IoU at one threshold does not: a level sharper about the same
        # boundary (the level is calibrated afterwards anyway)
        scores["loss"] = float(occupancy_loss([fine], labels, self.cfg.loss))
        scores["coarse_loss"] = float(occupancy_loss([coarse], labels, self.cfg.loss))
        return scores

    def save_model(self, path: Path, model, info: dict) -> None:
        save_hd_model(path, model, self.model_cfg, inference=self.coarse_inference,
                      info={**info, "coarse": str(self.cfg.coarse)})

    def start_info(self) -> dict:
        return {"val_items": len(self.val_items), "train_scans": len(self.train_scans), "val_scans": self.val_scans,
                "crop_size": self.crop}


def train(cfg: HDTrainConfig) -> dict:
    from recon.train import train as run

    return run(HDTask(cfg), cfg.trainer)


def main(argv: list[str] | None = None) -> int:
    """``python -m pifu.hd.training`` (what ``torchrun`` launches): the flags of ``recon train pifuhd``."""
    from recon.train.launch import main_of

    return main_of(HDTrainConfig, train, "pifu.hd.training", argv)


if __name__ == "__main__":
    sys.exit(main())

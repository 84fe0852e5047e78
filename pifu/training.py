"""Training a pixel-aligned implicit function on a synthetic single-image set.

One process: ``recon train pifu DATA -o RUN``. Several (GPUs or nodes): the same
command under ``torchrun`` (DDP; gloo on CPU, NCCL on CUDA), e.g.
``torchrun --nproc_per_node 2 -m pifu.training DATA -o RUN``. The loop, the run folder,
resume, logs and checkpoints are :mod:`recon.train`'s; this module is PIFu's part of it
(:class:`PifuTask`): the model, its losses, the data and the validation. The model file
is ``RUN/model.safetensors`` (:mod:`pifu.checkpoint`), what ``recon digitize
--checkpoint`` reads.
"""

from __future__ import annotations

import functools
import json
import sys
from dataclasses import asdict
from pathlib import Path

import torch
import torch.nn.functional as F

from recon.errors import InputError

from .checkpoint import load_model, save_model
from .config import PifuConfig, config_from_dict, config_to_dict, named_config, same_but_inputs
from .data import SingleImageDataset
from .model import build_model, state_for_wider_input
from .train_config import TrainConfig

__all__ = ["TrainConfig", "PifuTask", "NetworkInput", "train", "occupancy_loss", "depth_map_loss", "binary_scores",
           "validation_items", "validate", "main"]


def occupancy_loss(logits: list[torch.Tensor], labels: torch.Tensor, kind: str) -> torch.Tensor:
    """Mean over stacks (intermediate supervision). ``bce-balanced``: PIFuHD's BCE with
    inside points weighted by the batch's outside fraction and outside points by its
    inside fraction; ``mse``: PIFu's squared error of the probabilities."""
    total = 0.0
    for lg in logits:
        lg = lg.float()
        if kind == "mse":
            total = total + F.mse_loss(torch.sigmoid(lg), labels)
        else:
            outside = 1.0 - labels.mean()
            w = labels * outside + (1 - labels) * (1 - outside)
            total = total + 2 * F.binary_cross_entropy_with_logits(lg, labels, weight=w)
    return total / len(logits)


def depth_map_loss(pred: list[torch.Tensor], target: torch.Tensor, unit: float) -> torch.Tensor:
    """Mean over stacks of the L1 error of the depth maps (B, 2, h, w) against the true
    front/back depths ``target`` (B, 2, h, w), in units of ``unit`` (the head's depth-gap
    unit), over the pixels whose ray meets the scan (``target`` is NaN elsewhere)."""
    valid = torch.isfinite(target)
    count = valid.sum()
    if count == 0:
        return target.new_zeros(())
    t = torch.where(valid, target, torch.zeros_like(target)).float()
    total = sum(torch.where(valid, (t - p.float()).abs(), torch.zeros_like(t)).sum() / count for p in pred)
    return total / (len(pred) * unit)


def binary_scores(pred_inside: torch.Tensor, inside: torch.Tensor) -> dict[str, float]:
    """IoU, precision and recall of predicted vs true inside labels (bool tensors)."""
    tp = (pred_inside & inside).sum().item()
    fp = (pred_inside & ~inside).sum().item()
    fn = (~pred_inside & inside).sum().item()
    return {
        "iou": tp / max(tp + fp + fn, 1),
        "precision": tp / max(tp + fp, 1),
        "recall": tp / max(tp + fn, 1),
    }


def _collate(items: list[dict]) -> dict:
    out = {k: torch.stack([it[k] for it in items]) for k in ("image", "points", "labels", "input_mask")}
    out["metres_per_unit"] = torch.tensor([it["metres_per_unit"] for it in items], dtype=torch.float64)
    for k in ("depth", "normals", "body"):
        if k in items[0]:
            out[k] = torch.stack([it[k] for it in items])
    return out


class NetworkInput:
    """What the encoder of a model sees of a batch: the image (B, 3, S, S) and, for a
    model with normal maps, the front and back normals (B, 6, S, S) after it, either
    the batch's true ones (``source="gt"``: the items carry ``normals``) or the normal
    net's, from the image and its input mask, as digitizing gives them."""

    def __init__(self, model_cfg: PifuConfig, source: str = "predicted", normal_net: Path | None = None,
                 memory_format: torch.memory_format = torch.contiguous_format) -> None:
        if source not in ("predicted", "gt"):
            raise InputError(f"normal_source: expected 'predicted' or 'gt', got {source!r}")
        self.normal_maps, self.source, self.normal_net_path = model_cfg.normal_maps, source, normal_net
        self.memory_format = memory_format
        self._net = None

    def normal_net(self, device):
        if self._net is None:
            from .normals_training import load_normal_net

            self._net = load_normal_net(self.normal_net_path, device)[0].requires_grad_(False)
        return self._net

    @torch.no_grad()
    def normals(self, batch: dict, device) -> torch.Tensor:
        if self.source == "gt":
            return batch["normals"].to(device, non_blocking=True)
        img = batch["image"].to(device, non_blocking=True)
        return self.normal_net(device).predict(img, batch["input_mask"].to(device, non_blocking=True))

    def __call__(self, batch: dict, device) -> torch.Tensor:
        img = batch["image"].to(device, non_blocking=True)
        if self.normal_maps:
            img = torch.cat([img, self.normals(batch, device).to(img.dtype)], 1)
        return img.contiguous(memory_format=self.memory_format)


class _TrainingItems:
    """The dataset's items without their view frames (objects a DataLoader need not carry)."""

    def __init__(self, ds: SingleImageDataset) -> None:
        self.ds = ds

    def __len__(self) -> int:
        return len(self.ds)

    def item(self, index: int, epoch: int) -> dict:
        it = self.ds.item(index, epoch)
        it.pop("frame")
        return it


def validation_items(data: Path, model_cfg: PifuConfig, sampling, scans: list[str], seed: int,
                     normal_source: str = "predicted", body=None) -> list[dict]:
    """The fixed items a run with ``seed`` validates on: every view of ``scans`` in the set
    ``data``, unaugmented, with sample points drawn from seed + 1 (so another model can be
    scored on exactly a run's validation); with the true normals when a model with
    normal maps is given them (``normal_source="gt"``); for a model with body features,
    the scans' bodies perturbed as ``body`` (a :class:`~pifu.body_data.BodyNoiseConfig`) says."""
    depth_size = model_cfg.image_size // model_cfg.encoder.downsample if model_cfg.depth_maps else 0
    ds = SingleImageDataset(data, model_cfg.image_size, model_cfg.margin, sampling, None,
                            scans=scans, seed=seed + 1, depth_map_size=depth_size,
                            normal_map_size=_normal_map_size(model_cfg, normal_source),
                            body=_body_noise(model_cfg, body))
    return [ds.item(i, 0) for i in range(len(ds))]


def _body_noise(model_cfg: PifuConfig, body):
    """The body setting a model's items need: ``body`` (default settings when None) for
    a model with body features, else None."""
    if not model_cfg.body_features:
        return None
    from .body_data import BodyNoiseConfig

    return body if body is not None else BodyNoiseConfig()


def _normal_map_size(model_cfg: PifuConfig, normal_source: str) -> int:
    return model_cfg.image_size if model_cfg.normal_maps and normal_source == "gt" else 0


@torch.no_grad()
def validate(model, items: list[dict], device, batch_size: int = 4,
             memory_format: torch.memory_format = torch.contiguous_format,
             inputs: NetworkInput | None = None) -> dict[str, float]:
    """Scores of the last stack on fixed validation items (points thresholded at 0.5)
    and, for a model with depth maps, their mean absolute error in cm
    (``depth_front_cm``, ``depth_back_cm``) over the pixels that see the scan.
    ``inputs``: what the encoder sees of a batch (default: the image, or for a model
    with normal maps the normal net's maps with it)."""
    inputs = inputs or NetworkInput(model.cfg, memory_format=memory_format)
    preds, labs, errors = [], [], []
    for s in range(0, len(items), batch_size):
        b = _collate(items[s : s + batch_size])
        maps = model.encode(inputs(b, device))
        body = b["body"].to(device) if "body" in b else None
        preds.append(model.query(maps, b["points"].to(device), body=body).float().cpu() > 0.5)
        labs.append(b["labels"] > 0.5)
        depth = model.depth_maps(maps[-1:])
        if depth and "depth" in b:
            err = (depth[0].float().cpu() - b["depth"]).abs() * b["metres_per_unit"][:, None, None, None] * 100
            errors.append(err.transpose(0, 1).reshape(2, -1))
    scores = binary_scores(torch.cat(preds), torch.cat(labs))
    if errors:
        err = torch.cat(errors, 1)
        for name, e in zip(("depth_front_cm", "depth_back_cm"), err):
            scores[name] = float(e[torch.isfinite(e)].mean())
    return scores


def _split(ds_root: Path, image_size: int, val_scans: int,
           val_names: tuple[str, ...] = ()) -> tuple[list[str], list[str]]:
    """(training scans, validation scans) of a set: the last ``val_scans`` by name, or
    the scans named ``val_names``."""
    from .data import list_views

    names = sorted({v.scan_dir.name for v in list_views(ds_root, image_size)})
    if val_names:
        unknown = sorted(set(val_names) - set(names))
        if unknown:
            raise InputError(f"val_scan_names: {unknown} are not scans of {ds_root} with {image_size}-px views "
                             f"(it has {len(names)}: {names[0]} ... {names[-1]})")
        train_names = [n for n in names if n not in val_names]
        if not train_names:
            raise InputError(f"val_scan_names: they leave no training scan of the {len(names)} in {ds_root}")
        return train_names, [n for n in names if n in val_names]
    if val_scans >= len(names):
        raise InputError(f"val_scans: {val_scans} leaves no training scan of the {len(names)} in {ds_root}")
    if val_scans == 0:  # validate on the training scans themselves (unaugmented): an overfitting check
        return names, names
    return names[: len(names) - val_scans], names[len(names) - val_scans :]


def model_config_of(cfg: TrainConfig) -> PifuConfig:
    """The model config a training command names (``--config`` or ``--model-config``)."""
    if cfg.model_config is None:
        return named_config(cfg.config)
    path = Path(cfg.model_config)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as e:
        raise InputError(f"model_config {path}: not a readable JSON file ({e})") from None
    return config_from_dict(data, where=f"model_config {path}")


class PifuTask:
    """PIFu's part of a training run (:class:`recon.train.TrainTask`)."""

    #: the data folder may move between invocations of one run
    resume_exempt = frozenset({"data"})

    def __init__(self, cfg: TrainConfig) -> None:
        cfg.validate()
        self.cfg = cfg
        self.model_cfg = model_config_of(cfg)
        self.model_cfg.validate()
        self.train_scans, self.val_scans = _split(cfg.data, self.model_cfg.image_size, cfg.val_scans,
                                                  cfg.val_scan_names)
        on_cpu = cfg.trainer.device == "cpu" or (cfg.trainer.device == "auto" and not torch.cuda.is_available())
        use_cl = cfg.channels_last == "on" or (cfg.channels_last == "auto" and on_cpu
                                                and self.model_cfg.encoder.channels >= 64)
        self.memory_format = torch.channels_last if use_cl else torch.contiguous_format
        self.inputs = NetworkInput(self.model_cfg, cfg.normal_source, cfg.normal_net, self.memory_format)

    @functools.cached_property
    def ds(self) -> SingleImageDataset:
        """The training views (built on first use: after the trainer has checked the run
        folder, since preloading the samples of many scans takes a while)."""
        m = self.model_cfg
        return SingleImageDataset(self.cfg.data, m.image_size, m.margin, self.cfg.sampling, self.cfg.augment,
                                  scans=self.train_scans, seed=self.cfg.trainer.seed,
                                  depth_map_size=m.image_size // m.encoder.downsample if m.depth_maps else 0,
                                  normal_map_size=_normal_map_size(m, self.cfg.normal_source),
                                  body=_body_noise(m, self.cfg.body))

    @functools.cached_property
    def val_items(self) -> list[dict]:
        return validation_items(self.cfg.data, self.model_cfg, self.cfg.sampling, self.val_scans,
                                self.cfg.trainer.seed, self.cfg.normal_source, self.cfg.body)

    def config_record(self) -> dict:
        rec = {k: v for k, v in asdict(self.cfg).items() if k != "trainer"}
        return {**rec, "model": config_to_dict(self.model_cfg), "train_scans": self.train_scans,
                "val_scans": self.val_scans}

    def build_model(self) -> torch.nn.Module:
        return build_model(self.model_cfg).to(memory_format=self.memory_format)

    def init_weights(self, model) -> None:
        if self.cfg.init_weights is None:
            return
        init, _, _ = load_model(self.cfg.init_weights)
        if config_to_dict(init.cfg) == config_to_dict(self.model_cfg):
            model.load_state_dict(init.state_dict())
            return
        if same_but_inputs(init.cfg, self.model_cfg):
            model.load_state_dict(state_for_wider_input(init.state_dict(), model))
            return
        raise InputError(f"init_weights {self.cfg.init_weights}: trained with another model config "
                         f"({init.cfg.name!r}; expected the run's, {self.model_cfg.name!r}, or the same without "
                         f"normal maps or body features)")

    def build_optimizer(self, model) -> torch.optim.Optimizer:
        return torch.optim.Adam(model.parameters(), lr=self.cfg.lr)

    def learning_rate(self, step: int) -> float:
        steps = self.cfg.trainer.steps
        return self.cfg.lr * 0.1 ** sum(step >= f * steps for f in self.cfg.lr_decay_at)

    def dataset(self):
        return _TrainingItems(self.ds)

    def collate(self, items: list[dict]) -> dict:
        return _collate(items)

    def loss(self, model, batch: dict, device) -> tuple[torch.Tensor, dict[str, float]]:
        pts, lab = (batch[k].to(device, non_blocking=True) for k in ("points", "labels"))
        body = batch["body"].to(device, non_blocking=True) if "body" in batch else None
        logits, depth = model(self.inputs(batch, device), pts, body)
        occ = occupancy_loss(logits, lab, self.cfg.loss)
        parts = {"occupancy_loss": float(occ.detach())}
        loss = occ
        if depth:
            d_loss = depth_map_loss(depth, batch["depth"].to(device, non_blocking=True), self.model_cfg.depth_gap_unit)
            parts["depth_loss"] = float(d_loss.detach())
            loss = loss + self.cfg.depth_loss_weight * d_loss
        return loss, parts

    def validate(self, model, device) -> dict[str, float]:
        return validate(model, self.val_items, device, memory_format=self.memory_format, inputs=self.inputs)

    def save_model(self, path: Path, model, info: dict) -> None:
        save_model(path, model, self.model_cfg, info=info)

    def start_info(self) -> dict:
        return {"val_items": len(self.val_items), "train_scans": len(self.train_scans), "val_scans": self.val_scans}


def train(cfg: TrainConfig) -> dict:
    """Run (or resume) training; returns the last validation scores."""
    from recon.train import train as run

    return run(PifuTask(cfg), cfg.trainer)


def main(argv: list[str] | None = None) -> int:
    """``python -m pifu.training`` (what ``torchrun`` launches): the flags of ``recon train pifu``."""
    from recon.train.launch import main_of

    return main_of(TrainConfig, train, "pifu.training", argv)


if __name__ == "__main__":
    sys.exit(main())

"""Training a pixel-aligned implicit function on a synthetic single-image set.

One process: ``recon train pifu DATA -o RUN``. Several (GPUs or nodes): the same
command under ``torchrun`` (DDP; gloo on CPU, NCCL on CUDA), e.g.
``torchrun --nproc_per_node 2 -m pifu.train DATA -o RUN``. Rank 0 writes:

* ``RUN/checkpoint.pt``: model, optimizer, schedule and step, for ``--resume``
  (plain tensors and JSON strings, loaded with ``torch.load(weights_only=True)``);
* ``RUN/model.safetensors``: the weights with the model config as JSON metadata,
  what ``recon digitize --checkpoint`` reads;
* ``RUN/metrics.jsonl``: one JSON line per logged step and per validation;
* ``RUN/train_config.json``: this run's settings.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from recon.errors import InputError
from recon.io import json_default, write_json

from .checkpoint import load_training_state, save_model, save_training_state
from .config import config_to_dict, named_config
from .data import SingleImageDataset
from .train_config import TrainConfig
from .model import build_model, count_parameters, grow_into, quantiles_into
from .widen import widen_into, widened_config, width_factor

__all__ = ["TrainConfig", "train", "occupancy_loss", "depth_map_loss", "facing_loss", "facing_error_deg",
           "binary_scores", "main"]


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


def depth_map_loss(pred: list[torch.Tensor], target: torch.Tensor, unit: float,
                   quantiles: tuple[float, ...] = ()) -> torch.Tensor:
    """Mean over stacks of the error of the depth maps (B, 2K, h, w) against the true
    front/back depths ``target`` (B, 2, h, w), in units of ``unit`` (the head's
    depth-gap unit), over the pixels whose ray meets the scan (``target`` is NaN
    elsewhere). Without ``quantiles`` (K = 1) the L1 error; with them, twice the
    pinball loss of map k at quantile k (the factor makes quantile 0.5 the L1 error),
    averaged over the maps."""
    k = max(1, len(quantiles))
    t = target.repeat_interleave(k, 1)  # (B, 2K, h, w): the front's K targets, then the back's
    valid = torch.isfinite(t)
    count = valid.sum()
    if count == 0:
        return target.new_zeros(())
    q = torch.tensor(quantiles * 2 if quantiles else (0.5, 0.5), dtype=torch.float32, device=target.device)
    q = q[None, :, None, None]
    t = torch.where(valid, t, torch.zeros_like(t)).float()
    total = 0.0
    for p in pred:
        e = torch.where(valid, t - p.float(), torch.zeros_like(t))
        total = total + (2 * torch.maximum(q * e, (q - 1) * e)).sum() / count
    return total / (len(pred) * unit)


def facing_loss(pred: list[torch.Tensor], target: torch.Tensor) -> torch.Tensor:
    """Mean over stacks of the squared error of the facing directions (B, 3) against
    the true unit vectors ``target`` (B, 3)."""
    return sum(((p.float() - target) ** 2).sum(1).mean() for p in pred) / len(pred)


def facing_error_deg(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """(B,) angle in degrees between predicted (B, 3) and true (B, 3) facing directions."""
    cos = F.cosine_similarity(pred.float(), target.float(), dim=1, eps=1e-8)
    return torch.rad2deg(torch.arccos(cos.clamp(-1, 1)))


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
    out = {k: torch.stack([it[k] for it in items]) for k in ("image", "points", "labels")}
    out["metres_per_unit"] = torch.tensor([it["metres_per_unit"] for it in items], dtype=torch.float64)
    for k in ("depth", "facing"):
        if k in items[0]:
            out[k] = torch.stack([it[k] for it in items])
    return out


class _Items(torch.utils.data.Dataset):
    """(index, epoch) pairs → items, so that workers draw the same data as the main process."""

    def __init__(self, ds: SingleImageDataset, order: list[tuple[int, int]]):
        self.ds, self.order = ds, order

    def __len__(self):
        return len(self.order)

    def __getitem__(self, k):
        i, epoch = self.order[k]
        it = self.ds.item(i, epoch)
        it.pop("frame")
        return it


def _parameter_groups(model, grown_parts: tuple[str, ...], lr_scale: float) -> list[dict]:
    """Adam's groups: the parameters named under ``grown_parts`` (new heads, which learn
    from scratch while the rest fine-tunes) at ``lr_scale`` times the rate, the rest at
    the rate; each group records its parts, so a resumed run rebuilds the same groups."""
    named = list(model.named_parameters())
    grown = [p for n, p in named if n.startswith(grown_parts)] if grown_parts else []
    groups = [{"params": [p for n, p in named if not (grown_parts and n.startswith(grown_parts))],
               "lr_scale": 1.0, "grown_parts": []}]
    if grown:
        groups.append({"params": grown, "lr_scale": float(lr_scale), "grown_parts": list(grown_parts)})
    return groups


def warm_up_facing(model, ds: SingleImageDataset, val_items: list[dict], *, views: int, steps: int, lr: float,
                   seed: int, device, batch_size: int = 16) -> dict[str, float]:
    """Fit the facing head alone on the frozen encoder's features of ``views`` training
    views (augmented, encoded once), before a run that grows it. Beside a fine-tuning
    encoder, a head learning from scratch sat at the zero vector (the mean of the true
    facings, loss 1.0) for the first 350 steps of batch 4 (measured), while the other
    heads learnt to ignore its inputs. Returns the facing error (degrees) on the
    validation items before and after."""
    net = model.module if hasattr(model, "module") else model
    rng = np.random.default_rng([seed, 7])
    pick = rng.choice(len(ds), size=min(views, len(ds)), replace=False)
    feats, targets = [], []
    with torch.no_grad():
        for k, i in enumerate(pick):
            it = ds.item(int(i), k)
            feats.append(torch.stack([m[0] for m in net.encoder(it["image"][None].to(device))]).cpu())
            targets.append(it["facing"])
        val_feats = [torch.stack([m[0] for m in net.encoder(it["image"][None].to(device))]).cpu() for it in val_items]
    feats, targets = torch.stack(feats), torch.stack(targets)  # (N, stacks, C, h, w), (N, 3)
    val_targets = torch.stack([it["facing"] for it in val_items])
    head = net.facing_head

    def val_error() -> float:
        with torch.no_grad():
            pred = torch.stack([head(f[-1:].to(device))[0].cpu() for f in val_feats])
        return float(facing_error_deg(pred, val_targets).mean())

    before = val_error()
    opt = torch.optim.Adam(head.parameters(), lr=lr)
    gen = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        b = torch.randint(0, len(feats), (batch_size,), generator=gen)
        f = feats[b].to(device)
        loss = facing_loss([head(f[:, s]) for s in range(f.shape[1])], targets[b].to(device))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    return {"facing_deg_before": before, "facing_deg_after": val_error(), "views": len(pick), "steps": steps}


def _schedule(cfg: TrainConfig, step: int) -> float:
    return cfg.lr * 0.1 ** sum(step >= f * cfg.steps for f in cfg.lr_decay_at)


def _dist_setup(device_kind: str):
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1, None
    import torch.distributed as dist

    backend = "nccl" if device_kind == "cuda" else "gloo"
    dist.init_process_group(backend=backend)
    return dist.get_rank(), dist.get_world_size(), dist


def validation_items(data: Path, model_cfg, sampling, scans: list[str], seed: int) -> list[dict]:
    """The fixed items a run with ``seed`` validates on: every view of ``scans`` in the set
    ``data``, unaugmented, with sample points drawn from seed + 1 (so that another model
    can be scored on exactly a run's validation, docs/diagnostics/validate_checkpoint.py)."""
    depth_size = model_cfg.image_size // model_cfg.encoder.downsample if model_cfg.depth_maps else 0
    ds = SingleImageDataset(data, model_cfg.image_size, model_cfg.margin, sampling, None,
                            scans=scans, seed=seed + 1, depth_map_size=depth_size)
    return [ds.item(i, 0) for i in range(len(ds))]


@torch.no_grad()
def validate(model, items: list[dict], device, batch_size: int = 4,
             memory_format: torch.memory_format = torch.contiguous_format) -> dict[str, float]:
    """Scores of the last stack on fixed validation items (points thresholded at 0.5)
    and, for a model with depth maps, their mean absolute error in cm
    (``depth_front_cm``, ``depth_back_cm``; the maps nearest quantile 0.5) over the
    pixels that see the scan; with ``depth_quantiles``, the share of those pixels whose
    true depth lies below each quantile's maps, front and back together
    (``depth_below_q<q>``: near q when the quantiles are calibrated); for a model with
    ``facing``, the mean angle of its facing error (``facing_deg``)."""
    model.eval()
    preds, labs, errors, facing_deg, below = [], [], [], [], []
    net = model.module if hasattr(model, "module") else model
    for s in range(0, len(items), batch_size):
        b = _collate(items[s : s + batch_size])
        img = b["image"].to(device).contiguous(memory_format=memory_format)
        maps = net.encode(img)
        occ = net.query(maps, b["points"].to(device))
        preds.append(occ.float().cpu() > 0.5)
        labs.append(b["labels"] > 0.5)
        depth = net.central_depth_maps(maps[-1:])
        if depth and "depth" in b:
            err = (depth[0].float().cpu() - b["depth"]).abs() * b["metres_per_unit"][:, None, None, None] * 100
            errors.append(err.transpose(0, 1).reshape(2, -1))
            k = net.cfg.depth_map_count
            if net.cfg.depth_quantiles:  # (B, 2, K, h, w) true depth below each map; NaN where no surface
                d = net.depth_maps(maps[-1:])[0].float().cpu().unflatten(1, (2, k))
                t = b["depth"][:, :, None].expand_as(d)
                below.append(torch.where(torch.isfinite(t), (t < d).float(), torch.nan).transpose(0, 2).reshape(k, -1))
        facing = net.facings(maps[-1:])
        if facing and "facing" in b:
            facing_deg.append(facing_error_deg(facing[0].cpu(), b["facing"]))
    model.train()
    scores = binary_scores(torch.cat(preds), torch.cat(labs))
    if errors:
        err = torch.cat(errors, 1)
        for name, e in zip(("depth_front_cm", "depth_back_cm"), err):
            scores[name] = float(e[torch.isfinite(e)].mean())
    if below:
        for q, share in zip(net.cfg.depth_quantiles, torch.cat(below, 1)):
            scores[f"depth_below_q{q:g}"] = float(share[torch.isfinite(share)].mean())
    if facing_deg:
        scores["facing_deg"] = float(torch.cat(facing_deg).mean())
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


def train(cfg: TrainConfig, model_config=None) -> dict:
    """Run (or resume) training; returns the last validation scores. ``model_config``
    (a :class:`PifuConfig`) overrides ``cfg.config`` / ``cfg.model_config``."""
    cfg.validate()
    device_kind = "cuda" if cfg.device == "cuda" or (cfg.device == "auto" and torch.cuda.is_available()) else "cpu"
    if device_kind == "cuda" and not torch.cuda.is_available():
        raise InputError("device: cuda requested but torch sees no CUDA device")
    rank, world, dist = _dist_setup(device_kind)
    if device_kind == "cuda":
        local = int(os.environ.get("LOCAL_RANK", "0"))
        torch.cuda.set_device(local)
        device = torch.device("cuda", local)
    else:
        device = torch.device("cpu")
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    out = Path(cfg.output)
    ckpt_path = out / "checkpoint.pt"
    if rank == 0:
        if out.exists() and any(out.iterdir()) and not (cfg.resume or cfg.force):
            raise InputError(f"output {out}: holds files already; pass --resume to continue it or --force to start over")
        if cfg.resume and not ckpt_path.is_file():
            raise InputError(f"--resume: {ckpt_path} does not exist")
        out.mkdir(parents=True, exist_ok=True)
        if cfg.force and not cfg.resume:  # starting over, as asked: the old run's log goes with it
            (out / "metrics.jsonl").unlink(missing_ok=True)
    model_cfg = model_config if model_config is not None else _model_config(cfg)
    model_cfg.validate()
    torch.manual_seed(cfg.seed)
    use_cl = cfg.channels_last == "on" or (
        cfg.channels_last == "auto" and device_kind == "cpu" and model_cfg.encoder.channels >= 64
    )
    memory_format = torch.channels_last if use_cl else torch.contiguous_format
    model = build_model(model_cfg).to(device, memory_format=memory_format)
    use_amp = cfg.amp and device_kind == "cuda"
    scaler = torch.amp.GradScaler("cuda", enabled=use_amp)
    step, grown_parts = 0, ()
    if cfg.init_weights is not None and not cfg.resume:
        from .checkpoint import load_model

        init, info = load_model(cfg.init_weights)
        # the config's name is a label: "small" shipped before depth maps is "small-pifu" now
        same = dataclasses.replace(init.cfg, name=model_cfg.name)
        # the optional parts a model may grow (never lose): it starts as the model it grew from
        grown = dataclasses.replace(same, depth_maps=model_cfg.depth_maps, facing=model_cfg.facing)
        if not init.cfg.depth_maps:
            grown = dataclasses.replace(grown, depth_gap_unit=model_cfg.depth_gap_unit,
                                        depth_quantiles=model_cfg.depth_quantiles)
        # one depth map per side, split into the model's quantiles
        split = init.cfg.depth_maps and not init.cfg.depth_quantiles and config_to_dict(
            dataclasses.replace(same, depth_quantiles=model_cfg.depth_quantiles)) == config_to_dict(model_cfg)
        can_grow = (init.cfg.depth_maps <= model_cfg.depth_maps) and (init.cfg.facing <= model_cfg.facing)
        if config_to_dict(same) == config_to_dict(model_cfg):
            model.load_state_dict(init.state_dict())
        elif (width_factor(init.cfg, model_cfg) or 1) > 1:  # a wider encoder, started as the narrow model
            widen_into(model, init.state_dict(), init.cfg)
        elif split:
            quantiles_into(model, init.state_dict())
        elif can_grow and config_to_dict(grown) == config_to_dict(model_cfg):
            grow_into(model, init.state_dict())
            grown_parts = tuple(prefix for prefix, new in (
                ("depth_head.", model_cfg.depth_maps and not init.cfg.depth_maps),
                ("facing_head.", model_cfg.facing and not init.cfg.facing)) if new)
        else:
            raise InputError(f"init_weights {cfg.init_weights}: trained with another model config ({init.cfg.name!r})")
    if cfg.resume:
        state = load_training_state(ckpt_path, model_cfg)
        model.load_state_dict(state["model"])
        # the saved groups name the grown parts, which keep their rate factor
        grown_parts = tuple(p for g in state["optimizer"]["param_groups"] for p in g.get("grown_parts", []))
    opt = torch.optim.Adam(_parameter_groups(model, grown_parts, cfg.grown_lr_scale), lr=cfg.lr)
    if cfg.resume:
        opt.load_state_dict(state["optimizer"])
        step = int(state["step"])
    if dist is not None:
        model = torch.nn.parallel.DistributedDataParallel(model)

    train_scans, val_scans = _split(cfg.data, model_cfg.image_size, cfg.val_scans, cfg.val_scan_names)
    depth_size = model_cfg.image_size // model_cfg.encoder.downsample if model_cfg.depth_maps else 0
    ds = SingleImageDataset(cfg.data, model_cfg.image_size, model_cfg.margin, cfg.sampling, cfg.augment,
                            scans=train_scans, seed=cfg.seed, depth_map_size=depth_size)
    val_items = validation_items(cfg.data, model_cfg, cfg.sampling, val_scans, cfg.seed)
    warm = None
    if cfg.facing_warmup_views and "facing_head." in grown_parts and not cfg.resume:
        warm = warm_up_facing(model, ds, val_items, views=cfg.facing_warmup_views, steps=cfg.facing_warmup_steps,
                              lr=cfg.lr * cfg.grown_lr_scale, seed=cfg.seed, device=device)

    # The data order: per epoch a permutation (seed, epoch), split across ranks.
    per_step = cfg.batch_size * world
    steps_per_epoch = max(1, len(ds) // per_step)

    def order_from(step0: int) -> list[tuple[int, int]]:
        out_order = []
        for s in range(step0, cfg.steps):
            epoch, k = divmod(s, steps_per_epoch)
            perm = np.random.default_rng([cfg.seed, epoch]).permutation(len(ds))
            chunk = perm[k * per_step : (k + 1) * per_step]
            out_order += [(int(i), epoch) for i in chunk[rank * cfg.batch_size : (rank + 1) * cfg.batch_size]]
        return out_order

    loader = torch.utils.data.DataLoader(
        _Items(ds, order_from(step)), batch_size=cfg.batch_size, shuffle=False, num_workers=cfg.workers,
        collate_fn=_collate, persistent_workers=False,
    )
    log = open(out / "metrics.jsonl", "a", encoding="utf-8") if rank == 0 else None
    if rank == 0:
        write_json(asdict(cfg), out / "train_config.json", force=True)
        _log(log, {"event": "start", "step": step, "parameters": count_parameters(model), "world_size": world,
                   "device": str(device), "train_views": len(ds), "val_views": len(val_items),
                   "train_scans": len(train_scans), "val_scans": val_scans})
        if warm is not None:
            _log(log, {"event": "facing_warmup", "step": step, **warm})
    bar = None
    if rank == 0 and cfg.progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.steps, initial=step, desc="training", unit="step", dynamic_ncols=True)
    scores: dict = {}
    t0, running, running_depth, running_facing = time.perf_counter(), [], [], []
    model.train()
    stop_at = cfg.steps if cfg.stop_after is None else min(cfg.steps, step + cfg.stop_after)
    for batch in loader:
        if step >= stop_at:
            break
        for g in opt.param_groups:
            g["lr"] = _schedule(cfg, step) * g["lr_scale"]
        img, pts, lab = (batch[k].to(device, non_blocking=True) for k in ("image", "points", "labels"))
        img = img.contiguous(memory_format=memory_format)
        with torch.autocast(device_type=device_kind, dtype=torch.float16, enabled=use_amp):
            logits, depth, facing = model(img, pts)
        loss = occupancy_loss(logits, lab, cfg.loss)
        if facing:
            f_loss = facing_loss(facing, batch["facing"].to(device, non_blocking=True))
            running_facing.append(f_loss.item())
            loss = loss + cfg.facing_loss_weight * f_loss
        if depth:
            d_loss = depth_map_loss(depth, batch["depth"].to(device, non_blocking=True), model_cfg.depth_gap_unit,
                                    model_cfg.depth_quantiles)
            running_depth.append(d_loss.item())
            loss = loss + cfg.depth_loss_weight * d_loss
        if not torch.isfinite(loss):
            raise FloatingPointError(f"training diverged at step {step}: loss {loss.item()}")
        opt.zero_grad(set_to_none=True)
        scaler.scale(loss).backward()
        scaler.step(opt)
        scaler.update()
        step += 1
        running.append(loss.item())
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loss=f"{np.mean(running[-20:]):.4f}")
        if rank == 0 and step % cfg.log_every == 0:
            rec = {"event": "train", "step": step, "loss": float(np.mean(running)), "lr": _schedule(cfg, step - 1),
                   "seconds": time.perf_counter() - t0}
            if running_depth:  # the depth-map loss alone (the total above includes it, weighted)
                rec["depth_loss"] = float(np.mean(running_depth))
            if running_facing:
                rec["facing_loss"] = float(np.mean(running_facing))
            _log(log, rec)
            running, running_depth, running_facing = [], [], []
        last = step == stop_at
        if step % cfg.val_every == 0 or last:
            if rank == 0:
                scores = validate(model, val_items, device, memory_format=memory_format)
                _log(log, {"event": "val", "step": step, **scores, "seconds": time.perf_counter() - t0})
                if bar is not None:
                    bar.set_postfix(loss=f"{np.mean(running[-20:] or [0]):.4f}", val_iou=f"{scores['iou']:.3f}")
        if rank == 0 and (step % cfg.checkpoint_every == 0 or last):
            net = model.module if hasattr(model, "module") else model
            save_training_state(ckpt_path, net, opt, step, model_cfg, asdict(cfg))
            save_model(out / "model.safetensors", net, model_cfg,
                       {"step": step, "val": scores, "train_command": " ".join(sys.argv)})
    if bar is not None:
        bar.close()
    in_sync = _params_in_sync(model, dist) if dist is not None else True
    if log is not None:
        _log(log, {"event": "end", "step": step, "seconds": time.perf_counter() - t0, "world_size": world,
                   "params_in_sync": in_sync, **scores})
        log.close()
    if dist is not None:
        dist.barrier()
        dist.destroy_process_group()
    return scores


def _model_config(cfg: TrainConfig):
    if cfg.model_config is None:
        model_cfg = named_config(cfg.config)
    else:
        from .config import config_from_dict

        path = Path(cfg.model_config)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as e:
            raise InputError(f"model_config {path}: not a readable JSON file ({e})") from None
        model_cfg = config_from_dict(data, where=f"model_config {path}")
    if cfg.depth_quantiles:
        model_cfg = dataclasses.replace(model_cfg, depth_quantiles=tuple(cfg.depth_quantiles))
        model_cfg.validate()
    if cfg.widen == 1:
        return model_cfg
    return dataclasses.replace(widened_config(model_cfg, cfg.widen), name=f"{model_cfg.name}-x{cfg.widen}")


def _params_in_sync(model, dist) -> bool:
    """Whether every rank holds the same weights (DDP's promise), by comparing sums."""
    flat = torch.cat([p.detach().double().flatten() for p in model.parameters()])
    probe = torch.stack([flat.sum(), (flat * torch.arange(len(flat), dtype=torch.float64, device=flat.device)).sum() / len(flat)])
    lo, hi = probe.clone(), probe.clone()
    dist.all_reduce(lo, op=dist.ReduceOp.MIN)
    dist.all_reduce(hi, op=dist.ReduceOp.MAX)
    return bool(torch.equal(lo, hi))


def _log(fh, record: dict) -> None:
    fh.write(json.dumps(record, default=json_default) + "\n")
    fh.flush()


def main(argv: list[str] | None = None) -> int:
    """``python -m pifu.train`` (what ``torchrun`` launches): the same flags as ``recon train pifu``."""
    import argparse

    from recon.cliargs import add_dataclass_arguments, dataclass_from_args

    parser = argparse.ArgumentParser(prog="pifu.train", description=TrainConfig.__doc__)
    add_dataclass_arguments(parser, TrainConfig)
    args = parser.parse_args(argv)
    cfg = dataclass_from_args(TrainConfig, args)
    try:
        train(cfg)
    except InputError as e:
        print(f"pifu.train: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())

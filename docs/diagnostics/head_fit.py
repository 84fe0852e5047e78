"""Is the occupancy head what limits a PIFu model's fit? Fit a head alone on the frozen
encoder's features and see how far the loss falls.

    python docs/diagnostics/head_fit.py --cache FEATS.pt [--hidden 512 256 128 --grow] [--steps N] [--out M.safetensors]

The head's inputs (the last stack's pixel-aligned features, the depth encoding and the
depth gaps; :meth:`pifu.model.PixelAlignedIF._head_input`) are computed once, with the
encoder frozen, at the sample points of ``--views`` augmented training views (the
sampling of stages 5-6) and at those of the unaugmented validation views, and cached
in ``--cache`` (float16; 2,808 views of 4,096 points take 1.9 GB). The head then
trains on random batches of the cached points: the shipped head itself, or (``--hidden``)
a head of other widths, from scratch or (``--grow``) grown from the shipped one so that
it starts as the same function (new units get small random inputs and zero output
weights; the old units ignore them). Prints the balanced BCE loss and the IoU of the
inside labels at 0.5, on the training and validation points, before and after.
"""

import argparse
import dataclasses
import time
from pathlib import Path

import torch

from pifu.checkpoint import load_model, save_model
from pifu.data import AugmentConfig, SamplingConfig, SingleImageDataset
from pifu.model import OccupancyHead, build_model
from pifu.train import _split, binary_scores, occupancy_loss

#: the sampling of stages 5 and 6 (docs/PIFU.md, "The shipped checkpoint")
SAMPLING = SamplingConfig(points_per_view=4096, sigmas_m=(0.05, 0.01), uniform_fraction=0.1, hull_fraction=0.3,
                          column_fraction=0.1, cache_points=100_000)


def head_inputs(model, ds: SingleImageDataset, views: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(P, D) float16 head inputs and (P,) bool labels at the sample points of ``views``
    items of ``ds`` (epoch k // len(ds) for the k-th)."""
    feats, labels = [], []
    t = time.perf_counter()
    with torch.no_grad():
        for k in range(views):
            it = ds.item(k % len(ds), k // len(ds))
            img = it["image"][None]
            if model.cfg.encoder.channels >= 64:  # as in training and digitize
                img = img.contiguous(memory_format=torch.channels_last)
            maps = model.encode(img)
            pts = it["points"][None]
            zn = pts[..., 2]
            f = model._head_input(maps[-1], pts, zn, model.depth_features(zn))[0][0]  # (D, N)
            feats.append(f.T.half())
            labels.append(it["labels"] > 0.5)
            if k % 200 == 0:
                print(f"  features of view {k} of {views}: {time.perf_counter() - t:.0f} s", flush=True)
    return torch.cat(feats), torch.cat(labels)


def scores(head: OccupancyHead, feats: torch.Tensor, labels: torch.Tensor) -> dict[str, float]:
    with torch.no_grad():
        logits = torch.cat([head(feats[s:s + (1 << 18)].float().T[None], True)[0]
                            for s in range(0, len(feats), 1 << 18)])
    out = binary_scores(logits > 0, labels)
    out["loss"] = float(occupancy_loss([logits[None]], labels.float()[None], "bce-balanced"))
    return out


def grown_head(old: OccupancyHead, in_dim: int, cfg) -> OccupancyHead:
    """A wider head that computes what ``old`` does: each layer's old block is copied,
    the old units ignore the new ones, the new units start with inputs at a tenth of
    their initialisation and the output ignores them."""
    head = OccupancyHead(in_dim, cfg)
    if len(head.hidden) != len(old.hidden) or head.skips != old.skips:
        raise SystemExit("--grow: expected as many hidden layers and the same skip layers as the shipped head")
    with torch.no_grad():
        prev_old, prev_new = in_dim, in_dim
        for i, (lo, ln) in enumerate(zip(old.hidden, head.hidden)):
            w_old, w_new = lo.weight[..., 0], ln.weight[..., 0]  # (out, in)
            o = w_old.shape[0]
            if o > w_new.shape[0]:
                raise SystemExit("--grow: every layer must be at least as wide as the shipped head's")
            w_new.mul_(0.1)
            if i == 0:
                w_new[:o] = w_old
            else:
                w_new[:o, :prev_old] = w_old[:, :prev_old]
                w_new[:o, prev_old:prev_new] = 0
                if i in old.skips:  # the re-injected input follows the previous layer's units
                    w_new[:o, prev_new:] = w_old[:, prev_old:]
            ln.bias[:o] = lo.bias
            prev_old, prev_new = o, w_new.shape[0]
        head.out.weight.zero_()
        head.out.weight[:, :prev_old] = old.out.weight
        head.out.bias.copy_(old.out.bias)
    return head


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", default="pifu/weights/pifu_small.safetensors")
    ap.add_argument("--data", default="data/pifu/train_views", help="the training set (its last 2 scans validate)")
    ap.add_argument("--views", type=int, default=2808, help="augmented training views to cache (1,404 per epoch)")
    ap.add_argument("--cache", required=True, help="cache file of the head inputs (written if missing)")
    ap.add_argument("--hidden", type=int, nargs="+", default=None, help="hidden widths of a new head")
    ap.add_argument("--grow", action="store_true", help="grow the new head from the shipped one")
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--batch", type=int, default=32768, help="points per step")
    ap.add_argument("--lr", type=float, default=3e-4, help="Adam's rate (x0.1 for the last fifth)")
    ap.add_argument("--eval-every", type=int, default=250)
    ap.add_argument("--seed", type=int, default=10)
    ap.add_argument("--out", default=None, help="write the model with the fitted head here")
    a = ap.parse_args()
    torch.manual_seed(a.seed)
    model, info = load_model(Path(a.checkpoint))
    cfg = model.cfg
    cache = Path(a.cache)
    if cache.exists():
        d = torch.load(cache, weights_only=True)
    else:
        train_scans, val_scans = _split(Path(a.data), cfg.image_size, 2)
        common = dict(image_size=cfg.image_size, margin=cfg.margin, sampling=SAMPLING, depth_map_size=0)
        val = SingleImageDataset(Path(a.data), augment=None, scans=val_scans, seed=a.seed + 1, **common)
        train = SingleImageDataset(Path(a.data), augment=AugmentConfig(), scans=train_scans, seed=a.seed, **common)
        d = dict(zip(("val_feats", "val_labels"), head_inputs(model, val, len(val))))
        d.update(zip(("train_feats", "train_labels"), head_inputs(model, train, a.views)))
        torch.save(d, cache)
    ftr, ltr, fva, lva = d["train_feats"], d["train_labels"], d["val_feats"], d["val_labels"]
    print(f"{len(ltr)} training points, {len(lva)} validation points", flush=True)
    print("shipped head: train", scores(model.head, ftr, ltr), "val", scores(model.head, fva, lva), flush=True)
    hcfg = cfg.head if a.hidden is None else dataclasses.replace(cfg.head, hidden=tuple(a.hidden))
    if a.hidden is None:
        head = model.head
    elif a.grow:
        head = grown_head(model.head, cfg.feature_dim, hcfg)
        print("grown head at step 0: val", scores(head, fva, lva), flush=True)
    else:
        head = OccupancyHead(cfg.feature_dim, hcfg)
    opt = torch.optim.Adam(head.parameters(), lr=a.lr)
    gen = torch.Generator().manual_seed(a.seed)
    t = time.perf_counter()
    for step in range(a.steps):
        for g in opt.param_groups:
            g["lr"] = a.lr * (0.1 if step >= 0.8 * a.steps else 1.0)
        b = torch.randint(0, len(ltr), (a.batch,), generator=gen)
        loss = occupancy_loss([head(ftr[b].float().T[None], True)], ltr[b].float()[None], "bce-balanced")
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if (step + 1) % a.eval_every == 0:
            print(f"step {step + 1} ({time.perf_counter() - t:.0f} s): batch loss {loss.item():.4f}, val",
                  scores(head, fva, lva), flush=True)
    print("final: train", scores(head, ftr, ltr), "val", scores(head, fva, lva), flush=True)
    if a.out:
        new_cfg = dataclasses.replace(cfg, head=hcfg)
        out_model = build_model(new_cfg)
        state = {k: v for k, v in model.state_dict().items() if not k.startswith("head.")}
        state.update({"head." + k: v for k, v in head.state_dict().items()})
        out_model.load_state_dict(state)
        save_model(Path(a.out), out_model, new_cfg, {**info, "head_fit": vars(a)})
        print("wrote", a.out)


if __name__ == "__main__":
    main()

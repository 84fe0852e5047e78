"""Score a checkpoint on exactly the validation of a training run: the run's validation
scans, sampling and seed (its ``train_config.json`` and the ``val_scans`` of its
``metrics.jsonl`` start record), through ``pifu.train.validate``, the call the run logs.
Run on the run's own final weights, it gives the run's last ``val`` record.

    python docs/diagnostics/validate_checkpoint.py RUN CHECKPOINT [--threads N]
"""

import argparse
import dataclasses
import json
from pathlib import Path

import torch
from pifu.checkpoint import load_model
from pifu.data import SamplingConfig
from pifu.train import validate, validation_items


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run", type=Path, help="a `recon train pifu` run folder")
    ap.add_argument("checkpoint", type=Path, help="model.safetensors to score")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    cfg = json.loads((args.run / "train_config.json").read_text())
    start = json.loads((args.run / "metrics.jsonl").read_text().splitlines()[0])
    if start.get("event") != "start":
        raise SystemExit(f"{args.run}/metrics.jsonl: expected a start record first, got {start.get('event')!r}")
    names = {f.name for f in dataclasses.fields(SamplingConfig)}
    sampling = SamplingConfig(**{k: tuple(v) if isinstance(v, list) else v
                                 for k, v in cfg["sampling"].items() if k in names})
    model, _ = load_model(args.checkpoint)
    items = validation_items(Path(cfg["data"]), model.cfg, sampling, start["val_scans"], cfg["seed"])
    print(json.dumps(validate(model, items, torch.device("cpu"))))


if __name__ == "__main__":
    main()

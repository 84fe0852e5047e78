"""The training loop every method shares (see :mod:`recon.train`).

One process: ``train(task, cfg)``. Several (GPUs or nodes): the same program under
``torchrun`` (``WORLD_SIZE`` > 1): DDP over gloo on CPU or NCCL on CUDA, ``LOCAL_RANK``
picking the GPU. Rank 0 alone writes files, logs and validates. Resuming needs the run
folder on a file system every rank sees (each rank reads ``checkpoint.pt``).

Run folder ``RUN`` (rank 0 writes):

* ``train_config.json``: ``{"format", "trainer", "task"}``, written once when the run starts;
* ``checkpoint.pt``: the training state (:mod:`recon.train.checkpoint`);
* the method's model file (``task.save_model``, e.g. ``model.safetensors``);
* ``snapshots/step_<N>.safetensors`` with ``--snapshot-every N``: the model file at those
  steps, its info holding ``train_seconds`` (time in training steps so far);
* ``metrics.jsonl``: one JSON line per event (``start``, ``train``, ``val``, ``end``,
  ``diverged``), appended to on ``--resume``.
"""

from __future__ import annotations

import functools
import json
import math
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import torch

from recon.errors import InputError, ReconError
from recon.io import json_default, prepare_output_folder, to_json_values, write_json

from .checkpoint import load_checkpoint, save_checkpoint
from .config import RESUME_EXEMPT, RUN_FORMAT, TrainerConfig
from .errors import TrainingDiverged
from .task import ItemSource, TrainTask

__all__ = ["train", "resolve_device", "step_items", "config_differences", "MODEL_FILE", "SNAPSHOT_DIR"]

#: The model file's name in the run folder (what ``task.save_model`` is given).
MODEL_FILE = "model.safetensors"
#: Where ``--snapshot-every`` keeps ``step_<N>.safetensors`` in the run folder.
SNAPSHOT_DIR = "snapshots"


def _peak_rss_mb() -> float:
    """This process's peak resident memory so far (MiB; Linux reports KiB)."""
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def resolve_device(name: str = "auto") -> torch.device:
    """``auto``: CUDA when torch sees a GPU, else CPU. Under torchrun the GPU is the
    process's ``LOCAL_RANK``. Raises :class:`InputError` for ``cuda`` without a GPU."""
    if name not in ("auto", "cpu", "cuda"):
        raise InputError(f"device: expected 'auto', 'cpu' or 'cuda', got {name!r}")
    if name == "cuda" and not torch.cuda.is_available():
        raise InputError("device: cuda requested but torch sees no CUDA device")
    if name == "cpu" or not torch.cuda.is_available():
        return torch.device("cpu")
    local = int(os.environ.get("LOCAL_RANK", "0"))
    if local >= torch.cuda.device_count():
        raise InputError(f"LOCAL_RANK {local}: expected < {torch.cuda.device_count()}, the GPUs torch sees")
    return torch.device("cuda", local)


@functools.lru_cache(maxsize=4)
def _permutation(seed: int, epoch: int, n: int) -> np.ndarray:
    return np.random.default_rng([seed, epoch]).permutation(n)


def step_items(step: int, *, n_items: int, batch_size: int, seed: int, world: int = 1,
               rank: int = 0) -> list[tuple[int, int]]:
    """The ``(index, epoch)`` items rank ``rank`` of ``world`` trains on in update ``step``
    (0-based).

    Each epoch is a permutation of the ``n_items`` drawn from ``(seed, epoch)``; update
    ``step`` takes the next ``batch_size * world`` of it (a tail shorter than that is
    dropped, so that every batch lies in one epoch and every rank gets ``batch_size``
    items) and rank ``r`` its slice ``[r * batch_size, (r + 1) * batch_size)``. The
    order depends on the step alone, so a resumed run continues it, and 2 ranks of
    batch 2 see exactly the items of 1 rank of batch 4."""
    per_step = batch_size * world
    steps_per_epoch = n_items // per_step
    if steps_per_epoch < 1:
        raise InputError(f"batch_size: {batch_size} x {world} processes = {per_step} items per step, more than the "
                         f"{n_items} training items")
    epoch, k = divmod(step, steps_per_epoch)
    chunk = _permutation(seed, epoch, n_items)[k * per_step + rank * batch_size:][:batch_size]
    return [(int(i), epoch) for i in chunk]


class _StepItems(torch.utils.data.Dataset):
    """Position ``k`` -> the item of this rank's ``k``-th item from update ``start`` on, so
    that a sequential DataLoader (also with workers) yields exactly the steps' batches."""

    def __init__(self, source: ItemSource, *, start: int, stop: int, batch_size: int, seed: int, world: int,
                 rank: int):
        self.source, self.start, self.stop, self.batch_size = source, start, stop, batch_size
        self.seed, self.world, self.rank, self.n = seed, world, rank, len(source)

    def __len__(self) -> int:
        return (self.stop - self.start) * self.batch_size

    def __getitem__(self, k: int) -> dict:
        s, j = divmod(k, self.batch_size)
        index, epoch = step_items(self.start + s, n_items=self.n, batch_size=self.batch_size, seed=self.seed,
                                  world=self.world, rank=self.rank)[j]
        return self.source.item(index, epoch)


# ------------------------------------------------------------------ run records


def _flatten(obj, prefix: str = "") -> dict:
    if isinstance(obj, dict) and obj:
        out = {}
        for k, v in obj.items():
            out.update(_flatten(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    return {prefix: obj}


def config_differences(saved: dict, now: dict, exempt: frozenset[str] = RESUME_EXEMPT,
                       task_exempt: frozenset[str] = frozenset(), task_added: dict | None = None) -> list[str]:
    """``key: saved X, now Y`` for every setting that differs between two records
    ``{"trainer": ..., "task": ...}`` (nested keys dotted, e.g. ``task.model.hidden``),
    ignoring the trainer keys in ``exempt`` and the task keys (dotted, with everything
    under them) in ``task_exempt``. ``task_added`` maps task keys added after ``saved``
    was written to the value its run trained with (a key it lacks counts as that)."""
    skip = tuple(f"trainer.{k}" for k in exempt) + tuple(f"task.{k}" for k in task_exempt)
    a, b = _flatten(to_json_values(saved)), _flatten(to_json_values(now))
    for key, value in (_flatten(to_json_values(task_added)) if task_added else {}).items():
        a.setdefault(f"task.{key}", value)
    absent = "(absent)"
    out = []
    for key in sorted(set(a) | set(b)):
        if key.split(".")[0] == "format" or any(key == k or key.startswith(k + ".") for k in skip):
            continue
        x, y = a.get(key, absent), b.get(key, absent)
        if x != y:
            show = [v if v is absent else json.dumps(v) for v in (x, y)]
            out.append(f"{key}: saved {show[0]}, now {show[1]}")
    return out


def _looks_like_run(folder: Path) -> bool:
    return (folder / "train_config.json").is_file() or (folder / "checkpoint.pt").is_file()


def _clear_run(folder: Path) -> None:
    for entry in folder.iterdir():
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry)
        else:
            entry.unlink()


def _prepare_run(cfg: TrainerConfig, record: dict, world: int, task_exempt: frozenset[str],
                 task_added: dict | None = None) -> dict | None:
    """Rank 0's checks and folder work before anything trains. Returns the checkpoint's
    state on ``--resume`` (checked against ``record``), else None after clearing (with
    ``--force``) the folder and writing ``train_config.json``."""
    out = Path(cfg.output)
    ckpt = out / "checkpoint.pt"
    if cfg.resume:
        if not ckpt.is_file():
            raise InputError(f"--resume: {ckpt} does not exist (no run to continue in {out}); "
                             "drop --resume to start a run there")
        state = load_checkpoint(ckpt)
        try:
            saved = json.loads(state["config"])
        except json.JSONDecodeError as e:
            raise InputError(f"checkpoint {ckpt}: its config record is not JSON ({e})") from None
        diffs = config_differences(saved, record, task_exempt=task_exempt, task_added=task_added)
        if state["world_size"] != world:
            diffs.append(f"world_size (processes): saved {state['world_size']}, now {world}")
        if diffs:
            raise InputError(
                f"--resume: the training config differs from the run's in {out} ({ckpt.name}):\n  "
                + "\n  ".join(diffs)
                + "\na resumed run trains as it started; start a new run folder (or pass --force instead of "
                  "--resume to start this one over)"
            )
        return state
    if out.is_dir():
        entries = sorted(p.name for p in out.iterdir())
        if entries and not cfg.force:
            raise InputError(
                f"output {out}: holds files already ({len(entries)}, e.g. {entries[:3]}); pass --resume to continue "
                "its run or --force to clear it and start over"
            )
        if entries:
            if not _looks_like_run(out):
                raise InputError(
                    f"--force: {out} holds files but no training run (no train_config.json or checkpoint.pt), "
                    f"e.g. {entries[:3]}; recon clears only run folders: choose another --output or empty it yourself"
                )
            _clear_run(out)
    prepare_output_folder(out)
    write_json({"format": RUN_FORMAT, **record}, out / "train_config.json", force=True)
    return None


# ------------------------------------------------------------------ distributed


def _dist_setup(device: torch.device):
    """(rank, world, torch.distributed or None, whether this call created the process
    group): DDP when launched by torchrun, in a group the caller may have created."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1, None, False
    import torch.distributed as dist

    created = not dist.is_initialized()
    if created:
        dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
    return dist.get_rank(), dist.get_world_size(), dist, created


def _agree(dist, error: BaseException | None) -> None:
    """Every rank raises if rank 0's preparation failed, with rank 0's message (rather than
    the others waiting for it in the first collective until a timeout)."""
    if dist is None:
        if error is not None:
            raise error
        return
    box = [None if error is None else (isinstance(error, ReconError), str(error))]
    dist.broadcast_object_list(box, src=0)
    if error is not None:
        raise error
    if box[0] is not None:
        user_error, message = box[0]
        raise InputError(message) if user_error else RuntimeError(f"rank 0 failed to prepare the run: {message}")


def _params_in_sync(net: torch.nn.Module, dist, device: torch.device) -> bool:
    """Whether every rank holds the same weights and buffers (DDP's promise): rank-wise
    minimum and maximum of a few float64 probes of all floating-point state agree."""
    flat = torch.cat([t.detach().double().flatten() for t in net.state_dict().values() if t.is_floating_point()])
    ramp = torch.arange(len(flat), dtype=torch.float64, device=flat.device) / max(len(flat), 1)
    probe = torch.stack([flat.sum(), (flat * ramp).sum(), (flat * flat).sum()]).to(device)
    lo, hi = probe.clone(), probe.clone()
    dist.all_reduce(lo, op=dist.ReduceOp.MIN)
    dist.all_reduce(hi, op=dist.ReduceOp.MAX)
    return bool(torch.equal(lo, hi))


# ------------------------------------------------------------------ the loop


def _amp(cfg: TrainerConfig, device: torch.device) -> tuple[bool, torch.dtype, bool]:
    """(autocast on, its dtype, gradient scaler on). float16 needs the scaler (small
    gradients underflow); bfloat16 has float32's range and needs none."""
    if device.type == "cuda":
        return cfg.amp, torch.float16, cfg.amp
    if cfg.cpu_amp == "off":
        return False, torch.bfloat16, False
    fp16 = cfg.cpu_amp == "float16"
    return True, torch.float16 if fp16 else torch.bfloat16, fp16


def _log(fh, record: dict) -> None:
    fh.write(json.dumps(record, default=json_default) + "\n")
    fh.flush()


def _merge(record: dict, values: dict, what: str) -> dict:
    clash = sorted(set(record) & set(values))
    if clash:  # a task's naming bug, not a user error
        raise ValueError(f"{what} {clash} clash with the metrics.jsonl record's own keys {sorted(record)}")
    return {**record, **values}


class _Running:
    """Sums since the last train line (also checkpointed: a resumed run's first line
    covers the same steps as the uninterrupted run's)."""

    def __init__(self, state: dict | None = None):
        state = state or {}
        self.steps = int(state.get("steps", 0))
        self.loss = float(state.get("loss", 0.0))
        self.parts = {k: float(v) for k, v in state.get("parts", {}).items()}

    def add(self, loss: float, parts: dict[str, float]) -> None:
        self.steps += 1
        self.loss += loss
        for k, v in parts.items():
            self.parts[k] = self.parts.get(k, 0.0) + v

    def state(self) -> dict:
        return {"steps": self.steps, "loss": self.loss, "parts": dict(self.parts)}


def train(task: TrainTask, cfg: TrainerConfig) -> dict:
    """Run (or with ``cfg.resume`` continue) a training run of ``task``; returns the last
    validation scores (on every rank). Raises :class:`InputError` for bad settings or
    run folders and :class:`TrainingDiverged` for a non-finite loss."""
    cfg.validate()
    threads_before = torch.get_num_threads()  # restored after: a caller's later numbers stay its own
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    try:
        device = resolve_device(cfg.device)
        if device.type == "cuda":
            torch.cuda.set_device(device)
        rank, world, dist, created = _dist_setup(device)
        try:
            result = _train(task, cfg, device, rank, world, dist)
            if created and dist.is_initialized():
                # every rank is done before any tears the group down: a rank that destroys it
                # while another still talks to it aborts the process (gloo: "terminate called")
                dist.barrier()
            return result
        finally:
            if created and dist.is_initialized():
                dist.destroy_process_group()
    finally:
        torch.set_num_threads(threads_before)


def _train(task: TrainTask, cfg: TrainerConfig, device: torch.device, rank: int, world: int, dist) -> dict:
    out = Path(cfg.output)
    ckpt_path = out / "checkpoint.pt"
    record = to_json_values({"trainer": cfg.record(), "task": task.config_record()})
    state, error = None, None
    if rank == 0:
        try:
            state = _prepare_run(cfg, record, world, frozenset(getattr(task, "resume_exempt", ())),
                                 getattr(task, "resume_added", None))
        except Exception as e:  # noqa: BLE001 - handed to every rank by _agree, then raised
            error = e
    _agree(dist, error)
    if cfg.resume and rank != 0:
        state = load_checkpoint(ckpt_path)

    torch.manual_seed(cfg.seed)
    net = task.build_model().to(device)
    if state is None:
        init = getattr(task, "init_weights", None)
        if init is not None:
            init(net)
    opt = task.build_optimizer(net)
    autocast_on, autocast_dtype, scaler_on = _amp(cfg, device)
    scaler = torch.amp.GradScaler(device.type, enabled=scaler_on)
    step, scores, running = 0, {}, _Running()
    train_seconds = 0.0  # time in training steps, over every invocation of the run (no validation, no writing)
    if state is not None:
        try:
            net.load_state_dict(state["model"])
            opt.load_state_dict(state["optimizer"])
        except (RuntimeError, ValueError, KeyError) as e:  # the code's model changed under an unchanged record
            raise InputError(f"checkpoint {ckpt_path}: its model or optimizer state does not fit the model this "
                             f"version of the code builds ({str(e).splitlines()[0]})") from None
        if scaler_on and state["scaler"]:  # a run moved between devices keeps a fresh scaler
            scaler.load_state_dict(state["scaler"])
        step, scores, running = int(state["step"]), dict(state["val"]), _Running(state["running"])
        train_seconds = float(state.get("train_seconds", 0.0))
    stop_at = cfg.steps if cfg.stop_after is None else min(cfg.steps, step + cfg.stop_after)
    if step >= stop_at:  # a complete run resumed: nothing to do, nothing written
        return scores
    model = net
    if dist is not None:
        model = torch.nn.parallel.DistributedDataParallel(net, device_ids=[device.index] if device.type == "cuda" else None)

    source = task.dataset()
    n_items = len(source)
    step_items(0, n_items=n_items, batch_size=cfg.batch_size, seed=cfg.seed, world=world)  # refuses a set too small
    loader = torch.utils.data.DataLoader(
        _StepItems(source, start=step, stop=stop_at, batch_size=cfg.batch_size, seed=cfg.seed, world=world, rank=rank),
        batch_size=cfg.batch_size, shuffle=False, num_workers=cfg.workers, collate_fn=task.collate,
        # its own generator: the loader's seed draw must not consume torch's RNG, which the
        # checkpoint restores (otherwise a resumed run's random stream would shift)
        generator=torch.Generator().manual_seed(cfg.seed), pin_memory=device.type == "cuda",
    )

    log = bar = None
    t0 = time.perf_counter()
    t_line, steps_line = t0, 0
    try:
        if rank == 0:
            log = open(out / "metrics.jsonl", "a", encoding="utf-8")
            info = getattr(task, "start_info", None)
            _log(log, _merge({"event": "start", "step": step, "steps": cfg.steps, "resumed": state is not None,
                              "parameters": sum(p.numel() for p in net.parameters()), "world_size": world,
                              "device": str(device), "train_items": n_items},
                             info() if info is not None else {}, "start_info keys"))
            if cfg.progress:
                from tqdm import tqdm

                bar = tqdm(total=cfg.steps, initial=step, desc="training", unit="step", dynamic_ncols=True)
        if state is not None:  # last, so that nothing above shifts the resumed random stream
            torch.set_rng_state(state["rng"]["cpu"])
            if device.type == "cuda" and state["rng"].get("cuda") is not None:
                torch.cuda.set_rng_state(state["rng"]["cuda"], device)
        model.train()
        t_step = time.perf_counter()
        for batch in loader:
            lr = float(task.learning_rate(step))
            for g in opt.param_groups:
                g["lr"] = lr * g.get("lr_scale", 1.0)
            with torch.autocast(device_type=device.type, dtype=autocast_dtype, enabled=autocast_on):
                loss, parts = task.loss(model, batch, device)
            names = sorted(parts)
            # one collective: the mean over ranks of the loss and its parts (the whole
            # step's batch, for batch-mean losses), and a NaN on any rank stops them all
            values = torch.tensor([float(loss.detach()), *(float(parts[k]) for k in names)], dtype=torch.float64)
            if dist is not None:
                values = values.to(device)
                dist.all_reduce(values)
                values = (values / world).cpu()
            loss_mean, part_means = float(values[0]), dict(zip(names, values[1:].tolist()))
            if not math.isfinite(loss_mean):
                message = (f"training diverged at step {step + 1} of {cfg.steps}: loss {loss_mean} "
                           f"(the last checkpoint, {ckpt_path}, holds what came before; lower the learning rate, "
                           f"or turn mixed precision off)")
                if log is not None:
                    _log(log, {"event": "diverged", "step": step + 1, "loss": loss_mean, "parts": part_means})
                raise TrainingDiverged(message, step + 1)
            opt.zero_grad(set_to_none=True)
            scaler.scale(loss).backward()
            scaler.step(opt)
            scaler.update()
            step += 1
            steps_line += 1
            train_seconds += time.perf_counter() - t_step
            running.add(loss_mean, part_means)
            if bar is not None:
                bar.update(1)
                post = {"loss": f"{loss_mean:.4g}"}
                if scores:  # the task's first score
                    key = next(iter(scores))
                    post[key] = f"{scores[key]:.4g}"
                bar.set_postfix(post)
            if step % cfg.log_every == 0:
                if log is not None:
                    now = time.perf_counter()
                    parts_mean = {k: v / running.steps for k, v in running.parts.items()}
                    _log(log, _merge({"event": "train", "step": step, "loss": running.loss / running.steps,
                                      "lr": lr, "seconds": now - t0, "train_seconds": train_seconds,
                                      "steps_per_second": steps_line / max(now - t_line, 1e-9),
                                      "peak_rss_mb": _peak_rss_mb()},
                                     parts_mean, "loss part names"))
                    t_line, steps_line = now, 0
                running = _Running()
            last = step == stop_at
            if rank == 0 and (step % cfg.val_every == 0 or last):
                scores = _validate(task, net, device)
                _log(log, _merge({"event": "val", "step": step, "seconds": time.perf_counter() - t0}, scores,
                                 "validation score names"))
            if rank == 0 and (step % cfg.checkpoint_every == 0 or last):
                save_checkpoint(ckpt_path, {
                    "step": step, "world_size": world, "config": json.dumps(record),
                    "model": net.state_dict(), "optimizer": opt.state_dict(), "scaler": scaler.state_dict(),
                    "rng": {"cpu": torch.get_rng_state(),
                            "cuda": torch.cuda.get_rng_state(device) if device.type == "cuda" else None},
                    "val": dict(scores), "running": running.state(), "train_seconds": train_seconds,
                })
                task.save_model(out / MODEL_FILE, net, {"step": step, "val": dict(scores), "train_seconds": train_seconds,
                                                        "train_command": " ".join(sys.argv)})
            if rank == 0 and cfg.snapshot_every and step % cfg.snapshot_every == 0:
                snapshot = prepare_output_folder(out / SNAPSHOT_DIR) / f"step_{step:06d}.safetensors"
                task.save_model(snapshot, net, {"step": step, "val": dict(scores), "train_seconds": train_seconds,
                                                "train_command": " ".join(sys.argv)})
            if last:
                break
            t_step = time.perf_counter()
        if bar is not None:
            bar.close()
            bar = None
        in_sync = _params_in_sync(net, dist, device) if dist is not None else True
        if dist is not None:  # every rank returns rank 0's scores
            box = [scores]
            dist.broadcast_object_list(box, src=0)
            scores = box[0]
        if log is not None:
            _log(log, _merge({"event": "end", "step": step, "seconds": time.perf_counter() - t0,
                              "world_size": world, "params_in_sync": in_sync}, scores, "validation score names"))
        return scores
    finally:
        if bar is not None:
            bar.close()
        if log is not None:
            log.close()


def _validate(task: TrainTask, net: torch.nn.Module, device: torch.device) -> dict[str, float]:
    """Validation in eval mode under no_grad, with torch's RNG forked: how often a run
    validates must not change the random stream its training draws from."""
    devices = [device.index] if device.type == "cuda" else []
    net.eval()
    try:
        with torch.random.fork_rng(devices=devices), torch.no_grad():
            return {k: float(v) for k, v in task.validate(net, device).items()}
    finally:
        net.train()

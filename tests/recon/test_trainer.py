"""The shared trainer (recon.train) on a toy regression task: resume reproduces an
uninterrupted run bit for bit, config changes are refused on resume, run folders are
guarded, checkpoints load without unpickling code, DDP (2 gloo processes) matches one
process of the whole batch, CPU autocast, divergence and Ctrl-C.

Run as a script (``python tests/recon/test_trainer.py RUN BATCH STEPS``), this file
trains the toy task: what the DDP test launches under torchrun.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from recon.errors import InputError
from recon.train import (
    RESUME_EXEMPT,
    TrainerConfig,
    TrainingDiverged,
    TrainTask,
    config_differences,
    load_checkpoint,
    step_items,
    train,
)

DIM = 3
_W_TRUE = torch.tensor([[0.5], [-1.0], [2.0]])  # (DIM, 1): the function the toy model learns


class ToyItems:
    """``n`` items ``{"x": (DIM,), "y": (1,)}`` with y = x @ W + 0.5, x drawn afresh per
    ``(index, epoch)`` (as an augmentation would) and the same on every call."""

    def __init__(self, n: int, offset: int = 0):
        self.n, self.offset = n, offset

    def __len__(self) -> int:
        return self.n

    def item(self, index: int, epoch: int) -> dict:
        g = torch.Generator().manual_seed((self.offset + index) * 10_007 + epoch)
        x = torch.randn(DIM, generator=g)
        return {"x": x, "y": x @ _W_TRUE + 0.5, "index": index, "epoch": epoch}


@dataclasses.dataclass
class ToyTask(TrainTask):
    """An MLP regressing ToyItems; loss: the batch mean of the squared error."""

    lr: float = 1e-2
    hidden: int = 8
    dropout: float = 0.0
    optimizer: str = "adam"
    n_items: int = 24
    diverge_at_call: int | None = None  # the loss is NaN from this call on (0-based)
    interrupt_at_call: int | None = None  # Ctrl-C in this call
    data: str = "toy/data"  # where the items would come from (a folder may move)
    calls: int = dataclasses.field(default=0, compare=False)
    resume_exempt = frozenset({"data"})

    def config_record(self) -> dict:
        return {"lr": self.lr, "model": {"hidden": self.hidden, "dropout": self.dropout},
                "optimizer": self.optimizer, "n_items": self.n_items, "data": self.data}

    def build_model(self) -> torch.nn.Module:
        return torch.nn.Sequential(torch.nn.Linear(DIM, self.hidden), torch.nn.Tanh(),
                                   torch.nn.Dropout(self.dropout), torch.nn.Linear(self.hidden, 1))

    def build_optimizer(self, model):
        if self.optimizer == "sgd":
            return torch.optim.SGD(model.parameters(), lr=self.lr, momentum=0.9)
        return torch.optim.Adam(model.parameters(), lr=self.lr)

    def learning_rate(self, step: int) -> float:
        return self.lr * (0.1 if step >= 8 else 1.0)

    def dataset(self) -> ToyItems:
        return ToyItems(self.n_items)

    def collate(self, items: list[dict]) -> dict:
        return {"x": torch.stack([it["x"] for it in items]),  # (B, DIM)
                "y": torch.stack([it["y"] for it in items]),  # (B, 1)
                "index": torch.tensor([it["index"] for it in items])}

    def loss(self, model, batch, device):
        k, self.calls = self.calls, self.calls + 1
        if k == self.interrupt_at_call:
            raise KeyboardInterrupt
        pred = model(batch["x"].to(device)).float()  # (B, 1)
        err = pred - batch["y"].to(device)
        mse = (err ** 2).mean()
        if self.diverge_at_call is not None and k >= self.diverge_at_call:
            mse = mse * float("nan")
        return mse, {"mse": float(mse.detach()), "mae": float(err.detach().abs().mean())}

    def validate(self, model, device) -> dict[str, float]:
        torch.rand(1)  # draws from torch's RNG, as a task sampling validation points would
        items = ToyItems(16, offset=1000)
        batch = self.collate([items.item(i, 0) for i in range(len(items))])
        err = model(batch["x"].to(device)).float() - batch["y"].to(device)
        return {"val_mse": float((err ** 2).mean()), "val_mae": float(err.abs().mean())}

    def save_model(self, path: Path, model, info: dict) -> None:
        from safetensors.torch import save_file

        from recon.io import atomic_output

        with atomic_output(path, force=True, suffixes=None) as tmp:
            save_file({k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}, str(tmp),
                      metadata={"info": json.dumps(info)})


@pytest.fixture(autouse=True)
def _keep_torch_threads():
    """The trainer sets torch's thread count (--threads); later tests get theirs back."""
    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)


def _cfg(run: Path, **kw) -> TrainerConfig:
    base = dict(output=run, steps=12, batch_size=4, log_every=2, val_every=4, checkpoint_every=4, progress=False,
                threads=1)
    return TrainerConfig(**{**base, **kw})


def _log(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


def _assert_same_state(a: dict, b: dict) -> None:
    """Model and optimizer states equal bit for bit."""
    assert a["model"].keys() == b["model"].keys()
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    sa, sb = a["optimizer"]["state"], b["optimizer"]["state"]
    assert sa.keys() == sb.keys() and sa
    for p in sa:
        for k in sa[p]:
            va, vb = sa[p][k], sb[p][k]
            assert torch.equal(va, vb) if torch.is_tensor(va) else va == vb, (p, k)
    assert a["optimizer"]["param_groups"] == b["optimizer"]["param_groups"]


# ------------------------------------------------------------------ data order and config


def test_step_items_two_ranks_see_the_items_of_one_big_batch():
    for step in range(12):  # 24 items / 4 per step: 6 steps per epoch, 2 epochs
        whole = step_items(step, n_items=24, batch_size=4, seed=3)
        split = [it for r in range(2) for it in step_items(step, n_items=24, batch_size=2, seed=3, world=2, rank=r)]
        assert split == whole and len(whole) == 4
        assert {e for _, e in whole} == {step // 6}
    epoch0 = [i for s in range(6) for i, _ in step_items(s, n_items=24, batch_size=4, seed=3)]
    epoch1 = [i for s in range(6, 12) for i, _ in step_items(s, n_items=24, batch_size=4, seed=3)]
    assert sorted(epoch0) == sorted(epoch1) == list(range(24)) and epoch0 != epoch1  # each epoch its own order
    # a tail shorter than a step is dropped: 10 items, 4 per step -> 2 steps per epoch
    assert step_items(2, n_items=10, batch_size=4, seed=0)[0][1] == 1
    with pytest.raises(InputError, match="more than the 3 training items"):
        step_items(0, n_items=3, batch_size=2, seed=0, world=2)


def test_config_validation_and_flags_and_a_light_import():
    for bad, match in [(dict(steps=0), "steps: expected a positive integer, got 0"),
                       (dict(workers=-1), "workers: expected an integer >= 0, got -1"),
                       (dict(stop_after=0), "stop_after"),
                       (dict(cpu_amp="fp8"), "cpu_amp"),
                       (dict(resume=True, force=True), "--resume and --force")]:
        with pytest.raises(InputError, match=match):
            _cfg(Path("x"), **bad).validate()
    import argparse

    from recon.cliargs import add_dataclass_arguments, dataclass_from_args

    parser = argparse.ArgumentParser()
    add_dataclass_arguments(parser, TrainerConfig)
    for action in parser._actions[1:]:
        assert action.help and "\n" not in action.help, action.dest
    cfg = dataclass_from_args(TrainerConfig, parser.parse_args(["-o", "run", "--stop-after", "5", "--no-amp"]))
    assert cfg == TrainerConfig(output=Path("run"), stop_after=5, amp=False)
    assert RESUME_EXEMPT <= {f.name for f in dataclasses.fields(TrainerConfig)}
    code = "import sys, recon.train, recon.train.config; print('torch' in sys.modules)"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.stdout.strip() == "False", res.stderr


# ------------------------------------------------------------------ resume


def test_resume_after_stop_reproduces_the_uninterrupted_run(tmp_path):
    # dropout draws from torch's RNG each step and the rate drops at step 8: the resume
    # must restore the RNG, the optimizer and the schedule's step exactly
    task = dict(dropout=0.2)
    torch.set_num_threads(2)
    full = train(ToyTask(**task), _cfg(tmp_path / "full"))  # at --threads 1
    assert torch.get_num_threads() == 2  # the caller's thread count is back: its later numbers stay its own
    train(ToyTask(**task), _cfg(tmp_path / "part", stop_after=5))
    assert load_checkpoint(tmp_path / "part" / "checkpoint.pt")["step"] == 5
    # resumed in two more invocations, with other resume-exempt settings (workers load the data)
    train(ToyTask(**task), _cfg(tmp_path / "part", resume=True, stop_after=4, workers=1, progress=True))
    resumed = train(ToyTask(**task), _cfg(tmp_path / "part", resume=True, threads=2))
    assert resumed == full  # the final validation's scores, exactly
    a, b = load_checkpoint(tmp_path / "full" / "checkpoint.pt"), load_checkpoint(tmp_path / "part" / "checkpoint.pt")
    assert a["step"] == b["step"] == 12
    _assert_same_state(a, b)
    log_a, log_b = _log(tmp_path / "full"), _log(tmp_path / "part")
    assert [r["event"] for r in log_b].count("start") == 3  # appended
    trains = lambda log: [(r["step"], r["loss"], r["mse"], r["mae"], r["lr"]) for r in log if r["event"] == "train"]
    assert trains(log_a) == trains(log_b)  # the same losses, also across the resume boundaries (step 5 and 9)
    end_a, end_b = log_a[-1], log_b[-1]
    assert end_a["event"] == end_b["event"] == "end" and end_a["val_mse"] == end_b["val_mse"] == full["val_mse"]
    # a complete run resumed has nothing to do and writes nothing
    before = (tmp_path / "part" / "metrics.jsonl").read_bytes()
    assert train(ToyTask(**task), _cfg(tmp_path / "part", resume=True)) == full
    assert (tmp_path / "part" / "metrics.jsonl").read_bytes() == before
    info = json.loads(__import__("safetensors").safe_open(str(tmp_path / "part" / "model.safetensors"), "pt")
                      .metadata()["info"])
    assert info["step"] == 12 and info["val"] == full and "train_command" in info


class _RecordsTheDefaultModel(ToyTask):
    def config_record(self) -> dict:
        return ToyTask().config_record()


def test_resume_refuses_a_changed_config(tmp_path):
    run = tmp_path / "run"
    train(ToyTask(), _cfg(run, stop_after=4))
    saved = (run / "train_config.json").read_bytes()
    with pytest.raises(InputError, match=r"task\.lr: saved 0\.01, now 0\.02") as e:
        train(ToyTask(lr=0.02), _cfg(run, resume=True))
    assert "new run folder" in str(e.value)
    with pytest.raises(InputError) as e:
        train(ToyTask(hidden=4), _cfg(run, resume=True, steps=20))
    assert "task.model.hidden: saved 8, now 4" in str(e.value) and "trainer.steps: saved 12, now 20" in str(e.value)
    with pytest.raises(InputError, match=r"trainer\.val_every: saved 4, now 3"):
        train(ToyTask(), _cfg(run, resume=True, val_every=3))
    # a model changed in the code while its record stayed the same
    with pytest.raises(InputError, match="does not fit the model"):
        train(_RecordsTheDefaultModel(hidden=4), _cfg(run, resume=True))
    assert (run / "train_config.json").read_bytes() == saved
    assert load_checkpoint(run / "checkpoint.pt")["step"] == 4
    # resume-exempt settings may change; train_config.json keeps the run's own
    train(ToyTask(data="moved/data"), _cfg(run, resume=True, stop_after=2, progress=True, threads=2, workers=1))
    assert load_checkpoint(run / "checkpoint.pt")["step"] == 6
    assert (run / "train_config.json").read_bytes() == saved
    stored = json.loads(saved)
    assert stored["format"] == "recon-train-run/1" and stored["task"] == ToyTask().config_record()
    assert stored["trainer"]["output"] == str(run) and stored["trainer"]["stop_after"] == 4


def test_config_differences_name_nested_keys_and_skip_exempt_ones():
    saved = {"trainer": {"steps": 10, "stop_after": 2}, "task": {"model": {"hidden": 8, "depth": 2}, "data": "a"}}
    now = {"trainer": {"steps": 10, "stop_after": None}, "task": {"model": {"hidden": 4}, "data": "b"}}
    assert config_differences(saved, now) == ["task.data: saved \"a\", now \"b\"",
                                              "task.model.depth: saved 2, now (absent)",
                                              "task.model.hidden: saved 8, now 4"]
    assert config_differences(saved, now, task_exempt=frozenset({"model", "data"})) == []
    assert config_differences(saved, now, exempt=frozenset())[-1] == "trainer.stop_after: saved 2, now null"
    # a setting added since the run was saved counts as the value that run trained with
    now = {"trainer": saved["trainer"], "task": {**saved["task"], "loss": {"weight": 0.5}}}
    assert config_differences(saved, now, task_added={"loss": {"weight": 0.5}}) == []
    assert config_differences(saved, now, task_added={"loss": {"weight": 1.0}}) == [
        "task.loss.weight: saved 1.0, now 0.5"]
    assert config_differences(saved, now) == ["task.loss.weight: saved (absent), now 0.5"]


def test_resume_needs_a_checkpoint(tmp_path):
    with pytest.raises(InputError, match=r"--resume: .*checkpoint\.pt does not exist"):
        train(ToyTask(), _cfg(tmp_path / "nothing", resume=True))


# ------------------------------------------------------------------ run folders


def test_a_folder_with_files_is_refused_and_force_clears_only_runs(tmp_path):
    user = tmp_path / "mine"
    user.mkdir()
    (user / "notes.txt").write_text("keep me")
    with pytest.raises(InputError) as e:
        train(ToyTask(), _cfg(user))
    assert str(user) in str(e.value) and "--resume" in str(e.value) and "--force" in str(e.value)
    with pytest.raises(InputError, match="no training run"):
        train(ToyTask(), _cfg(user, force=True))
    assert (user / "notes.txt").read_text() == "keep me"
    with pytest.raises(InputError, match="parent"):  # recon creates the run folder, not a tree of them
        train(ToyTask(), _cfg(tmp_path / "a" / "b"))

    run = tmp_path / "run"
    train(ToyTask(lr=0.05), _cfg(run, steps=8))
    (run / "stale.txt").write_text("from the old run")
    (run / "renders").mkdir()
    (run / "renders" / "old.png").write_bytes(b"png")
    with pytest.raises(InputError, match="holds files already"):
        train(ToyTask(), _cfg(run))
    train(ToyTask(), _cfg(run, force=True, steps=4))
    assert sorted(p.name for p in run.iterdir()) == ["checkpoint.pt", "metrics.jsonl", "model.safetensors",
                                                     "train_config.json"]
    log = _log(run)
    assert [r["event"] for r in log].count("start") == 1 and log[-1]["step"] == 4
    assert json.loads((run / "train_config.json").read_text())["task"]["lr"] == 0.01


# ------------------------------------------------------------------ checkpoints


class _MakesFile:
    """Unpickling this would create ``path``: what a crafted checkpoint could do."""

    def __init__(self, path: Path):
        self.path = str(path)

    def __reduce__(self):
        return (Path.touch, (Path(self.path),))


def test_checkpoint_crafted_to_run_code_or_corrupt_is_refused(tmp_path):
    run = tmp_path / "run"
    train(ToyTask(), _cfg(run, steps=4))
    good = (run / "checkpoint.pt").read_bytes()
    marker = tmp_path / "pwned"
    state = load_checkpoint(run / "checkpoint.pt")
    state["payload"] = _MakesFile(marker)
    torch.save(state, run / "checkpoint.pt")
    with pytest.raises(InputError, match="refused, it holds objects other than tensors"):
        load_checkpoint(run / "checkpoint.pt")
    with pytest.raises(InputError, match="refused"):
        train(ToyTask(), _cfg(run, resume=True, steps=4))
    assert not marker.exists()
    for name, data in [("truncated", good[: len(good) // 2]), ("garbage", b"not a checkpoint" * 8), ("empty", b"")]:
        (run / "checkpoint.pt").write_bytes(data)
        with pytest.raises(InputError, match="not a readable training checkpoint"):
            load_checkpoint(run / "checkpoint.pt")
    torch.save({"format": "recon-pifu-model/1", "step": 3}, run / "checkpoint.pt")
    with pytest.raises(InputError, match="expected a dict of format 'recon-train-checkpoint/1'"):
        load_checkpoint(run / "checkpoint.pt")


def test_ctrl_c_leaves_the_last_checkpoint_intact(tmp_path, monkeypatch):
    run = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        train(ToyTask(interrupt_at_call=6), _cfg(run))
    assert load_checkpoint(run / "checkpoint.pt")["step"] == 4
    # interrupted while writing the next checkpoint: the previous one stays whole
    real_save = torch.save

    def save_then_interrupt(obj, f, *a, **kw):
        real_save(obj, f, *a, **kw)
        raise KeyboardInterrupt

    monkeypatch.setattr(torch, "save", save_then_interrupt)
    with pytest.raises(KeyboardInterrupt):
        train(ToyTask(), _cfg(run, resume=True))
    monkeypatch.setattr(torch, "save", real_save)
    assert load_checkpoint(run / "checkpoint.pt")["step"] == 4
    assert sorted(p.name for p in run.iterdir()) == ["checkpoint.pt", "metrics.jsonl", "model.safetensors",
                                                     "train_config.json"]  # no temporary file left
    assert train(ToyTask(), _cfg(run, resume=True)) == train(ToyTask(), _cfg(tmp_path / "whole"))


def test_a_diverging_loss_stops_with_the_step(tmp_path):
    run = tmp_path / "run"
    with pytest.raises(TrainingDiverged, match="training diverged at step 7 of 12: loss nan") as e:
        train(ToyTask(diverge_at_call=6), _cfg(run))
    assert e.value.step == 7 and isinstance(e.value, ValueError)
    assert load_checkpoint(run / "checkpoint.pt")["step"] == 4
    last = _log(run)[-1]
    assert last["event"] == "diverged" and last["step"] == 7


# ------------------------------------------------------------------ mixed precision


def test_cpu_autocast_bfloat16_and_float16_with_scaler(tmp_path):
    bf = train(ToyTask(), _cfg(tmp_path / "bf16", steps=6, cpu_amp="bfloat16", stop_after=3))
    state = load_checkpoint(tmp_path / "bf16" / "checkpoint.pt")
    assert state["scaler"] == {} and all(map(lambda v: v == v, bf.values()))  # no scaler for bfloat16
    assert all(r["loss"] == r["loss"] for r in _log(tmp_path / "bf16") if r["event"] == "train")
    train(ToyTask(), _cfg(tmp_path / "bf16", steps=6, cpu_amp="bfloat16", resume=True))
    assert load_checkpoint(tmp_path / "bf16" / "checkpoint.pt")["step"] == 6
    # float16 runs the gradient scaler as on CUDA: its first steps overflow at scale 2^16
    # and are skipped, so a resume that lost the scaler's state would skip again
    train(ToyTask(), _cfg(tmp_path / "fp16_full", steps=6, cpu_amp="float16"))
    train(ToyTask(), _cfg(tmp_path / "fp16", steps=6, cpu_amp="float16", stop_after=3))
    mid = load_checkpoint(tmp_path / "fp16" / "checkpoint.pt")
    assert mid["scaler"]["scale"] < 65536.0
    train(ToyTask(), _cfg(tmp_path / "fp16", steps=6, cpu_amp="float16", resume=True))
    _assert_same_state(load_checkpoint(tmp_path / "fp16_full" / "checkpoint.pt"),
                       load_checkpoint(tmp_path / "fp16" / "checkpoint.pt"))


# ------------------------------------------------------------------ DDP


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_ddp_processes_of_batch_2_match_one_of_batch_4(tmp_path):
    steps = 10
    cmd_tail = [str(Path(__file__).resolve()), str(tmp_path / "ddp"), "2", str(steps)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    for attempt in range(2):  # the free port can be taken between choosing and binding it
        cmd = [sys.executable, "-m", "torch.distributed.run", "--nnodes", "1", "--nproc_per_node", "2",
               "--master_addr", "127.0.0.1", "--master_port", str(_free_port()), *cmd_tail]
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=180, env=env,
                             cwd=Path(__file__).resolve().parents[2])
        if res.returncode == 0 or "address already in use" not in res.stderr.lower():
            break
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-4000:]
    single = train(_ddp_task(), _cfg(tmp_path / "one", steps=steps, batch_size=4))
    a = load_checkpoint(tmp_path / "ddp" / "checkpoint.pt")
    b = load_checkpoint(tmp_path / "one" / "checkpoint.pt")
    assert a["step"] == b["step"] == steps and a["world_size"] == 2
    for k in b["model"]:
        assert torch.allclose(a["model"][k], b["model"][k], rtol=0, atol=1e-6), k
    assert not torch.allclose(a["model"]["0.weight"], _ddp_task().build_model()[0].weight, atol=1e-3)  # it trained
    log = _log(tmp_path / "ddp")
    start, end = log[0], log[-1]
    assert start["world_size"] == 2 and end["world_size"] == 2 and end["params_in_sync"] is True
    assert end["val_mse"] == pytest.approx(single["val_mse"], rel=1e-5)
    ddp_losses = [r["loss"] for r in log if r["event"] == "train"]
    one_losses = [r["loss"] for r in _log(tmp_path / "one") if r["event"] == "train"]
    assert ddp_losses == pytest.approx(one_losses, rel=1e-5)  # the logged loss is the whole step's batch mean
    with pytest.raises(InputError, match="world_size \\(processes\\): saved 2, now 1"):
        train(_ddp_task(), _cfg(tmp_path / "ddp", steps=steps, batch_size=2, resume=True))


def _ddp_task() -> ToyTask:
    return ToyTask(optimizer="sgd", lr=0.05)


def _main(argv: list[str] | None = None) -> int:
    """Train the DDP test's toy task (under torchrun: one of its processes)."""
    parser = argparse.ArgumentParser()
    parser.add_argument("run", type=Path)
    parser.add_argument("batch_size", type=int)
    parser.add_argument("steps", type=int)
    args = parser.parse_args(argv)
    train(_ddp_task(), _cfg(args.run, steps=args.steps, batch_size=args.batch_size))
    return 0


if __name__ == "__main__":
    sys.exit(_main())


def _info(path: Path) -> dict:
    from safetensors import safe_open

    with safe_open(str(path), "pt") as fh:
        return json.loads(fh.metadata()["info"])


def test_snapshots_keep_the_model_of_every_nth_step_with_its_training_time(tmp_path):
    """--snapshot-every keeps step_<N>.safetensors whose weights are the model at step N
    (a run stopped there saves the same ones) and whose training time grows; turning it
    on for a resume is allowed (it changes nothing of the training)."""
    from safetensors.torch import load_file

    run = tmp_path / "run"
    train(ToyTask(), _cfg(run, stop_after=6, snapshot_every=3))
    train(ToyTask(), _cfg(run, resume=True, snapshot_every=4))
    names = sorted(p.name for p in (run / "snapshots").iterdir())
    assert names == ["step_000003.safetensors", "step_000006.safetensors", "step_000008.safetensors",
                     "step_000012.safetensors"]
    infos = [_info(run / "snapshots" / n) for n in names]
    assert [i["step"] for i in infos] == [3, 6, 8, 12]
    seconds = [i["train_seconds"] for i in infos]
    assert all(0 < a < b for a, b in zip(seconds, seconds[1:])), seconds
    # the snapshot at step 6 is the model a run stopped at step 6 saves
    other = tmp_path / "other"
    train(ToyTask(), _cfg(other, stop_after=6))
    a, b = load_file(str(run / "snapshots" / "step_000006.safetensors")), load_file(str(other / "model.safetensors"))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    # the training time carries over the resume and train lines report peak memory
    assert _info(run / "model.safetensors")["train_seconds"] == seconds[-1]
    lines = [r for r in _log(run) if r["event"] == "train"]
    assert all(r["peak_rss_mb"] > 0 and r["train_seconds"] > 0 for r in lines)
    with pytest.raises(InputError, match="snapshot_every"):
        _cfg(tmp_path / "bad", snapshot_every=0).validate()

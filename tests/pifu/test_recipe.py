"""Recipes (recon.recipe): the shipped recipe's commands are all valid recon commands, its
first training stage runs for a few steps, finished steps are skipped, bad files are named."""

import json

import pytest

from recon.cli import build_parser, main
from recon.errors import InputError
from recon.recipe import load_recipe, shipped_recipe


def test_every_step_of_the_shipped_recipe_is_a_valid_command(tmp_path):
    recipe = load_recipe(shipped_recipe("pifu-small"))
    kinds = [s.kind for s in recipe.steps]
    assert kinds[0] == "data" and "train" in kinds and kinds[-2:] == ["calibrate", "bench"]
    for step in recipe.steps:
        words = step.words(tmp_path, tmp_path)
        assert all("{" not in w for w in words)
        ns = build_parser(words).parse_args(words)  # argparse exits on an unknown flag or a bad value
        assert ns.command_cls is not None
    # each training stage after the first starts from the one before it
    train = [s for s in recipe.steps if s.kind == "train"]
    for before, after in zip(train, train[1:]):
        words = after.words(tmp_path, tmp_path)
        assert words[words.index("--init-weights") + 1] == str(tmp_path / before.name / "model.safetensors")


def test_the_segmenter_and_normal_net_recipes_share_the_pifu_data_and_bench_held_out_scans(tmp_path):
    """Their data steps are pifu-small's own commands (one --data folder serves all three),
    and each benches on the held-out scans, never on what it trained on."""
    pifu_small = {s.name: s.words(tmp_path, tmp_path) for s in load_recipe(shipped_recipe("pifu-small")).steps}
    for name in ("person-segmenter", "normals-small"):
        steps = {s.name: s for s in load_recipe(shipped_recipe(name)).steps}
        for step in steps.values():
            words = step.words(tmp_path, tmp_path)
            assert build_parser(words).parse_args(words).command_cls is not None
            if step.kind == "data" and step.name in pifu_small:
                assert words == pifu_small[step.name]
        train = steps["train"].words(tmp_path, tmp_path)
        assert str(tmp_path / "train_") in train[2]
        for bench in (s for s in steps.values() if s.kind == "bench"):
            words = bench.words(tmp_path, tmp_path)
            assert any(w.startswith(str(tmp_path / "heldout_")) for w in words)


def _three_scan_set(tiny_set, root):
    """A set of three scans (links to the tiny set's one), as the recipe's validation split needs."""
    views = root / "train_views"
    views.mkdir(parents=True)
    scan = next(p for p in tiny_set.iterdir() if p.is_dir())
    for name in ("scan_00000", "scan_00001", "scan_00002"):
        (views / name).symlink_to(scan, target_is_directory=True)
    return root


def test_first_stage_runs_a_few_steps_and_finished_steps_are_skipped(tiny_set, tmp_path, capsys):
    data = _three_scan_set(tiny_set, tmp_path / "data")
    work = tmp_path / "work"
    args = ["recipe", "pifu-small", "-o", str(work), "--data", str(data), "--only", "stage1", "--steps", "2"]
    assert main(args) == 0
    run = work / "stage1"
    config = json.loads((run / "train_config.json").read_text())
    assert config["trainer"]["steps"] == 2 and config["task"]["val_scans"] == ["scan_00001", "scan_00002"]
    assert (run / "model.safetensors").is_file()
    done = json.loads((run / ".recipe_done.json").read_text())
    assert done["smoke_steps"] == 2 and "--steps" in done["command"]
    assert not (work / "train_scans").exists()  # --data: the data steps are skipped
    capsys.readouterr()
    assert main(args) == 0
    assert "stage1: done already" in capsys.readouterr().out
    # a training step interrupted after its checkpoint (no done marker yet) continues with --resume
    (run / ".recipe_done.json").unlink()
    assert main(args) == 0
    assert "--resume" in capsys.readouterr().out and (run / ".recipe_done.json").is_file()
    # one stopped before its first checkpoint has nothing to continue: it starts over
    (run / ".recipe_done.json").unlink()
    (run / "checkpoint.pt").unlink()
    assert main(args) == 0
    assert "--force" in capsys.readouterr().out and (run / "checkpoint.pt").is_file()
    assert main(["recipe", "pifu-small", "-o", str(work), "--only", "stage9"]) == 2
    assert "not steps of pifu-small" in capsys.readouterr().err


@pytest.mark.parametrize("text, message", [
    ('name = "r"\n', "at least one"),
    ('name = "r"\n[[step]]\nname = "a"\nkind = "magic"\ncommand = ["eval"]\n', "kind 'magic'"),
    ('name = "r"\n[[step]]\nname = "a"\nkind = "data"\n', "exactly the keys"),
    ('name = "r"\n[[step]]\nname = "a b"\nkind = "data"\ncommand = ["x"]\n', "name 'a b'"),
    ('name = "r"\n[[step]]\nname = "a"\nkind = "data"\ncommand = "synth scans"\n', "a list of words"),
    ('name = [', "not a readable TOML"),
])
def test_bad_recipe_files_are_named(tmp_path, text, message):
    path = tmp_path / "r.toml"
    path.write_text(text)
    with pytest.raises(InputError, match=message):
        load_recipe(path)


def test_unknown_placeholders_and_recipes_are_named(tmp_path):
    path = tmp_path / "r.toml"
    path.write_text('name = "r"\n[[step]]\nname = "a"\nkind = "data"\ncommand = ["synth", "{nowhere}"]\n')
    with pytest.raises(InputError, match="unknown placeholder"):
        load_recipe(path).steps[0].words(tmp_path, tmp_path)
    with pytest.raises(InputError, match="no method ships a recipe"):
        shipped_recipe("nothing-like-it")

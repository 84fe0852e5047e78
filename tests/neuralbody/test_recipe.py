"""The benchmark recipe Neural Body ships (neuralbody/recipes/nb-bench.toml): every step
is a valid recon command, and the ablations compare like with like."""

from recon.cli import build_parser
from recon.recipe import load_recipe, shipped_recipe


def test_every_step_of_the_benchmark_recipe_is_a_valid_command(tmp_path):
    recipe = load_recipe(shipped_recipe("nb-bench"))
    steps = {s.name: s.words(tmp_path, tmp_path) for s in recipe.steps}
    for words in steps.values():
        assert all("{" not in w for w in words)
        assert build_parser(words).parse_args(words).command_cls is not None  # argparse exits on a bad flag
    runs = [s.name for s in recipe.steps if s.kind == "train" and not s.name.startswith("main")]
    assert runs == ["frames_1", "frames_5", "frames_15", "frames_30", "views_1", "views_2", "no_mask_loss", "entropy",
                    "sdf"]

    def value(words, flag, n=1):
        i = words.index(flag)
        return words[i + 1:i + 1 + n]

    # equal steps for every ablation run, each scored on frame 0 from the same cameras,
    # through its own calibration
    assert {value(steps[r], "--steps")[0] for r in runs} == {"1500"}
    for r in runs:
        bench, cal = steps[f"{r}_bench"], steps[f"{r}_calibrated"]
        assert value(bench, "--frames") == ["0"] and value(bench, "--views", 4) == ["1", "3", "5", "7"]
        assert bench[2] == value(cal, "-o")[0] and cal[2] == str(tmp_path / r / "model.safetensors")
    def values(words, flag):
        rest = words[words.index(flag) + 1:]
        return rest[:next((i for i, w in enumerate(rest) if w.startswith("--")), len(rest))]

    assert [len(values(steps[r], "--frames")) for r in ("frames_1", "frames_5", "frames_15")] == [1, 5, 15]
    assert "--frames" not in steps["frames_30"] and [values(steps[r], "--views") for r in ("views_1", "views_2")] == [
        ["0"], ["0", "4"]]
    # the runs measured before the entropy term became the default pin it off; the main
    # run with it is the main run with that one value changed
    assert all(value(steps[r], "--opacity-entropy-weight") == ["0"]
               for r in ("main", "frames_1", "frames_5", "frames_15", "frames_30", "views_1", "views_2",
                         "no_mask_loss", "sdf"))
    main_words, entropy = steps["main"], steps["main_entropy"]
    i = main_words.index("--opacity-entropy-weight")
    assert entropy == [w.replace("/main", "/main_entropy") for w in main_words[:i + 1]] + ["0.01"] + [
        w.replace("/main", "/main_entropy") for w in main_words[i + 2:]]
    # the loss and geometry runs are the frames-30 run with one flag added (entropy: its value changed)
    reference = steps["frames_30"]
    for run, flag in (("no_mask_loss", ["--mask-loss-weight", "0"]), ("sdf", ["--geometry", "sdf"])):
        words = steps[run]
        i = words.index(flag[0])
        assert words[i:i + 2] == flag and words[:i] + words[i + 2:] == [w.replace("frames_30", run) for w in reference]
    words = steps["entropy"]
    i = words.index("--opacity-entropy-weight")
    assert words[i + 1] == "0.01" and words[:i + 1] + ["0"] + words[i + 2:] == [
        w.replace("frames_30", "entropy") for w in reference]

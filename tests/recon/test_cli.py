"""`recon` CLI smoke tests: verbs, outputs, stats record and clear errors."""

import json
import subprocess
import sys

import numpy as np
import pytest
import trimesh

from recon.cli import main
from recon.io import read_mesh


def test_help_lists_verbs(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "extract" in out and "bench" in out and "Extract a mesh from a field" in out


def test_help_shows_each_default_and_an_empty_one_as_none():
    import argparse
    from dataclasses import dataclass, field

    from recon.cliargs import add_dataclass_arguments

    @dataclass
    class Options:
        names: tuple[str, ...] = field(default=(), metadata={"help": "names to keep"})
        sizes: tuple[int, ...] = field(default=(2, 3), metadata={"help": "sizes"})

    parser = argparse.ArgumentParser()
    add_dataclass_arguments(parser, Options)
    text = " ".join(parser.format_help().split())
    assert "names to keep (default: none)" in text and "sizes (default: 2 3)" in text


def test_a_nested_config_takes_the_defaults_its_field_names():
    """A method's command can give the shared trainer its own defaults (Neural Body: one
    frame a step), which a flag still overrides; a default for no field is refused."""
    import argparse
    from dataclasses import dataclass, field

    import pytest

    from recon.cliargs import add_dataclass_arguments, dataclass_from_args

    @dataclass
    class Inner:
        batch_size: int = field(default=4, metadata={"help": "items"})
        seed: int = 0

    @dataclass
    class Outer:
        inner: Inner = field(metadata={"defaults": {"batch_size": 1}})

    @dataclass
    class Plain:
        inner: Inner

    def parse(cls, argv):
        parser = argparse.ArgumentParser()
        add_dataclass_arguments(parser, cls)
        return dataclass_from_args(cls, parser.parse_args(argv))

    assert parse(Outer, []).inner == Inner(batch_size=1) and parse(Plain, []).inner == Inner(batch_size=4)
    assert parse(Outer, ["--batch-size", "3"]).inner.batch_size == 3

    # a default_factory's own values are the flags' defaults (digitize keeps only the largest component)
    @dataclass
    class Made:
        inner: Inner = field(default_factory=lambda: Inner(seed=7), metadata={"defaults": {"batch_size": 2}})

    assert parse(Made, []).inner == Inner(batch_size=2, seed=7) and parse(Made, ["--seed", "1"]).inner.seed == 1
    from recon.cli import build_parser

    words = ["digitize", "x.png", "-o", "x.ply"]
    assert build_parser(words).parse_args(words).command_cls is not None
    from recon.cliargs import dataclass_from_args as build
    from recon.commands import DigitizeCommand
    from recon.post import digitize_post

    assert build(DigitizeCommand, build_parser(words).parse_args(words)).post == digitize_post()

    @dataclass
    class Wrong:
        inner: Inner = field(metadata={"defaults": {"batch": 1}})

    with pytest.raises(TypeError, match=r"no fields \['batch'\]"):
        parse(Wrong, [])


def test_verb_summaries_are_the_command_docstrings():
    """recon --help lists each verb by a summary written in the CLI's table, so that it
    imports nothing; the table must say what the class itself says."""
    from recon.cli import GROUPS, VERBS, resolve
    from recon.cliargs import describe

    table = dict(VERBS)
    for verbs in (g[1] for g in GROUPS.values()):
        table.update({f"sub {k}": v for k, v in verbs.items()})
    for name, (target, summary) in table.items():
        assert describe(resolve(target)) == summary, name


@pytest.mark.parametrize("argv, forbidden", [
    (["--help"], ("torch", "trimesh", "pifu", "eval", "recon.extract")),
    (["extract", "--help"], ("torch", "trimesh", "pifu", "eval", "recon.render")),
    (["bench", "--help"], ("torch", "pifu", "eval")),
])
def test_help_imports_only_what_the_verb_needs(argv, forbidden):
    code = ("import sys\nfrom recon.cli import main\ntry:\n    main(%r)\nexcept SystemExit:\n    pass\n"
            "print('MODULES', ' '.join(sorted(sys.modules)))" % (argv,))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    loaded = set(out.rsplit("MODULES", 1)[1].split())
    assert not [m for m in forbidden if m in loaded or any(x.startswith(m + ".") for x in loaded)]


def test_console_module_runs():
    proc = subprocess.run([sys.executable, "-m", "recon.cli", "extract", "--help"], capture_output=True, text=True)
    assert proc.returncode == 0
    assert "--resolution" in proc.stdout and "--smooth" in proc.stdout and "--stats" in proc.stdout


@pytest.mark.parametrize("suffix", [".ply", ".obj", ".glb"])
def test_extract_writes_mesh_and_stats(tmp_path, suffix, capsys):
    out, stats = tmp_path / f"torus{suffix}", tmp_path / "stats.json"
    rc = main(["extract", "--field", "torus", "--resolution", "48", "-o", str(out), "--stats", str(stats)])
    assert rc == 0
    mesh = read_mesh(out)
    assert mesh.is_watertight and mesh.volume > 0
    record = json.loads(stats.read_text())
    ext = record["extraction"]
    for key in ("evaluations", "dense_evaluations", "seconds"):
        assert key in ext
    # isotropic grid over the torus' flat box: 48 points along the longest axes
    assert ext["grid_shape"][0] == ext["grid_shape"][2] == 48 and ext["grid_shape"][1] < 48
    assert ext["dense_evaluations"] == int(np.prod(ext["grid_shape"]))
    assert record["watertight"] is True and record["faces"] == len(mesh.faces)
    assert ext["evaluations"] < ext["dense_evaluations"]
    assert record["seconds"]["total"] == pytest.approx(sum(v for k, v in record["seconds"].items() if k != "total"))
    assert "wrote" in capsys.readouterr().out


def test_extract_dense_with_post_processing(tmp_path):
    out, stats = tmp_path / "s.ply", tmp_path / "s.json"
    rc = main(["extract", "--field", "sphere", "--resolution", "40", "--dense", "--smooth", "taubin",
               "--decimate-faces", "2000", "-o", str(out), "--stats", str(stats)])  # fmt: skip
    assert rc == 0
    record = json.loads(stats.read_text())
    ext = record["extraction"]
    assert ext["mode"] == "dense" and ext["evaluations"] == ext["dense_evaluations"] == 40**3
    assert abs(record["faces"] - 2000) <= 20 and record["watertight"]
    assert [s["name"] for s in record["post"]["steps"]][-1] in ("normals", "compute_normals", "reorient")


def test_mesh_field_round_trip(tmp_path):
    src = tmp_path / "sphere.ply"
    trimesh.creation.icosphere(subdivisions=3, radius=0.4).export(src)
    out = tmp_path / "re.ply"
    assert main(["extract", "--field", f"mesh:{src}", "--resolution", "48", "-o", str(out)]) == 0
    r = np.linalg.norm(read_mesh(out).vertices, axis=1)
    assert abs(np.median(r) - 0.4) < 0.01


def test_existing_output_is_not_overwritten(tmp_path, capsys):
    out = tmp_path / "x.ply"
    out.write_bytes(b"precious")
    assert main(["extract", "--field", "sphere", "--resolution", "16", "-o", str(out)]) == 2
    assert out.read_bytes() == b"precious"
    assert "--force" in capsys.readouterr().err
    assert main(["extract", "--field", "sphere", "--resolution", "16", "-o", str(out), "--force"]) == 0
    assert read_mesh(out).is_watertight


@pytest.mark.parametrize(
    "args, message",
    [
        (["--field", "cone"], "expected one of sphere, box, torus, capsules or mesh:PATH"),
        (["--field", "sphere", "--level", "3"], "lies outside the field's value range"),
        (["--field", "sphere", "--bounds", "0", "0", "0", "1", "0", "1"], "zero-volume"),
        (["--field", "sphere", "--bounds", "2", "2", "2", "3", "3", "3"], "no surface in its bounds"),
        (["--field", "sphere", "--resolution", "3"], "resolution: expected an integer >= 8"),
        (["--field", "sphere", "--dense", "--resolution", "300", "--memory-limit-gb", "0.01"], "needs about"),
    ],
)
def test_bad_input_messages(tmp_path, capsys, args, message):
    out = tmp_path / "o.ply"
    assert main(["extract", *args, "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("recon: error:") and message in err
    assert not out.exists()


def test_unreadable_mesh_file(tmp_path, capsys):
    bad = tmp_path / "bad.ply"
    bad.write_bytes(b"not a mesh at all")
    assert main(["extract", "--field", f"mesh:{bad}", "-o", str(tmp_path / "o.ply")]) == 2
    assert str(bad) in capsys.readouterr().err


def test_bad_output_suffix(tmp_path, capsys):
    assert main(["extract", "--field", "sphere", "-o", str(tmp_path / "o.stl")]) == 2
    assert ".obj" in capsys.readouterr().err


def test_eval_pair_and_folders(tmp_path, capsys):
    pred_dir, gt_dir = tmp_path / "pred", tmp_path / "gt"
    pred_dir.mkdir()
    gt_dir.mkdir()
    for name, r_pred in (("a", 0.40), ("b", 0.42)):
        trimesh.creation.icosphere(subdivisions=3, radius=r_pred).export(pred_dir / f"{name}.ply")
        trimesh.creation.icosphere(subdivisions=3, radius=0.40).export(gt_dir / f"{name}.ply")
    out = tmp_path / "m.json"
    fast = ["--samples", "10000", "--normal-resolution", "64", "--iou-uniform", "5000", "--iou-near", "5000"]
    assert main(["eval", str(pred_dir / "b.ply"), str(gt_dir / "b.ply"), "--json", str(out), *fast]) == 0
    record = json.loads(out.read_text())
    assert abs(record["chamfer_cm"] - 2.0) < 0.1 and "Chamfer" in capsys.readouterr().out
    assert main(["eval", str(pred_dir), str(gt_dir), "--output-dir", str(tmp_path), *fast]) == 0
    assert (tmp_path / "metrics.csv").is_file() and (tmp_path / "metrics.md").is_file()
    out = capsys.readouterr().out
    assert "| a |" in out and "| mean |" in out and "evaluated 2 of 2 pairs" in out  # the table, without --output-dir too
    # a pair that fails and names on one side only: listed on stderr, exit 1
    (pred_dir / "c.ply").write_text("not a mesh")
    trimesh.creation.icosphere(subdivisions=2, radius=0.4).export(gt_dir / "c.ply")
    trimesh.creation.icosphere(subdivisions=2, radius=0.4).export(gt_dir / "d.ply")
    assert main(["eval", str(pred_dir), str(gt_dir), *fast]) == 1
    captured = capsys.readouterr()
    assert "evaluated 2 of 3 pairs" in captured.out and "| mean |" in captured.out
    assert "failed: c:" in captured.err and "unmatched GT without prediction: d" in captured.err
    assert main(["eval", str(pred_dir), str(gt_dir / "a.ply")]) == 2
    assert "expected two mesh files or two folders" in capsys.readouterr().err


def test_extraction_hints_name_flags_the_extracting_verbs_have(capsys):
    """The extractor's error hints (no surface, over the memory limit) name flags; every
    verb that extracts must offer each of them."""
    import re
    from pathlib import Path

    import recon.extract

    hints = set(re.findall(r"--[a-z][a-z-]+", Path(recon.extract.__file__).read_text()))
    assert {"--coarse-resolution", "--memory-limit-gb", "--dense"} <= hints
    for verb in ("extract", "digitize"):
        with pytest.raises(SystemExit):
            main([verb, "--help"])
        text = capsys.readouterr().out
        assert not [h for h in hints if h not in text], verb


@pytest.mark.skipif(__import__("torch").cuda.is_available(), reason="needs a torch without CUDA")
def test_device_choices_are_checked(tmp_path, capsys):
    from pathlib import Path

    rgb = str(Path(__file__).parents[2] / "examples" / "digitize" / "rgb.png")
    for verb in (["digitize", rgb, "-o", str(tmp_path / "a.ply")],
                 ["bench", "digitize", "--output-dir", str(tmp_path / "b")]):
        with pytest.raises(SystemExit) as exc:
            main([*verb, "--device", "foo"])
        assert exc.value.code == 2 and "invalid choice: 'foo'" in capsys.readouterr().err
    assert main(["digitize", rgb, "-o", str(tmp_path / "a.ply"), "--device", "cuda"]) == 2
    assert "cuda requested but torch sees no CUDA device" in capsys.readouterr().err
    assert not (tmp_path / "a.ply").exists()


def test_extract_of_an_inside_out_mesh_turns_it_around(tmp_path, capsys):
    from recon.io import write_mesh

    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    inverted = trimesh.Trimesh(sphere.vertices, sphere.faces[:, ::-1], process=False)
    assert inverted.volume < 0
    write_mesh(inverted, tmp_path / "inverted.ply")
    out = tmp_path / "out.ply"
    assert main(["extract", "--field", f"mesh:{tmp_path / 'inverted.ply'}", "--resolution", "32", "-o", str(out)]) == 0
    assert "inside-out" in capsys.readouterr().err
    mesh = read_mesh(out)
    assert mesh.is_watertight and mesh.volume == pytest.approx(sphere.volume, rel=0.05)


@pytest.mark.parametrize("argv", [
    ["bench", "extract", "--resolutions", "3", "--output-dir", "{out}"],
    ["bench", "digitize", "--views", "{tmp}/nowhere", "--output-dir", "{out}"],
    ["bench", "video", "{tmp}/no.safetensors", "--output-dir", "{out}"],
    ["bench", "video-step", "{tmp}/no_video", "--output-dir", "{out}"],
    ["bench", "video-curve", "{tmp}/no_run", "--output-dir", "{out}"],
    ["train", "pifu", "{tmp}/nowhere", "-o", "{out}"],
    ["train", "neuralbody", "{tmp}/nowhere", "-o", "{out}"],
    ["synth", "scans", "--voxel-size", "5", "-o", "{out}"],
])
def test_rejected_runs_leave_no_output_folder(tmp_path, capsys, argv):
    out = tmp_path / "out"
    assert main([a.format(out=out, tmp=tmp_path) for a in argv]) == 2
    assert "recon: error:" in capsys.readouterr().err and not out.exists()


def test_bench_extract_repeat_counts_runs(tmp_path, capsys):
    out = tmp_path / "rep"
    assert main(["bench", "extract-repeat", "--field", "sphere", "--resolution", "24", "--runs", "2",
                 "--load-workers", "0", "--output-dir", str(out)]) == 0
    record = json.loads((out / "bench_extract_repeat.json").read_text())
    assert record["runs"] == 2 and record["failures"] == [] and "0 of 2 adaptive runs differ" in capsys.readouterr().out


def test_ctrl_c_message_is_the_jobs_own_or_the_generic_one(monkeypatch, capsys, tmp_path):
    from recon.commands import ExtractCommand
    from recon.errors import Interrupted

    def interrupt(self, exc):
        raise exc

    for exc, text in ((KeyboardInterrupt(), "interrupted; no partial output was left behind"),
                      (Interrupted("3 of 5 items are complete"), "interrupted; 3 of 5 items are complete")):
        monkeypatch.setattr(ExtractCommand, "main", lambda self, exc=exc: interrupt(self, exc))
        assert main(["extract", "--field", "sphere", "-o", str(tmp_path / "s.ply")]) == 130
        assert text in capsys.readouterr().err

"""`recon synth scans`: parallel, resumable scan sets."""

import json

import pytest

from eval.synth import ScanSetConfig, scan_folder_name, write_scan_set
from recon.cli import main
from recon.errors import InputError


def test_scan_set_parallel_and_resumable(tmp_path):
    out = tmp_path / "scans"
    counts = write_scan_set(out, ScanSetConfig(count=2, seed=11, workers=2, tiny=True), progress=False)
    assert counts["written"] == 2 and counts["skipped"] == 0
    metas = [json.loads((out / scan_folder_name(i) / "meta.json").read_text()) for i in range(2)]
    assert [m["seed"] for m in metas] == [11, 12]
    # an interrupted scan (no meta.json) is redone; finished ones are skipped
    (out / scan_folder_name(1) / "meta.json").unlink()
    ply = (out / scan_folder_name(0) / "scan.ply").read_bytes()
    counts = write_scan_set(out, ScanSetConfig(count=2, seed=11, workers=2, tiny=True), progress=False)
    assert counts["written"] == 1 and counts["skipped"] == 1
    assert (out / scan_folder_name(0) / "scan.ply").read_bytes() == ply


def test_cli_and_bad_input(tmp_path, capsys):
    assert main(["synth", "scans", "--count", "1", "--tiny", "--workers", "1", "-o", str(tmp_path / "s")]) == 0
    assert "1 scans written" in capsys.readouterr().out
    assert main(["synth", "single-image", str(tmp_path / "s"), "-o", str(tmp_path / "set"),
                 "--yaw-step-deg", "180", "--resolutions", "32", "--workers", "1"]) == 0  # fmt: skip
    assert (tmp_path / "set" / scan_folder_name(0) / "views").is_dir()
    assert main(["synth", "scans", "--count", "0", "-o", str(tmp_path / "t")]) == 2
    assert "count: expected at least 1" in capsys.readouterr().err
    with pytest.raises(InputError, match="parent"):
        write_scan_set(tmp_path / "no" / "x", ScanSetConfig(count=1))


def test_resume_checks_the_settings_and_cleans_up(tmp_path, capsys, monkeypatch):
    out = tmp_path / "s"
    assert main(["synth", "scans", "--count", "1", "--seed", "3", "--tiny", "--workers", "1", "-o", str(out)]) == 0
    assert json.loads((out / "synth.json").read_text()) == {"seed": 3, "tiny": True, "voxel_size": None}
    capsys.readouterr()
    # another seed into the same folder: refused, naming what differs
    assert main(["synth", "scans", "--count", "2", "--seed", "50", "--tiny", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "made with seed 3 (this run: 50)" in err and "--force" in err
    # a folder from before the record: the scans' own seeds are checked
    (out / "synth.json").unlink()
    assert main(["synth", "scans", "--count", "2", "--seed", "50", "--tiny", "-o", str(out)]) == 2
    assert "seed 3 (scan_00000 has seed 3; this run: 50)" in capsys.readouterr().err
    # a temporary file left by a kill mid-write is removed; a larger count extends the set
    stale = out / scan_folder_name(0) / ".scan.ply.ab12cd34.tmp.ply"
    stale.write_bytes(b"half a mesh")
    monkeypatch.setattr("eval.synth._make_scan", lambda seed, folder, tiny, voxel: {"seconds": 0.0, "seed": seed})
    assert main(["synth", "scans", "--count", "2", "--seed", "3", "--tiny", "--workers", "1", "-o", str(out)]) == 0
    assert not stale.exists() and "1 scans written, 1 already complete" in capsys.readouterr().out


def test_rejected_and_interrupted_runs_say_what_they_left(tmp_path, capsys, monkeypatch):
    out = tmp_path / "bad"
    assert main(["synth", "scans", "--count", "1", "--voxel-size", "5", "-o", str(out)]) == 2
    assert "voxel_size: expected metres" in capsys.readouterr().err and not out.exists()

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr("eval.synth.run_jobs", interrupted)
    assert main(["synth", "scans", "--count", "2", "--tiny", "-o", str(tmp_path / "s")]) == 130
    assert "interrupted; 0 of 2 scans are complete" in capsys.readouterr().err

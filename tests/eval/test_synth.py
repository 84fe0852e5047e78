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

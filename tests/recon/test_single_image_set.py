"""The single-image set reader (recon.single_image_set) on a layout made by hand."""

import json

import pytest

from recon.errors import InputError
from recon.single_image_set import file_name, list_views, pose_name, scan_names


def _set(root, scans=("scan_b", "scan_a"), yaws=(0, 90, 180, 270), sizes=(256, 512), unfinished=("scan_a", 270)):
    for scan in scans:
        d = root / scan
        (d / "views").mkdir(parents=True)
        (d / "scan.ply").write_bytes(b"")
        (d / "meta.json").write_text(json.dumps({"spec": {"pose": {"kind": "walk", "name": None}}}))
        for yaw in yaws:
            v = d / "views" / f"y{yaw:05.1f}_p+00.0"
            v.mkdir()
            for r in sizes:
                (v / file_name("rgb", r)).write_bytes(b"")
            if (scan, yaw) != unfinished:
                (v / "view.json").write_text("{}")
    (root / "not_a_scan").mkdir()
    return root


def test_views_in_order_with_steps_limits_and_sizes(tmp_path):
    root = _set(tmp_path)
    assert scan_names(root) == ["scan_a", "scan_b"]
    views = list_views(root, 512, exact=True)
    assert [(v.scan, v.view[:6]) for v in views][:3] == [("scan_a", "y000.0"), ("scan_a", "y090.0"), ("scan_a", "y180.0")]
    assert len(views) == 7  # scan_a's yaw 270 is not finished
    v = views[0]
    assert v.image == v.view_dir / "rgb_512.png" and v.mask.name == "mask_512.png" and v.camera.name == "camera_512.json"
    assert v.gt == root / "scan_a" / "scan.ply"
    assert [v.view[:6] for v in list_views(root, 512, ["scan_b"], view_step=2)] == ["y000.0", "y180.0"]
    assert len(list_views(root, 512, views_per_scan=1)) == 2
    # the nearest size at least the one asked for, else the largest
    assert {v.resolution for v in list_views(root, 300)} == {512}
    assert {v.resolution for v in list_views(root, 128)} == {256}
    assert {v.resolution for v in list_views(root, 1024)} == {512}
    assert pose_name(root / "scan_a") == "walk" and pose_name(root / "not_a_scan") == "unknown"


def test_missing_sets_scans_and_sizes_are_named(tmp_path):
    root = _set(tmp_path)
    with pytest.raises(InputError, match="no rgb_1024.png"):
        list_views(root, 1024, exact=True)
    with pytest.raises(InputError, match=r"no scans \['scan_z'\]"):
        list_views(root, 512, ["scan_z"])
    with pytest.raises(InputError, match="no such folder"):
        list_views(tmp_path / "nowhere", 512)
    with pytest.raises(InputError, match="view_step >= 1"):
        list_views(root, 512, view_step=0)
    with pytest.raises(ValueError, match="kind: expected one of"):
        file_name("albedo", 512)

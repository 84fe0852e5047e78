"""Tiny single-image sets (a stick figure; naked anny walkers) and a tiny model config."""

import json

import numpy as np
import pytest

from pifu.config import EncoderConfig, HeadConfig, PifuConfig


def _tiny_config(image_size: int = 64) -> PifuConfig:
    cfg = PifuConfig(
        name="tiny",
        image_size=image_size,
        encoder=EncoderConfig(stacks=2, depth=1, channels=32, stem_channels=16, downsample=2, groups=4),
        head=HeadConfig(hidden=(64, 32), skip_layers=(1,)),
    )
    cfg.validate()
    return cfg


@pytest.fixture(scope="session")
def tiny_config():
    """A factory of tiny model configs (tests only)."""
    return _tiny_config


@pytest.fixture(scope="session")
def tiny_set(tmp_path_factory):
    from eval.datasets import SingleImageSetConfig, write_single_image_set
    from recon.extract import extract
    from recon.field import CapsulesField
    from recon.io import write_mesh

    root = tmp_path_factory.mktemp("pifu_data")
    scan = root / "scans" / "stick_000"
    scan.mkdir(parents=True)
    mesh = extract(CapsulesField.stick_figure(), resolution=64).mesh
    write_mesh(mesh, scan / "scan.ply")
    (scan / "meta.json").write_text(json.dumps({"what": "stick figure (recon.field.CapsulesField.stick_figure)"}))
    views = root / "views"
    write_single_image_set([scan], views, SingleImageSetConfig(yaw_step_deg=90, resolutions=(128,), workers=1),
                           progress=False)
    return views


STRIDES = {"stride_0": (0.0, 1.0), "stride_1": (np.pi, 1.0), "stride_2": (0.0, 0.4), "heldout": (np.pi / 2, 1.6)}


@pytest.fixture(scope="session")
def stride_set(tmp_path_factory):
    """Naked anny bodies of one subject walking (the scan is the body itself): three
    training strides, and a held-out one (the widest, legs apart in depth), 4 views at 128 px."""
    import json

    import trimesh

    from eval.datasets import SingleImageSetConfig, write_single_image_set
    from pifu.body_features import main_component
    from recon.body import AnnyBody, Phenotype, walk_pose
    from recon.io import write_mesh

    root = tmp_path_factory.mktemp("strides")
    body, phenotype = AnnyBody(), Phenotype()
    dirs = []
    for name, (phase, stride) in STRIDES.items():
        posed = body.pose(phenotype, walk_pose(phase, stride=stride))
        v, f = main_component(posed.vertices, posed.faces)
        d = root / "scans" / name
        d.mkdir(parents=True)
        write_mesh(trimesh.Trimesh(v, f, process=False), d / "scan.ply")
        (d / "meta.json").write_text(json.dumps({"phenotype": phenotype.to_dict(), "pose": {
            "rotations": posed.pose.to_dict()}}))
        dirs.append(d)
    write_single_image_set(dirs, root / "views", SingleImageSetConfig(yaw_step_deg=90, resolutions=(128,), workers=1),
                           progress=False)
    return root / "views"

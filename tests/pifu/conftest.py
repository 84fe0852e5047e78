"""A tiny single-image set (a stick figure, 4 views at 128 px) and a tiny model config."""

import json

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


@pytest.fixture()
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

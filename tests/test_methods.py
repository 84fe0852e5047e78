"""Every registered method offers the same package-level surface (recon.methods), and
its shipped model goes through the one pipeline from its public API alone."""

from pathlib import Path

import numpy as np
import pytest

from recon.errors import InputError

from recon.methods import METHODS, load_method, method_names
from recon.pipeline import MethodField, field_to_mesh

EXAMPLE = Path(__file__).parents[1] / "examples" / "digitize"


@pytest.mark.parametrize("name", sorted(METHODS))
def test_each_method_offers_the_common_surface(name):
    module = load_method(name)
    for attr in ("Config", "named_config", "build_model", "train", "load", "SHIPPED_CHECKPOINT"):
        assert hasattr(module, attr), f"{name} lacks {attr}"
    for attr in ("train", "load", "build_model", "named_config"):
        assert callable(getattr(module, attr)), f"{name}.{attr} is not a function"  # not a submodule shadowing it
    entry = METHODS[name]
    from recon.cli import resolve

    assert resolve(entry.train_command).__doc__.strip().splitlines()[0] == entry.train_summary


def test_image_methods_build_their_named_configs():
    for name in method_names("image"):
        module = load_method(name)
        cfg = module.named_config("small")
        assert isinstance(cfg, module.Config)
        assert sum(p.numel() for p in module.build_model(cfg).parameters()) > 0


@pytest.mark.parametrize("name", method_names("image"))
def test_image_methods_digitize_the_example_through_the_pipeline(name):
    from recon.camera import load_camera
    from recon.extract import ExtractConfig

    method = load_method(name, "image")
    if not method.SHIPPED_CHECKPOINT.is_file():  # a method whose model is not shipped yet says so by name
        with pytest.raises(InputError, match="shipped .* is missing; pass --checkpoint"):
            method.load()
        return
    model = method.load()
    source = model.field(EXAMPLE / "rgb.png", EXAMPLE / "mask.png", load_camera(EXAMPLE / "camera.json"))
    assert isinstance(source, MethodField) and source.to_world is not None and source.colors is not None
    result = field_to_mesh(source, ExtractConfig(resolution=64))
    assert result.mesh.is_watertight and len(result.mesh.faces) > 100
    assert result.mesh.visual.vertex_colors.shape == (len(result.mesh.vertices), 4)
    # in the camera's world frame, where the example scan stands (feet near y = 0, about 1.7 m tall)
    lo, hi = result.mesh.bounds
    assert -0.15 < lo[1] < 0.15 and 1.4 < hi[1] - lo[1] < 2.0, (lo, hi)
    assert np.isfinite(result.record["seconds"]["total"])


def test_unknown_methods_are_refused_by_name():
    from recon.errors import InputError

    with pytest.raises(InputError, match=r"expected a registered image method \(pifu, pifuhd, body-guided\), got 'nerf'"):
        load_method("nerf", "image")
    with pytest.raises(InputError, match="registered video method"):
        load_method("pifu", "video")

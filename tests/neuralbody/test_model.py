"""Neural Body's network (neuralbody.model): the body frame, the encodings, and a
forward/backward pass that reaches the vertex codes and the frame latents."""

import numpy as np
import pytest
import torch

from neuralbody.config import named_config
from neuralbody.model import NeuralBody, positional_encoding, rotation_matrix, to_body_frame


def _sphere_vertices(n=600, radius=0.3, seed=0):
    g = torch.Generator().manual_seed(seed)
    v = torch.randn(n, 3, generator=g)
    return radius * v / v.norm(dim=1, keepdim=True)


def test_rotation_and_body_frame_match_scipy():
    from scipy.spatial.transform import Rotation

    rv = np.array([0.3, -1.2, 0.5])
    torch.testing.assert_close(rotation_matrix(torch.tensor(rv)), torch.tensor(Rotation.from_rotvec(rv).as_matrix()))
    assert torch.equal(rotation_matrix(torch.zeros(3, dtype=torch.float64)), torch.eye(3, dtype=torch.float64))
    Th = torch.tensor([1.0, 0.2, -3.0], dtype=torch.float64)
    body = torch.randn(10, 3, dtype=torch.float64)
    world = body @ rotation_matrix(torch.tensor(rv)).T + Th  # posed: x = R b + Th
    torch.testing.assert_close(to_body_frame(world, torch.tensor(rv), Th), body)


def test_positional_encoding_layout():
    x = torch.tensor([[0.25, 0.5, 1.0]])
    e = positional_encoding(x, 2)
    assert e.shape == (1, 15)
    torch.testing.assert_close(e[0, :3], x[0])
    torch.testing.assert_close(e[0, 3:9], torch.sin(torch.tensor([1.0, 1.0, 1.0, 2.0, 2.0, 2.0]) * torch.pi * x[0].repeat(2)))
    assert torch.equal(positional_encoding(x, 0), x)


@pytest.mark.parametrize("name", ["cpu", "paper"])
def test_forward_and_backward_reach_codes_and_latents(name):
    torch.manual_seed(0)
    cfg = named_config(name)
    verts = _sphere_vertices()
    net = NeuralBody(cfg, vertices=len(verts), frames=3)
    volumes = net.encode(verts)
    assert [v.voxel_size for v in volumes] == pytest.approx(list(cfg.stage_voxel_sizes))
    assert [v.features.shape[1] for v in volumes] == list(cfg.stage_channels)
    assert len(volumes[-1].coords) < len(volumes[0].coords)  # coarser stages hold fewer sites
    pts = _sphere_vertices(200, radius=0.28, seed=1)
    dirs = torch.nn.functional.normalize(torch.randn(200, 3), dim=1)
    sigma, rgb = net.decode(volumes, pts, dirs, frame=1)
    s2, rgb2 = net(verts, pts, dirs, frame=1)  # encode + decode in one call
    torch.testing.assert_close(s2, sigma) and torch.testing.assert_close(rgb2, rgb)
    assert sigma.shape == (200,) and rgb.shape == (200, 3) and (sigma >= 0).all() and ((rgb > 0) & (rgb < 1)).all()
    torch.testing.assert_close(net.density(volumes, pts), sigma)
    (sigma.sum() + rgb.sum()).backward()
    assert net.codes.weight.grad.abs().sum() > 0
    grads = net.frame_latents.weight.grad
    assert grads[1].abs().sum() > 0 and grads[0].abs().sum() == 0 and grads[2].abs().sum() == 0
    with pytest.raises(ValueError, match=r"vertices: expected shape \(600, 3\)"):
        net.encode(verts[:10])


def test_the_cpu_config_is_much_smaller_than_the_paper_one():
    count = lambda cfg: sum(p.numel() for p in NeuralBody(cfg, 1000, 10).parameters())  # noqa: E731
    assert count(named_config("cpu")) * 5 < count(named_config("paper"))
    assert named_config("paper").feature_dim == 352  # Neural Body's 32 + 64 + 128 + 128


def test_a_frames_sites_and_rule_books_are_built_once_and_give_the_same_volumes():
    torch.manual_seed(0)
    verts = _sphere_vertices()
    net = NeuralBody(named_config("cpu"), len(verts), 2).eval()
    with torch.no_grad():
        plain = net.encode(verts)
        first = net.encode(verts, frame=0)
        again = net.encode(verts, frame=0)
    for a, b, c in zip(plain, first, again):
        assert torch.equal(a.coords, b.coords) and torch.equal(a.features, b.features)
        assert torch.equal(b.features, c.features) and b.rules is c.rules  # the second call reuses the first's
    assert plain[0].rules is not first[0].rules


@pytest.mark.parametrize("edit, message", [
    (lambda meta, cfg: cfg.update(code_dim="abc"), r"config.code_dim: expected an integer, got 'abc'"),
    (lambda meta, cfg: cfg.update(stage_channels=5), r"config.stage_channels: expected a list, got 5"),
    (lambda meta, cfg: cfg.update(colour_hidden=[1, 2, 3]), r"config.colour_hidden: expected 2 values, got 3"),
    (lambda meta, cfg: cfg.update(code_dim=-1), r"config: code_dim"),
    (lambda meta, cfg: cfg.update(density_hidden=[100_000, 100_000]), r"config: describes a model of [\d,]+ bytes"),
    (lambda meta, cfg: meta.update(vertices="10000000000"), r"expected 1 to 10\^7 vertices"),
])
def test_crafted_neuralbody_model_files_are_refused_by_file_and_key(tmp_path, edit, message):
    import json

    from safetensors import safe_open
    from safetensors.torch import save_file

    from neuralbody.checkpoint import load_model, save_model
    from recon.errors import InputError

    cfg = named_config("cpu")
    path = save_model(tmp_path / "m.safetensors", NeuralBody(cfg, 50, 2), cfg, vertices=50, frames=2)
    assert load_model(path)[0].codes.weight.shape == (50, cfg.code_dim)
    with safe_open(str(path), framework="pt") as f:
        meta, state = f.metadata(), {k: f.get_tensor(k) for k in f.keys()}
    data = json.loads(meta["config"])
    edit(meta, data)
    save_file(state, str(path), metadata={**meta, "config": json.dumps(data)})
    with pytest.raises(InputError, match=rf"checkpoint {path}: {message}"):
        load_model(path)

"""recon.target (--target-error): on an exact sphere the chosen mesh is within the
target of the true surface, the choice is the cheapest rung that met it, an unmet
target says so, the change is measured in world units, and bad settings are refused."""

import json

import numpy as np
import pytest
import trimesh

from recon.errors import InputError
from recon.extract import ExtractConfig
from recon.field import Bounds, SphereField
from recon.pipeline import MethodField, field_to_mesh
from recon.post import PostConfig


def _true_error_cm(mesh, radius=0.5, center=(0.0, 0.0, 0.0)):
    pts, _ = trimesh.sample.sample_surface(mesh, 20_000, seed=1)
    return 100 * float(np.mean(np.abs(np.linalg.norm(pts - np.asarray(center), axis=1) - radius)))


def test_on_a_sphere_the_cheapest_rung_within_the_target_is_chosen():
    sphere = SphereField(radius=0.5)
    chosen = []
    for target in (0.005, 0.001):
        result = field_to_mesh(sphere, ExtractConfig(target_error_cm=target), PostConfig())
        rec = result.record["target_error"]
        assert rec["met"] and rec["target_error_cm"] == target
        assert _true_error_cm(result.mesh) <= target  # the estimate held against the analytic surface
        changes = [s["change_cm"] for s in rec["steps"]]
        assert changes[0] is None and changes[-1] <= target
        assert all(c > target for c in changes[1:-1])  # no earlier rung had met it: the cheapest
        assert result.record["extraction"]["resolution"] == rec["chosen_resolution"] == rec["steps"][-1]["resolution"]
        chosen.append(rec["chosen_resolution"])
    assert chosen[0] < chosen[1]  # a tighter target needs a finer grid


def test_an_unmet_target_returns_the_finest_mesh_and_says_so():
    result = field_to_mesh(SphereField(radius=0.5), ExtractConfig(target_error_cm=1e-6, max_resolution=100),
                           PostConfig())
    rec = result.record["target_error"]
    assert not rec["met"] and rec["chosen_resolution"] == 100
    assert [s["resolution"] for s in rec["steps"]] == [64, 96, 100]  # the maximum ends the ladder
    assert any("not met by --max-resolution 100" in n for n in result.record["notes"])


def test_a_rung_without_a_surface_is_climbed_past():
    tiny = SphereField(radius=0.006, bounds=Bounds((-0.5, -0.5, -0.5), (0.5, 0.5, 0.5)))
    result = field_to_mesh(tiny, ExtractConfig(target_error_cm=0.05, dense=True, max_resolution=256), PostConfig())
    steps = result.record["target_error"]["steps"]
    assert steps[0]["seconds"] is None and "no surface" in steps[0]["note"]
    assert len(result.mesh.faces) > 0


def test_the_change_is_measured_in_world_centimetres():
    sphere = SphereField(radius=0.5)
    cfg = ExtractConfig(target_error_cm=1e-6, max_resolution=96)
    plain = field_to_mesh(sphere, cfg, PostConfig()).record["target_error"]["steps"][-1]["change_cm"]
    doubled = field_to_mesh(MethodField(sphere, to_world=np.diag([2.0, 2.0, 2.0, 1.0])), cfg, PostConfig())
    assert doubled.record["target_error"]["steps"][-1]["change_cm"] == pytest.approx(2 * plain, rel=1e-6)


@pytest.mark.parametrize("kwargs, match", [
    ({"target_error_cm": -1.0}, "target_error: expected a positive number of centimetres"),
    ({"target_error_cm": float("nan")}, "target_error: expected a positive number"),
    ({"target_error_cm": 0.1, "max_resolution": 32}, "max_resolution: expected an integer >= 64"),
])
def test_bad_settings_are_refused(kwargs, match):
    with pytest.raises(InputError, match=match):
        ExtractConfig(**kwargs).validate()


def test_recon_extract_takes_a_target_error(tmp_path, capsys):
    from recon.cli import main

    stats = tmp_path / "stats.json"
    assert main(["extract", "--field", "sphere", "-o", str(tmp_path / "s.ply"), "--target-error", "0.005",
                 "--stats", str(stats)]) == 0
    rec = json.loads(stats.read_text())
    assert rec["target_error"]["met"] and rec["extraction"]["resolution"] == rec["target_error"]["chosen_resolution"]
    assert "target error 0.005 cm: met at" in capsys.readouterr().out
    assert main(["extract", "--field", "sphere", "-o", str(tmp_path / "t.ply"), "--target-error", "0"]) != 0
    assert "target_error: expected a positive number of centimetres, got 0" in capsys.readouterr().err

"""The one field -> mesh pipeline (recon.pipeline): world transform, orientation,
colours and the stats record, against the extractor and post-processing called directly."""

import numpy as np
import pytest

from recon.extract import ExtractConfig, Extractor
from recon.field import BoxField, SphereField
from recon.pipeline import MethodField, field_to_mesh, rigid_transform
from recon.post import PostConfig, postprocess


def _rotation(axis, deg):
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(np.radians(deg) * np.asarray(axis, float)).as_matrix()


def test_a_bare_field_gives_what_extract_and_post_give():
    field, cfg, post = BoxField(), ExtractConfig(resolution=32), PostConfig(smooth="taubin")
    direct, _ = postprocess(Extractor(cfg).extract(field).mesh, post)
    result = field_to_mesh(field, cfg, post)
    np.testing.assert_array_equal(result.mesh.vertices, direct.vertices)
    np.testing.assert_array_equal(result.mesh.faces, direct.faces)
    r = result.record
    assert r["frame"] == "world" and r["field"]["type"] == "BoxField" and r["watertight"]
    assert r["extraction"]["resolution"] == 32 and r["faces"] == len(direct.faces)
    assert r["seconds"]["total"] == pytest.approx(r["seconds"]["extract"] + r["seconds"]["post"] + r["seconds"]["colors"])


def test_the_world_transform_moves_the_mesh_and_keeps_it_outward():
    """A rigid to_world moves the field-frame mesh exactly; a reflection keeps the mesh
    outward-oriented (positive volume) by turning its faces around."""
    field, cfg = BoxField(center=(0.1, 0.0, 0.0)), ExtractConfig(resolution=24)
    local = field_to_mesh(field, cfg).mesh
    R, t = _rotation((1, 2, 3), 40), np.array([1.0, -2.0, 0.5])
    moved = field_to_mesh(MethodField(field, to_world=rigid_transform(R, t)), cfg).mesh
    np.testing.assert_allclose(moved.vertices, local.vertices @ R.T + t, atol=1e-12)
    assert moved.volume == pytest.approx(local.volume) and moved.volume > 0
    mirror = np.diag([-1.0, 1.0, 1.0])
    flipped = field_to_mesh(MethodField(field, to_world=rigid_transform(mirror, np.zeros(3))), cfg).mesh
    np.testing.assert_allclose(flipped.vertices, local.vertices @ mirror, atol=1e-12)
    assert flipped.volume == pytest.approx(local.volume) and flipped.is_watertight
    np.testing.assert_allclose(flipped.bounds[:, 0], [-0.5, 0.3], atol=0.03)  # the box's x range, mirrored


def test_colours_come_from_the_method_after_post_processing():
    seen = []

    def colour(vertices):
        seen.append(len(vertices))
        up = (vertices[:, 1] > 0).astype(np.uint8) * 255
        return np.stack([up, 255 - up, np.zeros_like(up), np.full_like(up, 255)], 1)

    source = MethodField(SphereField(radius=0.4), colors=colour, frame="test frame", record={"image": "x.png"},
                         seconds={"encode": 0.25}, notes=["a note"])
    result = field_to_mesh(source, ExtractConfig(resolution=24), PostConfig(decimate_faces=500))
    mesh = result.mesh
    assert seen == [len(mesh.vertices)]  # once, on the final vertices
    top = mesh.vertices[:, 1] > 0
    assert (mesh.visual.vertex_colors[top, 0] == 255).all() and (mesh.visual.vertex_colors[~top, 0] == 0).all()
    r = result.record
    assert r["image"] == "x.png" and r["frame"] == "test frame" and r["notes"][0] == "a note"
    assert r["seconds"]["encode"] == 0.25 and r["seconds"]["total"] >= 0.25
    plain = field_to_mesh(source, ExtractConfig(resolution=24), colors=False).mesh
    assert len(seen) == 1 and plain.visual.kind != "vertex"


def test_bad_transforms_and_sources_are_refused():
    with pytest.raises(ValueError, match=r"to_world: expected a finite affine \(4, 4\)"):
        MethodField(SphereField(), to_world=np.eye(3))
    projective = np.eye(4)
    projective[3, 2] = 1.0
    with pytest.raises(ValueError, match="last row"):
        MethodField(SphereField(), to_world=projective)
    with pytest.raises(ValueError, match="singular"):
        MethodField(SphereField(), to_world=np.diag([1.0, 1.0, 0.0, 1.0]))
    from recon.errors import InputError

    with pytest.raises(InputError, match="expected a MethodField or a Field"):
        field_to_mesh("sphere")
    with pytest.raises(ValueError, match=r"the keys \['frame'\] are the pipeline's own"):
        field_to_mesh(MethodField(SphereField(), record={"frame": 3}), ExtractConfig(resolution=16))

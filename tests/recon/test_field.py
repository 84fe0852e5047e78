"""Field contract, built-in fields against their analytic values, and the evaluator."""

import numpy as np
import pytest
import torch
import trimesh

from recon.errors import FieldError, InputError
from recon.field import (
    Bounds,
    BoxField,
    CapsulesField,
    Field,
    FieldKind,
    MeshField,
    SoftOccupancyField,
    SphereField,
    TorusField,
    evaluate,
    field_from_spec,
)


def test_bounds_reject_zero_volume_and_inverted():
    with pytest.raises(InputError, match="zero-volume"):
        Bounds((0, 0, 0), (1, 0, 1))
    with pytest.raises(InputError, match="inverted"):
        Bounds((0, 0, 0), (1, -1, 1))
    with pytest.raises(InputError, match="finite"):
        Bounds((0, 0, np.nan), (1, 1, 1))


def test_sphere_box_torus_capsules_analytic_values():
    pts = np.array([[0.3, 0.0, 0.0], [0.0, 0.9, 0.0], [0.0, 0.0, 0.0]], np.float32)
    np.testing.assert_allclose(evaluate(SphereField(radius=0.5), pts), [-0.2, 0.4, -0.5], atol=1e-6)
    box = BoxField(half_size=(0.4, 0.3, 0.2))
    np.testing.assert_allclose(evaluate(box, pts), [-0.1, 0.6, -0.2], atol=1e-6)
    corner = np.array([[0.5, 0.4, 0.2]], np.float32)  # outside the (0.4, 0.3) corner edge
    np.testing.assert_allclose(evaluate(box, corner), [np.hypot(0.1, 0.1)], atol=1e-6)
    torus = TorusField(major=0.35, minor=0.12)
    ring = np.array([[0.35, 0.0, 0.0], [0.0, 0.0, -0.35], [0.0, 0.0, 0.0]], np.float32)
    np.testing.assert_allclose(evaluate(torus, ring), [-0.12, -0.12, 0.35 - 0.12], atol=1e-6)
    caps = CapsulesField(np.array([[[0, 0, 0], [1, 0, 0]]]), np.array([0.1]))
    q = np.array([[0.5, 0.3, 0.0], [1.2, 0.0, 0.0], [-0.1, 0.0, 0.0]], np.float32)
    np.testing.assert_allclose(evaluate(caps, q), [0.2, 0.1, 0.0], atol=1e-6)


def _torus64(p, major, minor):
    ring = np.sqrt(p[:, 0] ** 2 + p[:, 2] ** 2) - major
    return np.sqrt(ring**2 + p[:, 1] ** 2) - minor


@pytest.mark.parametrize("threads", [1, 2])
def test_builtin_fields_are_float32_accurate_on_large_batches(threads):
    """Batches large enough for torch to split an op across threads agree with float64
    numpy to float32 rounding in every part (the torus flaked when one thread's part of
    a float32 torch.sqrt came back with 2^-12 relative error)."""
    rng = np.random.default_rng(3)
    pts = rng.uniform(-0.6, 0.6, (70_000, 3)).astype(np.float32)
    p64 = pts.astype(np.float64)
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        cases = [
            (TorusField(major=0.3, minor=0.08), _torus64(p64, 0.3, 0.08)),
            (SphereField(radius=0.45), np.linalg.norm(p64, axis=1) - 0.45),
            # distance to the nearest point of the segment (0, [-0.4, 0.4], 0), less the radius
            (CapsulesField(np.array([[[0.0, -0.4, 0.0], [0.0, 0.4, 0.0]]]), np.array([0.1])),
             np.linalg.norm(p64 - np.clip(p64 * [0, 1, 0], -0.4, 0.4), axis=1) - 0.1),
        ]
        for field, ref in cases:
            got = evaluate(field, pts, chunk_size=1 << 16)
            assert np.abs(got - ref).max() < 1e-6, type(field).__name__
    finally:
        torch.set_num_threads(before)


def test_soft_occupancy_is_half_at_the_surface_and_inside_above():
    soft = SoftOccupancyField(SphereField(radius=0.5), width=0.1)
    assert soft.kind is FieldKind.OCCUPANCY and soft.level == 0.5 and soft.inside_above
    v = evaluate(soft, np.array([[0.5, 0, 0], [0, 0, 0], [0.9, 0, 0]], np.float32))
    assert v[0] == pytest.approx(0.5, abs=1e-6) and v[1] > 0.5 > v[2]


def test_mesh_field_sign_and_distance_against_the_sphere():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    field = MeshField(sphere.vertices, sphere.faces)
    rng = np.random.default_rng(0)
    q = rng.uniform(-1.6, 1.6, (2000, 3)).astype(np.float32)
    r = np.linalg.norm(q, axis=1)
    q, r = q[np.abs(r - 1) > 0.02], r[np.abs(r - 1) > 0.02]  # away from the faceted surface
    sdf = evaluate(field, q)
    np.testing.assert_array_equal(sdf < 0, r < 1)
    np.testing.assert_allclose(np.abs(sdf), np.abs(r - 1), atol=2e-3)  # faceting of subdiv-4 sphere


def test_evaluate_chunks_equal_one_batch_and_check_shapes():
    field = TorusField()
    pts = np.random.default_rng(1).uniform(-0.5, 0.5, (1001, 3)).astype(np.float32)
    np.testing.assert_array_equal(evaluate(field, pts, chunk_size=7), evaluate(field, pts))
    with pytest.raises(InputError, match=r"expected shape \(N, 3\)"):
        evaluate(field, pts[:, :2])
    with pytest.raises(InputError, match=r"expected shape \(N, 3\)"):
        field(torch.zeros(4, 2))


class _NaNField(Field):
    def __init__(self):
        super().__init__(Bounds((-1, -1, -1), (1, 1, 1)), FieldKind.OCCUPANCY)

    def forward(self, points):
        v = torch.full((len(points),), 0.3)
        v[points[:, 0] > 0.5] = float("nan")
        return v


def test_evaluate_reports_non_finite_values():
    pts = np.array([[0, 0, 0], [0.9, 0, 0], [0.8, 0, 0]], np.float32)
    with pytest.raises(FieldError, match="2 non-finite values"):
        evaluate(_NaNField(), pts)


def test_density_field_needs_a_level():
    with pytest.raises(InputError, match="density field needs an explicit level"):
        Field(Bounds((0, 0, 0), (1, 1, 1)), FieldKind.DENSITY)


def test_field_from_spec():
    assert isinstance(field_from_spec("sphere"), SphereField)
    assert isinstance(field_from_spec("capsules"), CapsulesField)
    with pytest.raises(InputError, match="expected one of sphere, box, torus, capsules or mesh:PATH"):
        field_from_spec("cone")
    with pytest.raises(InputError, match="mesh:PATH"):
        field_from_spec("mesh:")

"""Tests of recon.meshquery: analytic cases (a box, a sphere, two boxes) and the fast
queries (open3d, libigl) against slow, obviously correct numpy references."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from recon.errors import InputError
from recon.meshquery import MeshQuery, face_components


def box(extents=(1.0, 1.0, 1.0), center=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    m = trimesh.creation.box(extents)
    return trimesh.Trimesh(m.vertices + np.asarray(center), m.faces, process=False)


def sphere(subdivisions: int = 3, radius: float = 1.0) -> trimesh.Trimesh:
    m = trimesh.creation.icosphere(subdivisions, radius=radius)
    return trimesh.Trimesh(m.vertices, m.faces, process=False)


# ----------------------------------------------------------------------------- references


def reference_distance(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Point-to-triangle distance by brute force over every triangle (float64): the
    closest point of a triangle is the projection onto its plane when that lies inside
    the triangle, else the closest point of one of its three edges."""
    best = np.full(len(points), np.inf)
    for a, b, c in triangles:
        n = np.cross(b - a, c - a)
        n /= np.linalg.norm(n)
        proj = points - ((points - a) @ n)[:, None] * n
        # barycentric coordinates of the projection: signed areas of the sub-triangles
        inside = np.ones(len(points), bool)
        for u, v in ((a, b), (b, c), (c, a)):
            inside &= (np.cross(v - u, proj - u) @ n) >= 0
        d = np.where(inside, np.abs((points - a) @ n), np.inf)
        for u, v in ((a, b), (b, c), (c, a)):
            t = np.clip((points - u) @ (v - u) / ((v - u) @ (v - u)), 0.0, 1.0)
            d = np.minimum(d, np.linalg.norm(points - (u + t[:, None] * (v - u)), axis=1))
        best = np.minimum(best, d)
    return best


def reference_winding_numbers(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Generalised winding numbers of ``points (P, 3)`` w.r.t. ``triangles (T, 3, 3)``:
    the sum of the triangles' signed solid angles / 4 pi (Van Oosterom & Strackee), exact
    (±1 inside a closed coherently oriented surface, 0 outside)."""
    d = triangles[None, :, :, :] - points[:, None, None, :]  # (P, T, 3, 3)
    a, b, c = d[..., 0, :], d[..., 1, :], d[..., 2, :]
    la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
    det = np.einsum("ptk,ptk->pt", a, np.cross(b, c))
    den = (
        la * lb * lc
        + np.einsum("ptk,ptk->pt", a, b) * lc
        + np.einsum("ptk,ptk->pt", b, c) * la
        + np.einsum("ptk,ptk->pt", c, a) * lb
    )
    return np.arctan2(det, den).sum(axis=1) / (2.0 * np.pi)


# ----------------------------------------------------------------------------- analytic


def test_box_distance_sign_and_winding_number_at_known_points():
    q = MeshQuery.from_trimesh(box())  # the cube [-0.5, 0.5]^3
    points = np.array([
        [2.0, 0.0, 0.0],  # 1.5 out in front of a face
        [0.0, -0.8, 0.1],  # 0.3 below
        [1.5, 1.5, 0.0],  # nearest the edge x = y = 0.5: sqrt(2)
        [1.5, 1.5, 1.5],  # nearest the corner: sqrt(3)
        [0.1, 0.0, 0.0],  # inside, 0.4 from the +x face
        [0.0, 0.0, 0.0],  # the centre, 0.5 from every face
        [0.5, 0.2, 0.1],  # on the surface
    ])  # fmt: skip
    expect = np.array([1.5, 0.3, np.sqrt(2), np.sqrt(3), 0.4, 0.5, 0.0])
    inside = np.array([False, False, False, False, True, True])
    dist = q.distance(points)
    assert dist.dtype == np.float32 and dist.shape == (7,)
    np.testing.assert_allclose(dist, expect, atol=1e-6)
    w = q.winding_number(points[:6])
    assert w.dtype == np.float64
    np.testing.assert_allclose(w, inside.astype(float), atol=5e-3)  # fast: an approximation
    np.testing.assert_array_equal(q.inside(points[:6]), inside)
    np.testing.assert_allclose(q.signed_distance(points[:6]), np.where(inside, -1, 1) * expect[:6], atol=1e-6)


def test_sphere_winding_number_is_one_inside_zero_outside_and_the_distance_radial():
    radius = 0.8
    q = MeshQuery.from_trimesh(sphere(4, radius))
    rng = np.random.default_rng(0)
    dirs = rng.normal(size=(400, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    r = rng.uniform(0.0, 2.0, 400) * radius
    r = r[np.abs(r - radius) > 0.02]  # clear of the polyhedron's sagitta (< 1e-3 here)
    points = dirs[: len(r)] * r[:, None]
    w = q.winding_number(points)
    np.testing.assert_allclose(w, (r < radius).astype(float), atol=5e-3)
    np.testing.assert_allclose(q.distance(points), np.abs(r - radius), atol=2e-3)
    sd = q.signed_distance(points)
    np.testing.assert_allclose(sd, r - radius, atol=2e-3)


def test_rays_hit_the_box_at_known_distances_with_outward_normals():
    q = MeshQuery.from_trimesh(box())
    origins = np.array([[-2.0, 0.1, 0.2], [-2.0, 0.1, 0.2], [0.0, 3.0, 0.0], [0.0, 0.0, 0.0], [-2.0, 2.0, 0.0]])
    directions = np.array([[1.0, 0, 0], [2.0, 0, 0], [0, -1.0, 0], [0, 0, 1.0], [1.0, 0, 0]])
    hits = q.cast_rays(origins, directions)
    assert hits.t.dtype == np.float32
    np.testing.assert_allclose(hits.t[:4], [1.5, 0.75, 2.5, 0.5], atol=1e-6)  # t in units of |direction|
    np.testing.assert_array_equal(hits.hit, [True, True, True, True, False])
    assert hits.triangle[4] == -1 and np.isinf(hits.t[4])
    np.testing.assert_allclose(hits.normal[:4], [[-1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, 0, 1]], atol=1e-6)
    # the barycentrics of the hit triangle rebuild the hit point
    V, F = q.vertices, q.faces
    for i in range(4):
        point = hits.barycentric[i] @ V[F[hits.triangle[i]]]
        np.testing.assert_allclose(point, origins[i] + hits.t[i] * directions[i], atol=1e-6)
    # one direction for every ray
    one = q.cast_rays(np.array([[0.0, 0.0, -3.0], [0.2, -0.1, -3.0]]), np.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(one.t, [2.5, 2.5], atol=1e-6)


def test_rays_hit_the_sphere_at_known_distances():
    q = MeshQuery.from_trimesh(sphere(4))
    rng = np.random.default_rng(1)
    n = 200
    dirs = rng.normal(size=(n, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    origins = -3.0 * dirs  # aimed at the centre from 3 m away: the hit is at ~2 m
    hits = q.cast_rays(origins, dirs)
    assert hits.hit.all()
    np.testing.assert_allclose(hits.t, 2.0, atol=2e-3)
    assert (np.einsum("ij,ij->i", hits.normal, dirs) < -0.99).all()  # outward: against the ray


def test_closest_points_on_the_box():
    q = MeshQuery.from_trimesh(box())
    points = np.array([[2.0, 0.1, 0.2], [0.1, 0.0, 0.45], [1.0, 1.0, 1.0]])
    c = q.closest_points(points)
    np.testing.assert_allclose(c.points, [[0.5, 0.1, 0.2], [0.1, 0.0, 0.5], [0.5, 0.5, 0.5]], atol=1e-6)
    np.testing.assert_allclose(c.distance, [1.5, 0.05, np.sqrt(3) / 2], atol=1e-6)
    assert c.triangle.dtype == np.int64 and c.points.dtype == np.float64
    rebuilt = np.einsum("nk,nkd->nd", c.barycentric, q.vertices[q.faces[c.triangle]])
    np.testing.assert_allclose(rebuilt, c.points, atol=1e-6)
    np.testing.assert_allclose(c.barycentric.sum(1), 1.0, atol=1e-6)


def test_an_origin_keeps_float32_accuracy_far_from_zero():
    far = np.array([3000.0, -2000.0, 1000.0])
    m = box(center=far)
    points = far + np.array([[0.7, 0.0, 0.0], [0.0, 0.2, 0.0], [0.0, 0.0, -0.5 - 1e-3]])
    expect = [0.2, 0.3, 1e-3]
    q = MeshQuery.from_trimesh(m, origin=far)
    np.testing.assert_allclose(q.distance(points), expect, atol=1e-6)
    np.testing.assert_allclose(q.signed_distance(points), [0.2, -0.3, 1e-3], atol=1e-6)
    closest = far + [[0.5, 0, 0], [0, 0.5, 0], [0, 0, -0.5]]
    np.testing.assert_allclose(q.closest_points(points).points, closest, atol=1e-6)
    hits = q.cast_rays(far + [[0.0, 0.0, 3.0]], np.array([0.0, 0.0, -1.0]))
    np.testing.assert_allclose(hits.t, [2.5], atol=1e-6)
    # without it, open3d's float32 rounds coordinates of ~3 km to ~0.2 mm
    assert np.abs(MeshQuery.from_trimesh(m).distance(points) - expect).max() > 1e-5


def test_components_of_two_disjoint_boxes_and_of_boxes_touching_at_a_corner():
    two = trimesh.util.concatenate(box(), box(center=(3.0, 0.0, 0.0)))
    labels = MeshQuery.from_trimesh(two).components()
    assert labels.dtype == np.int64
    np.testing.assert_array_equal(labels, [0] * 12 + [1] * 12)
    # two cubes sharing one corner vertex: one component by vertex, two by edge
    a, b = box(), box(center=(1.0, 1.0, 1.0))
    verts = np.concatenate([a.vertices, b.vertices])
    faces = np.concatenate([a.faces, b.faces + len(a.vertices)])
    shared = np.flatnonzero(np.all(np.isclose(b.vertices, [0.5, 0.5, 0.5]), axis=1))[0] + len(a.vertices)
    corner = np.flatnonzero(np.all(np.isclose(a.vertices, [0.5, 0.5, 0.5]), axis=1))[0]
    faces[faces == shared] = corner
    q = MeshQuery(verts, faces)
    np.testing.assert_array_equal(np.bincount(q.components(by="edge")), [12, 12])
    np.testing.assert_array_equal(q.components(by="vertex"), np.zeros(24))
    # three triangles on one (non-manifold) edge are one component
    fin = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    assert face_components(fin, 5)[0] == 1
    count, labels = face_components(np.zeros((0, 3), np.int64), 0)
    assert count == 0 and labels.shape == (0,)


# ----------------------------------------------------------------------------- fast vs slow


def _bumpy_mesh(seed: int = 0) -> trimesh.Trimesh:
    m = sphere(1)
    rng = np.random.default_rng(seed)
    return trimesh.Trimesh(m.vertices * rng.uniform(0.7, 1.2, (len(m.vertices), 1)), m.faces, process=False)


def test_distance_and_closest_points_match_the_brute_force_reference():
    m = _bumpy_mesh()
    rng = np.random.default_rng(2)
    points = rng.uniform(-1.5, 1.5, (300, 3))
    tri = np.asarray(m.vertices)[np.asarray(m.faces)]
    ref = reference_distance(points, tri)
    q = MeshQuery.from_trimesh(m)
    np.testing.assert_allclose(q.distance(points), ref, atol=1e-5)
    c = q.closest_points(points)
    np.testing.assert_allclose(c.distance, ref, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(points - c.points, axis=1), ref, atol=1e-5)
    # each closest point lies on the triangle it names
    for i in range(50):
        assert reference_distance(c.points[i : i + 1], tri[c.triangle[i] : c.triangle[i] + 1])[0] < 1e-5


def test_winding_number_matches_the_exact_reference_on_closed_and_open_meshes():
    closed = _bumpy_mesh(1)
    torus = trimesh.creation.torus(0.6, 0.2, major_sections=24, minor_sections=12)
    open_ = trimesh.Trimesh(closed.vertices, closed.faces[5:], process=False)  # 5 faces missing
    rng = np.random.default_rng(3)
    points = rng.uniform(-1.4, 1.4, (500, 3))
    for mesh in (closed, torus, open_):
        ref = reference_winding_numbers(points, np.asarray(mesh.vertices)[np.asarray(mesh.faces)])
        q = MeshQuery.from_trimesh(mesh)
        w = q.winding_number(points)
        np.testing.assert_allclose(w, ref, atol=1e-2)
        clear = np.abs(ref - 0.5) > 0.05
        np.testing.assert_array_equal(q.inside(points)[clear], ref[clear] > 0.5)
    # inward faces: the winding number is -1 inside
    flipped = MeshQuery(closed.vertices, closed.faces[:, ::-1])
    np.testing.assert_allclose(flipped.winding_number(np.zeros((1, 3))), [-1.0], atol=5e-3)


# ----------------------------------------------------------------------------- inputs


def test_structures_are_built_on_first_use_and_once():
    q = MeshQuery.from_trimesh(box())
    assert q._scene is None and q._igl_arrays is None
    q.winding_number(np.zeros((1, 3)))
    assert q._scene is None
    q.distance(np.zeros((1, 3)))
    scene = q.scene
    q.cast_rays(np.zeros((1, 3)), np.array([1.0, 0, 0]))
    assert q.scene is scene


def test_empty_queries_give_empty_results():
    q = MeshQuery.from_trimesh(box())
    none = np.zeros((0, 3))
    assert q.distance(none).shape == (0,)
    assert q.winding_number(none).shape == (0,)
    assert q.inside(none).shape == (0,)
    assert q.signed_distance(none).shape == (0,)
    c = q.closest_points(none)
    assert c.points.shape == (0, 3) and c.barycentric.shape == (0, 3)
    h = q.cast_rays(none, none)
    assert h.t.shape == (0,) and h.normal.shape == (0, 3)


@pytest.mark.parametrize(
    "vertices, faces, match",
    [
        (np.zeros((4, 2)), [[0, 1, 2]], r"body: expected vertices of shape \(V, 3\) with V > 0, got \(4, 2\)"),
        (np.zeros((0, 3)), [[0, 1, 2]], r"expected vertices of shape \(V, 3\) with V > 0, got \(0, 3\)"),
        (np.eye(3), [[0, 1, 2, 0]], r"body: expected triangle faces of shape \(F, 3\) with F > 0, got \(1, 4\)"),
        (np.eye(3), np.zeros((0, 3), int), r"expected triangle faces of shape \(F, 3\) with F > 0, got \(0, 3\)"),
        (np.eye(3), [[0.0, 1.0, 2.0]], "expected integer face indices, got float64"),
        (np.eye(3), [[0, 1, 3]], r"face indices must lie in \[0, 2\], found \[0, 3\]"),
        ([[0, 0, np.nan], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], "vertices contain NaN or inf"),
    ],
)
def test_bad_meshes_are_refused_naming_the_expected_shape(vertices, faces, match):
    with pytest.raises(InputError, match=match):
        MeshQuery(vertices, faces, name="body")


def test_bad_queries_are_refused_naming_the_expected_shape():
    q = MeshQuery.from_trimesh(box(), name="scan")
    for method in (q.distance, q.closest_points, q.winding_number, q.inside, q.signed_distance):
        with pytest.raises(InputError, match=r"scan: points: expected an array of shape \(N, 3\), got shape \(5, 2\)"):
            method(np.zeros((5, 2)))
        with pytest.raises(InputError, match=r"got shape \(3,\)"):
            method(np.zeros(3))
        with pytest.raises(InputError, match="expected finite coordinates, found NaN/inf in 1 of 2"):
            method(np.array([[0.0, 0, 0], [np.inf, 0, 0]]))
    assert issubclass(InputError, ValueError)
    with pytest.raises(InputError, match=r"ray origins: expected an array of shape \(N, 3\)"):
        q.cast_rays(np.zeros((2, 6)), np.zeros((2, 3)))
    with pytest.raises(InputError, match=r"ray directions: expected shape \(2, 3\) like the origins \(or \(3,\)\)"):
        q.cast_rays(np.zeros((2, 3)), np.ones((3, 3)))
    with pytest.raises(InputError, match="by must be 'edge' or 'vertex', got 'face'"):
        q.components(by="face")
    with pytest.raises(InputError, match="origin: expected 3 finite numbers"):
        MeshQuery.from_trimesh(box(), origin=[0.0, 1.0])
    with pytest.raises(InputError, match="expected a trimesh.Trimesh, got ndarray"):
        MeshQuery.from_trimesh(np.zeros((3, 3)))

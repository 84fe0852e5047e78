"""Tests of recon.io: mesh round trips, overwrite protection, atomic writes, bad input."""

from __future__ import annotations

import json
import os
import re
import warnings

import numpy as np
import pytest
import trimesh

from recon import io
from recon.errors import InputError, OutputExistsError

FORMATS = [".ply", ".glb", ".obj"]


def _sphere(colours: bool = True, alpha: bool = True, seed: int = 0) -> trimesh.Trimesh:
    base = trimesh.creation.icosphere(subdivisions=2)
    # float32-representable positions so PLY/GLB can be compared bit-exactly
    vertices = base.vertices.astype(np.float32).astype(np.float64)
    mesh = trimesh.Trimesh(vertices, base.faces, process=False)
    if colours:
        rgba = np.random.default_rng(seed).integers(0, 256, (len(vertices), 4), dtype=np.uint8)
        if not alpha:
            rgba[:, 3] = 255
        mesh.visual.vertex_colors = rgba
    return mesh


def _assert_same_geometry(read: trimesh.Trimesh, mesh: trimesh.Trimesh, suffix: str) -> None:
    assert read.vertices.shape == mesh.vertices.shape
    np.testing.assert_array_equal(read.faces, mesh.faces)
    if suffix == ".obj":
        # text: OBJ_DIGITS decimal places
        np.testing.assert_allclose(read.vertices, mesh.vertices, rtol=0, atol=1e-9)
    else:
        np.testing.assert_array_equal(read.vertices, mesh.vertices)


def _listing(folder) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


# ----------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("suffix", FORMATS)
def test_round_trip_with_vertex_colours(tmp_path, suffix):
    # OBJ cannot store alpha: use opaque colours there (alpha tested separately)
    mesh = _sphere(alpha=suffix != ".obj")
    path = io.write_mesh(mesh, tmp_path / f"mesh{suffix}")
    assert path == tmp_path / f"mesh{suffix}"
    read = io.read_mesh(path)
    _assert_same_geometry(read, mesh, suffix)
    assert read.visual.kind == "vertex"
    assert read.visual.vertex_colors.dtype == np.uint8
    np.testing.assert_array_equal(read.visual.vertex_colors, mesh.visual.vertex_colors)


@pytest.mark.parametrize("suffix", FORMATS)
def test_round_trip_without_colours_invents_none(tmp_path, suffix):
    mesh = _sphere(colours=False)
    read = io.read_mesh(io.write_mesh(mesh, tmp_path / f"mesh{suffix}"))
    _assert_same_geometry(read, mesh, suffix)
    assert read.visual.kind is None


def test_ascii_ply_and_uppercase_suffix(tmp_path):
    mesh = _sphere()
    path = io.write_mesh(mesh, tmp_path / "MESH.PLY", ply_encoding="ascii")
    assert path.read_bytes().startswith(b"ply\nformat ascii")
    read = io.read_mesh(path)
    np.testing.assert_array_equal(read.faces, mesh.faces)
    np.testing.assert_allclose(read.vertices, mesh.vertices, rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(read.visual.vertex_colors, mesh.visual.vertex_colors)
    assert io.write_mesh(mesh, tmp_path / "b.ply").read_bytes().startswith(
        b"ply\nformat binary_little_endian"
    )


def test_obj_drops_alpha_with_a_warning(tmp_path):
    mesh = _sphere(alpha=True)
    with pytest.warns(UserWarning, match="alpha"):
        path = io.write_mesh(mesh, tmp_path / "mesh.obj")
    read = io.read_mesh(path)
    np.testing.assert_array_equal(read.visual.vertex_colors[:, :3], mesh.visual.vertex_colors[:, :3])
    assert (read.visual.vertex_colors[:, 3] == 255).all()
    assert path.read_text().splitlines()[1].count(" ") == 6  # "v x y z r g b"


@pytest.mark.parametrize("suffix", FORMATS)
def test_unmerged_unreferenced_and_shuffled_vertices_survive(tmp_path, suffix):
    base = trimesh.creation.icosphere(subdivisions=1)
    # every face gets its own three vertices (duplicates trimesh would merge) ...
    soup = base.vertices[base.faces].reshape(-1, 3)
    faces = np.arange(len(soup)).reshape(-1, 3)[::-1]  # ... faces in reverse order ...
    vertices = np.vstack([[[5.0, 5.0, 5.0]], soup]).astype(np.float32).astype(np.float64)
    faces = faces + 1  # ... and vertex 0 referenced by no face
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    colours = np.random.default_rng(3).integers(0, 256, (len(vertices), 4), dtype=np.uint8)
    colours[:, 3] = 255
    mesh.visual.vertex_colors = colours
    read = io.read_mesh(io.write_mesh(mesh, tmp_path / f"soup{suffix}"))
    assert len(read.vertices) == len(vertices) == 3 * len(base.faces) + 1
    _assert_same_geometry(read, mesh, suffix)
    np.testing.assert_array_equal(read.visual.vertex_colors, colours)


def test_face_colours_and_textures_become_vertex_colours(tmp_path):
    from PIL import Image

    sphere = _sphere(colours=False)
    red = trimesh.Trimesh(sphere.vertices, sphere.faces, face_colors=[255, 0, 0, 255], process=False)
    read = io.read_mesh(io.write_mesh(red, tmp_path / "face.glb"))
    assert read.visual.kind == "vertex" and len(read.vertices) == len(sphere.vertices)
    assert (read.visual.vertex_colors == [255, 0, 0, 255]).all()

    uv = np.random.default_rng(0).random((len(sphere.vertices), 2))
    visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.new("RGB", (4, 4), (10, 200, 30)))
    textured = trimesh.Trimesh(sphere.vertices, sphere.faces, visual=visual, process=False)
    read = io.read_mesh(io.write_mesh(textured, tmp_path / "tex.ply"))
    assert (read.visual.vertex_colors == [10, 200, 30, 255]).all()


def test_multi_geometry_glb_is_flattened(tmp_path):
    a, b = _sphere(colours=False), trimesh.creation.box()
    path = tmp_path / "scene.glb"
    path.write_bytes(trimesh.Scene([a, b]).export(file_type="glb"))
    read = io.read_mesh(path)
    assert len(read.vertices) == len(a.vertices) + len(b.vertices)
    assert len(read.faces) == len(a.faces) + len(b.faces)


def test_quads_are_triangulated_on_read(tmp_path):
    path = tmp_path / "quad.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n")
    read = io.read_mesh(path)
    assert read.faces.shape == (2, 3) and len(read.vertices) == 4


# ----------------------------------------------------------------------- overwrite / force


def test_existing_output_refused_without_force_and_untouched(tmp_path):
    target = tmp_path / "mesh.ply"
    target.write_bytes(b"old content")
    with pytest.raises(OutputExistsError, match=re.escape(str(target)) + r".*--force"):
        io.write_mesh(_sphere(), target)
    with pytest.raises(OutputExistsError, match="--force"):
        io.check_output_path(target)
    assert target.read_bytes() == b"old content"
    assert _listing(tmp_path) == ["mesh.ply"]

    io.write_mesh(_sphere(), target, force=True)
    assert len(io.read_mesh(target).vertices) == len(_sphere().vertices)
    assert _listing(tmp_path) == ["mesh.ply"]


def test_written_file_has_normal_permissions(tmp_path):
    path = io.write_mesh(_sphere(), tmp_path / "m.glb")
    mask = os.umask(0o022)
    os.umask(mask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~mask


# ------------------------------------------------------------------------------ atomicity


def _failing_exporter(exc_type):
    def export(mesh, file_type, handle, **kwargs):
        handle.write(b"ply\nformat binary_little_endian 1.0\n")  # a plausible start
        handle.flush()
        raise exc_type("simulated failure mid-write")

    return export


@pytest.mark.parametrize("exc_type", [RuntimeError, KeyboardInterrupt])
def test_interrupted_write_leaves_nothing(tmp_path, monkeypatch, exc_type):
    monkeypatch.setattr(io, "_export_mesh", _failing_exporter(exc_type))
    with pytest.raises(exc_type, match="mid-write"):
        io.write_mesh(_sphere(), tmp_path / "mesh.ply")
    assert _listing(tmp_path) == []


@pytest.mark.parametrize("exc_type", [RuntimeError, KeyboardInterrupt])
def test_interrupted_overwrite_keeps_old_file(tmp_path, monkeypatch, exc_type):
    target = tmp_path / "mesh.glb"
    target.write_bytes(b"old content")
    monkeypatch.setattr(io, "_export_mesh", _failing_exporter(exc_type))
    with pytest.raises(exc_type):
        io.write_mesh(_sphere(), target, force=True)
    assert target.read_bytes() == b"old content"
    assert _listing(tmp_path) == ["mesh.glb"]


def test_atomic_write_and_atomic_output(tmp_path):
    target = io.atomic_write(tmp_path / "a.bin", lambda f: f.write(b"abc"))
    assert target.read_bytes() == b"abc"
    with pytest.raises(OutputExistsError):
        io.atomic_write(target, lambda f: f.write(b"new"))
    with pytest.raises(InputError, match=r"expected one of \.png"):
        io.atomic_write(tmp_path / "a.jpg", lambda f: f.write(b"x"), suffixes=(".png",))

    with io.atomic_output(tmp_path / "b.png") as tmp:
        assert tmp.parent == tmp_path and tmp.name.startswith(".b.png.")
        assert tmp.suffix == ".png"  # path-based writers can infer the format
        tmp.write_bytes(b"png")
        assert not (tmp_path / "b.png").exists()
    assert (tmp_path / "b.png").read_bytes() == b"png"

    with pytest.raises(ValueError, match="boom"):
        with io.atomic_output(tmp_path / "c.png") as tmp:
            tmp.write_bytes(b"half")
            raise ValueError("boom")
    assert _listing(tmp_path) == ["a.bin", "b.png"]


# ------------------------------------------------------------------------------------ JSON


def test_write_json(tmp_path):
    record = {"b": np.float32(1.5), "a": np.arange(3), "path": tmp_path / "x", "n": np.int64(2)}
    path = io.write_json(record, tmp_path / "r.json", sort_keys=True)
    text = path.read_text()
    assert text.endswith("\n") and text.startswith('{\n  "a": [')
    assert json.loads(text) == {"a": [0, 1, 2], "b": 1.5, "n": 2, "path": str(tmp_path / "x")}

    with pytest.raises(OutputExistsError, match="--force"):
        io.write_json({}, path)
    io.write_json({"x": 1}, path, force=True)
    assert json.loads(path.read_text()) == {"x": 1}

    with pytest.raises(InputError, match=r"r2\.json.*NaN"):
        io.write_json({"x": float("nan")}, tmp_path / "r2.json")
    with pytest.raises(InputError, match="not JSON serializable"):
        io.write_json({"x": object()}, tmp_path / "r2.json")
    with pytest.raises(InputError, match=r"expected one of \.json"):
        io.write_json({}, tmp_path / "r.txt")
    assert _listing(tmp_path) == ["r.json"]


# ------------------------------------------------------------------------ bad output paths


def test_write_refuses_bad_paths_before_writing(tmp_path):
    mesh = _sphere()
    with pytest.raises(InputError, match=r"mesh\.stl.*'\.stl'.*\.obj, \.ply, \.glb"):
        io.write_mesh(mesh, tmp_path / "mesh.stl")
    with pytest.raises(InputError, match=r"'\(none\)'"):
        io.check_output_path(tmp_path / "mesh")
    missing = tmp_path / "no" / "such"
    with pytest.raises(InputError, match=re.escape(str(missing)) + ".*does not exist"):
        io.write_mesh(mesh, missing / "mesh.ply")
    assert not (tmp_path / "no").exists()  # no folder created silently
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="is not a folder"):
        io.write_mesh(mesh, tmp_path / "file" / "mesh.ply")
    (tmp_path / "dir.ply").mkdir()
    with pytest.raises(InputError, match="is a directory"):
        io.write_mesh(mesh, tmp_path / "dir.ply", force=True)
    with pytest.raises(InputError, match="ply_encoding"):
        io.write_mesh(mesh, tmp_path / "m.ply", ply_encoding="text")
    assert _listing(tmp_path) == ["dir.ply", "file"]


def test_unwritable_folder_reported(tmp_path, monkeypatch):
    # simulated: the tests may run as root, who can write anywhere
    with monkeypatch.context() as patch:
        patch.setattr(io.os, "access", lambda *args, **kwargs: False)
        with pytest.raises(InputError, match=re.escape(str(tmp_path)) + " is not writable"):
            io.check_output_path(tmp_path / "m.ply")


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root can write anywhere")
def test_unwritable_folder(tmp_path):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o500)
    try:
        with pytest.raises(InputError, match="not writable"):
            io.check_output_path(folder / "m.ply")
    finally:
        folder.chmod(0o700)


def test_write_refuses_bad_meshes(tmp_path):
    sphere = _sphere(colours=False)
    cases = [
        (trimesh.Trimesh(), r"found 0 vertices and 0 faces"),
        (trimesh.Trimesh(sphere.vertices, np.zeros((0, 3), int), process=False), r"and 0 faces"),
        (np.zeros((3, 3)), r"expected a trimesh\.Trimesh, found ndarray"),
        (trimesh.Scene(sphere), r"found Scene"),
    ]
    for bad_value in (np.nan, np.inf):
        vertices = sphere.vertices.copy()
        vertices[7, 1] = bad_value
        cases.append(
            (trimesh.Trimesh(vertices, sphere.faces, process=False), r"NaN/inf in 1 of .*index 7")
        )
    out_of_range = trimesh.Trimesh(sphere.vertices, sphere.faces.copy(), process=False)
    out_of_range.faces[0, 0] = len(sphere.vertices)
    cases.append((out_of_range, r"face indices must lie in"))
    for mesh, message in cases:
        with pytest.raises(InputError, match=r"m\.ply.*" + message):
            io.write_mesh(mesh, tmp_path / "m.ply")
    assert _listing(tmp_path) == []


# ------------------------------------------------------------------------- bad input files


def test_read_missing_directory_and_extension(tmp_path):
    with pytest.raises(InputError, match=re.escape(str(tmp_path / "nope.ply")) + " does not exist"):
        io.read_mesh(tmp_path / "nope.ply")
    with pytest.raises(InputError, match="is a directory; expected a mesh file"):
        io.read_mesh(tmp_path)
    stl = tmp_path / "mesh.stl"
    stl.write_bytes(trimesh.creation.box().export(file_type="stl"))
    with pytest.raises(InputError, match=r"mesh\.stl.*'\.stl'; expected one of \.obj, \.ply, \.glb"):
        io.read_mesh(stl)


RANDOM_BYTES = bytes(np.random.default_rng(0).integers(0, 256, 2000, dtype=np.uint8))


def _truncated(suffix: str) -> bytes:
    data = _sphere().export(file_type=suffix[1:])
    return data[: len(data) // 2]


@pytest.mark.parametrize(
    "name, content, message",
    [
        ("random.ply", RANDOM_BYTES, r"not a readable PLY file \(corrupt or truncated\)"),
        ("text.ply", b"hello world\n", r"not a readable PLY file"),
        ("empty.ply", b"", r"not a readable PLY file"),
        ("half.ply", None, r"not a readable PLY file"),
        ("random.glb", RANDOM_BYTES, r"not a readable binary glTF \(GLB\) file"),
        ("text.glb", b"hello world\n", r"not a readable binary glTF \(GLB\) file"),
        ("empty.glb", b"", r"not a readable binary glTF \(GLB\) file"),
        ("half.glb", None, r"not a readable binary glTF \(GLB\) file"),
        ("random.obj", RANDOM_BYTES, r"expected text, found binary data"),
        ("text.obj", b"hello world\n", r"holds no triangle mesh: expected triangles, found nothing"),
        ("empty.obj", b"", r"holds no triangle mesh"),
        ("points.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\n", r"found a point cloud of 3 points"),
        ("badindex.obj", b"v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 9\n", r"not a readable Wavefront OBJ"),
        ("nan.obj", b"v nan 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 3\n", r"expected finite vertex"),
    ],
)
def test_read_bad_content(tmp_path, name, content, message):
    path = tmp_path / name
    path.write_bytes(_truncated(path.suffix) if content is None else content)
    with pytest.raises(InputError, match=re.escape(str(path)) + ".*" + message):
        io.read_mesh(path)


@pytest.mark.parametrize("suffix", [".ply", ".glb"])
def test_read_point_cloud(tmp_path, suffix):
    cloud = trimesh.PointCloud(_sphere().vertices)
    path = tmp_path / f"cloud{suffix}"
    data = (cloud if suffix == ".ply" else trimesh.Scene(cloud)).export(file_type=suffix[1:])
    path.write_bytes(data)
    with pytest.raises(InputError, match=r"holds no triangle mesh.*point cloud of 162 points"):
        io.read_mesh(path)


def test_read_never_leaks_parser_errors(tmp_path):
    # corrupt/truncated variants of valid files: InputError or a valid mesh, nothing else
    rng = np.random.default_rng(1)
    sphere = _sphere()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sources = {
            ".ply": sphere.export(file_type="ply"),
            ".glb": sphere.export(file_type="glb"),
            ".obj": sphere.export(file_type="obj").encode(),
        }
    for suffix, data in sources.items():
        for i in range(30):
            blob = bytearray(data)
            if i % 2:
                blob = blob[: rng.integers(0, len(blob))]
            else:
                for _ in range(rng.integers(1, 10)):
                    blob[rng.integers(0, len(blob))] = rng.integers(0, 256)
            path = tmp_path / f"fuzz{i}{suffix}"
            path.write_bytes(bytes(blob))
            try:
                mesh = io.read_mesh(path)
            except InputError as exc:
                assert str(path) in str(exc)
            else:
                assert np.isfinite(mesh.vertices).all() and mesh.faces.max() < len(mesh.vertices)

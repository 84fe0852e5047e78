"""Dense and adaptive extraction: analytic accuracy, conservativeness, orientation,
watertightness, stats and bad input."""

import numpy as np
import pytest
import scipy.ndimage as ndi
import torch

from recon.errors import FieldError, InputError, ResourceError
from recon.extract import ExtractConfig, Extractor, Grid, extract
from recon.field import (
    Bounds,
    BoxField,
    CapsulesField,
    Field,
    FieldKind,
    SoftOccupancyField,
    SphereField,
    TorusField,
)


def _run(field, resolution, dense=False, **kw):
    return Extractor(ExtractConfig(resolution=resolution, dense=dense, **kw)).extract(field, keep_grid=True)


@pytest.mark.parametrize("resolution", [32, 64, 128])
@pytest.mark.parametrize("dense", [False, True])
def test_sphere_radius_and_volume(resolution, dense):
    center, radius = np.array([0.3, 1.0, -0.2]), 0.5
    result = _run(SphereField(center, radius), resolution, dense)
    mesh, h = result.mesh, result.grid.spacing
    dist = np.linalg.norm(mesh.vertices - center, axis=1)
    assert np.abs(dist - radius).max() <= h / 2  # every vertex within half a voxel
    assert mesh.volume == pytest.approx(4 / 3 * np.pi * radius**3, rel=0.01)
    assert mesh.is_watertight
    np.testing.assert_allclose(mesh.vertices.mean(0), center, atol=h / 4)  # world metres, no normalisation


@pytest.mark.parametrize("dense", [False, True])
def test_a_sharp_occupancy_is_placed_between_samples_on_its_logits(dense):
    """A near-binary occupancy (a sigmoid a twentieth of a voxel wide) gives linear
    interpolation vertices near edge midpoints, a staircase; on the logits they land on
    the surface. Signs, hence the topology, are the same either way."""
    center, radius = np.array([0.05, -0.1, 0.2]), 0.4
    sphere = SphereField(center, radius)
    h = Grid.from_bounds(sphere.bounds, 48).spacing
    sharp = SoftOccupancyField(sphere, width=h / 20)
    errors = {}
    for how in ("linear", "logit", "auto"):
        result = _run(sharp, 48, dense, interpolation=how)
        r = np.linalg.norm(result.mesh.vertices - center, axis=1)
        errors[how] = float(np.sqrt(np.mean((r - radius) ** 2))) / h
        assert result.stats.interpolation == ("linear" if how == "linear" else "logit")
        signs = result.sign_grid if how == "linear" else signs
    assert errors["linear"] > 0.1 and errors["logit"] < 0.01 and errors["auto"] == errors["logit"]
    assert np.array_equal(result.sign_grid, signs)
    # a signed distance is placed linearly; logits are refused for it by name
    assert _run(sphere, 32, dense).stats.interpolation == "linear"
    with pytest.raises(InputError, match="interpolation logit: needs an occupancy field"):
        _run(sphere, 32, dense, interpolation="logit")


FIELDS = {
    "sphere": lambda: SphereField(radius=0.45),
    "torus": lambda: TorusField(major=0.3, minor=0.08),
    "capsules": lambda: CapsulesField.stick_figure(),
    # a soft, low-contrast occupancy: values stay within 0.5 +- 0.05 over most of the box
    "soft": lambda: SoftOccupancyField(CapsulesField.stick_figure(), width=2.0),
    "box": lambda: BoxField(),
}


@pytest.mark.parametrize("name", list(FIELDS))
@pytest.mark.parametrize("resolution", [48, 97])
def test_adaptive_sign_grid_equals_dense(name, resolution, monkeypatch):
    import recon.extract as ex

    seen = {}  # the adaptive run's sample store and every batch it evaluated, for the diagnosis
    original = ex._SparseBlocks.__init__

    def recording_init(self, *args, **kwargs):
        original(self, *args, **kwargs)
        seen["blocks"], seen["batches"], evaluate_batch = self, [], self.eval_fn

        def recorded(p):
            g = evaluate_batch(p)
            seen["batches"].append((p.copy(), g.copy()))
            return g

        self.eval_fn = recorded

    field = FIELDS[name]()
    monkeypatch.setattr(ex._SparseBlocks, "__init__", recording_init)
    a = _run(field, resolution)
    monkeypatch.undo()
    d = _run(field, resolution, dense=True)
    assert a.sign_grid.shape == d.sign_grid.shape == a.grid.shape
    wrong = a.sign_grid != d.sign_grid
    # the message says enough to tell a refinement miss from a sign-grid bookkeeping error
    assert not wrong.any(), (
        f"{int(wrong.sum())} samples differ at {np.argwhere(wrong)[:5].tolist()}; evaluated there: "
        f"{a.evaluated_grid[wrong][:5].tolist()}; adaptive inside: {a.sign_grid[wrong][:5].tolist()}; "
        f"faces {len(a.mesh.faces)} vs {len(d.mesh.faces)}; rounds {a.stats.refinement_rounds}\n"
        + _diagnose(field, a.grid, seen, np.argwhere(wrong)[:3])
    )
    assert a.stats.evaluations < d.stats.evaluations
    # same grid, same signs, same values where it matters, same blocks -> the very same mesh
    assert len(a.mesh.faces) == len(d.mesh.faces)
    np.testing.assert_array_equal(np.sort(a.mesh.vertices, axis=0), np.sort(d.mesh.vertices, axis=0))


def _diagnose(field, grid, seen, samples) -> str:
    """Per disagreeing sample: what its evaluation batch returned, what the store and each
    block holding it keep, and a fresh evaluation — telling a bookkeeping error (blocks
    differ from the store) from a field that answered differently (store ≠ fresh)."""
    from recon.field import evaluate

    sb, lines = seen["blocks"], []
    keys, vals = np.concatenate(sb._store_keys), np.concatenate(sb._store_vals)
    for i in samples:
        p = i + 1  # padded index
        lines.append(f"sample {i.tolist()} at {grid.world(i[None])[0].tolist()}: store g {vals[keys == sb.key(p[None])[0]].tolist()}, "
                     f"fresh value {evaluate(field, grid.world(i[None])).tolist()}")
        for slot in range(sb.count):
            loc = p - sb.coords[slot] * sb.B
            if ((loc >= 0) & (loc <= sb.B)).all():
                lines.append(f"  block {sb.coords[slot].tolist()}: g {sb.vals[slot][tuple(loc)]} known {sb.known[slot][tuple(loc)]}")
        for k, (bp, bg) in enumerate(seen["batches"]):
            hit = np.flatnonzero((bp == p).all(1))
            if len(hit):
                again = evaluate(field, grid.world(bp - 1))
                lines.append(f"  batch {k} ({len(bp)} points): g {bg[hit].tolist()}; the whole batch again: values "
                             f"{again[hit].tolist()}, max |change| {float(np.abs(np.abs(again) - np.abs(bg)).max()):.3g}")
                lines.append("  " + _batch_error_pattern(field, grid, bp, bg, again, k))
    return "\n".join(lines)


def _batch_error_pattern(field, grid, bp, bg, again, k) -> str:
    """What kind of error a wrongly evaluated batch carries, against a float64 evaluation
    of the same points: its size, that of a re-evaluation, and its distance from an
    evaluation at float16-rounded coordinates. Dumps the batch to ``$RECON_FLAKE_DUMP``
    (a folder) when that is set, for offline analysis (docs/EXTRACTION.md)."""
    import os

    world64 = np.asarray(grid.origin) + (bp - 1).astype(np.float64) * grid.spacing
    with torch.no_grad():
        ref = field(torch.from_numpy(world64)).double().numpy()
        half = field(torch.from_numpy(world64.astype(np.float16).astype(np.float32))).double().numpy()
    rec = np.abs(bg.astype(np.float64))  # |g| = |value - level| for either side; level is 0 here
    err, err_again, err_half = rec - np.abs(ref), np.abs(again) - np.abs(ref), rec - np.abs(half)
    rel = np.abs(err) / np.maximum(np.abs(ref), 1e-6)
    out = (f"batch {k} vs float64: recorded max err {np.abs(err).max():.3g} (median rel {np.median(rel):.3g}), "
           f"again max err {np.abs(err_again).max():.3g}, recorded vs float16 coordinates max {np.abs(err_half).max():.3g}")
    dump = os.environ.get("RECON_FLAKE_DUMP")
    if dump:
        path = os.path.join(dump, f"flake_{os.getpid()}_{k}.npz")
        np.savez(path, bp=bp, bg=bg, again=again, ref=ref, world64=world64, origin=np.asarray(grid.origin),
                 spacing=grid.spacing, threads=torch.get_num_threads(), config=torch.__config__.show(),
                 parallel=torch.__config__.parallel_info())
        out += f"; dumped to {path}"
    return out


def test_soft_field_really_is_low_contrast():
    field = FIELDS["soft"]()
    g = Grid.from_bounds(field.bounds, 16)
    idx = np.stack(np.meshgrid(*[np.arange(s) for s in g.shape], indexing="ij"), -1).reshape(-1, 3)
    v = field(torch.from_numpy(g.world(idx))).numpy()
    assert np.mean(np.abs(v - 0.5) < 0.05) > 0.5  # a |v - 0.5| < 0.05 octree would refine most of it


def test_guarantee_holds_on_features_thinner_than_a_voxel():
    """A needle thinner than a voxel and a speck smaller than a coarse cell: the adaptive
    grid may differ from the dense one only on inside/outside components that contain
    no evaluated sample (the documented limit), and nowhere else."""
    field = CapsulesField(
        np.array([[[0, 0, 0], [0, 0, 0.01]], [[0, 0, 0], [0.8, 0.3, 0.1]], [[-0.5, -0.5, -0.5]] * 2]),
        np.array([0.3, 0.006, 0.01]),
        bounds=Bounds((-1, -1, -1), (1, 1, 1)),
    )
    a, d = _run(field, 128), _run(field, 128, dense=True)
    wrong = a.sign_grid != d.sign_grid
    assert wrong.any()  # the case is hard enough to exercise the limit
    for side in (True, False):
        labels, _ = ndi.label(d.sign_grid == side)
        for lab in np.unique(labels[wrong & (d.sign_grid == side)]):
            assert not a.evaluated_grid[labels == lab].any()


def test_thin_attached_feature_is_followed():
    """A rod one voxel thick attached to a ball is found in full, though it lies between
    coarse samples: the refinement follows sign changes, not a coarse sample pattern."""
    field = CapsulesField(
        np.array([[[0, 0, 0], [0, 0, 0.001]], [[0.3, 0, 0], [0.9, 0.37, 0.21]]]),
        np.array([0.3, 0.012]),
        bounds=Bounds((-1, -1, -1), (1, 1, 1)),
    )
    a, d = _run(field, 128), _run(field, 128, dense=True)
    assert int((a.sign_grid != d.sign_grid).sum()) == 0
    assert a.stats.evaluations < 0.2 * d.stats.evaluations


@pytest.mark.parametrize("dense", [False, True])
def test_outward_orientation_for_every_kind(dense):
    sdf = TorusField()
    occ = SoftOccupancyField(sdf, width=0.02)
    for field in (sdf, occ):
        mesh = _run(field, 64, dense).mesh
        assert mesh.volume > 0
        # face normals point away from the tube's centre circle
        c = mesh.triangles_center
        ring = c.copy()
        ring[:, 1] = 0
        ring[:, [0, 2]] *= (0.35 / np.linalg.norm(c[:, [0, 2]], axis=1))[:, None]
        assert np.mean(np.einsum("ij,ij->i", mesh.face_normals, c - ring) > 0) > 0.99


@pytest.mark.parametrize("dense", [False, True])
def test_open_boundary_is_capped_watertight(dense):
    # bounds cut the box in half along x: the surface leaves the grid there
    field = BoxField(half_size=(0.4, 0.3, 0.2), bounds=Bounds((0.0, -0.5, -0.5), (0.6, 0.5, 0.5)))
    result = _run(field, 64, dense)
    assert result.mesh.is_watertight and result.mesh.volume > 0
    h = result.grid.spacing
    lo = np.asarray(result.grid.origin)
    assert result.mesh.vertices[:, 0].min() >= lo[0] - h / 2 - 1e-6  # capped half a voxel outside


def test_stats_record():
    result = _run(SphereField(radius=0.4), 64)
    s = result.stats
    assert s.dense_evaluations == 64**3 == result.grid.num_points
    assert 0 < s.evaluations < s.dense_evaluations and s.evaluated_fraction == s.evaluations / 64**3
    assert {"evaluate", "refine", "marching_cubes", "weld"} <= set(s.stage_seconds)
    assert s.peak_rss_bytes > 0 and s.vertices == len(result.mesh.vertices)
    d = s.to_dict()
    assert d["grid_shape"] == [64, 64, 64] and d["mode"] == "adaptive"


def test_grid_is_isotropic_and_covers_the_bounds():
    b = Bounds((0, 0, 0), (1.0, 2.0, 0.5))
    g = Grid.from_bounds(b, 101)
    assert g.shape[1] == 101 and g.spacing == pytest.approx(0.02)
    lo, hi = np.asarray(g.origin), np.asarray(g.origin) + (np.asarray(g.shape) - 1) * g.spacing
    assert (lo <= np.asarray(b.lo) + 1e-9).all() and (hi >= np.asarray(b.hi) - 1e-9).all()


# --------------------------------------------------------------------------- bad input


class _NaNField(Field):
    def __init__(self):
        super().__init__(Bounds((-1, -1, -1), (1, 1, 1)), FieldKind.SIGNED_DISTANCE)

    def forward(self, points):
        d = torch.linalg.norm(points, dim=1) - 0.5
        d[points[:, 0] > 0.7] = float("nan")
        return d


@pytest.mark.parametrize("dense", [False, True])
def test_nan_values_are_reported(dense):
    with pytest.raises(FieldError, match="non-finite values"):
        _run(_NaNField(), 32, dense)


@pytest.mark.parametrize("dense", [False, True])
def test_empty_and_full_fields_are_reported(dense):
    empty = SphereField(center=(5, 5, 5), radius=0.1, bounds=Bounds((-1, -1, -1), (1, 1, 1)))
    with pytest.raises(FieldError, match="no surface in its bounds.*are outside"):
        _run(empty, 32, dense)
    full = SphereField(radius=10, bounds=Bounds((-1, -1, -1), (1, 1, 1)))
    with pytest.raises(FieldError, match="no surface in its bounds.*are inside"):
        _run(full, 32, dense)


@pytest.mark.parametrize("dense", [False, True])
def test_level_outside_value_range(dense):
    occ = SoftOccupancyField(SphereField(radius=0.5), width=0.05)
    with pytest.raises(FieldError, match=r"level 1.5 lies outside the field's value range"):
        _run(occ, 32, dense, level=1.5)


def test_bad_config_values():
    with pytest.raises(InputError, match="resolution: expected an integer >= 8"):
        ExtractConfig(resolution=4).validate()
    with pytest.raises(InputError, match="coarse_resolution"):
        Extractor(ExtractConfig(coarse_resolution=1))
    with pytest.raises(InputError, match="level: expected a finite number"):
        extract(SphereField(), level=float("nan"))
    with pytest.raises(InputError, match="interpolation: expected one of auto, linear, logit, got 'cubic'"):
        ExtractConfig(interpolation="cubic").validate()


def test_memory_estimate_refuses_oversized_work():
    with pytest.raises(ResourceError, match="dense extraction at resolution 200.*above the limit"):
        _run(SphereField(), 200, dense=True, memory_limit_gb=0.01)
    with pytest.raises(ResourceError, match="adaptive extraction needs more than"):
        _run(SphereField(), 200, memory_limit_gb=0.001)


def test_thin_bounds_keep_coarse_samples_on_every_axis():
    # 200 x 200 x 4 points: a block edge of 8 would leave no lattice plane inside z
    field = BoxField(half_size=(0.4, 0.4, 0.004), bounds=Bounds((-0.5, -0.5, -0.0075), (0.5, 0.5, 0.0075)))
    a, d = _run(field, 200), _run(field, 200, dense=True)
    assert a.grid.shape[2] <= 4
    assert int((a.sign_grid != d.sign_grid).sum()) == 0 and a.mesh.is_watertight


def test_far_evaluations_are_the_grid_points_beyond_n_voxels_of_the_surface():
    """Dense: every grid point is evaluated, so the share is the analytic share of grid
    points more than 2 voxels from the sphere; adaptive spends almost nothing there."""
    sphere = SphereField((0.0, 0.0, 0.0), 0.5)
    dense = extract(sphere, ExtractConfig(resolution=40, dense=True, far_voxels=2.0))
    g = dense.grid
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in g.shape], indexing="ij"), -1).reshape(-1, 3)
    r = np.linalg.norm(g.world(idx).astype(np.float64), axis=1)
    expected = np.mean(np.abs(r - 0.5) > 2.0 * g.spacing)
    assert dense.stats.far_evaluation_fraction == pytest.approx(expected, abs=0.01)  # the mesh is within ~0.1 voxel
    adaptive = extract(sphere, ExtractConfig(resolution=128, coarse_resolution=16, far_voxels=2.0))
    dense_128 = extract(sphere, ExtractConfig(resolution=128, dense=True, far_voxels=2.0))
    assert adaptive.stats.far_evaluation_fraction < 0.5 * dense_128.stats.far_evaluation_fraction
    assert adaptive.sign_grid is None  # measured without keeping the grids
    assert extract(sphere, ExtractConfig(resolution=40)).stats.far_evaluation_fraction is None
    with pytest.raises(InputError, match="far_voxels"):
        ExtractConfig(far_voxels=0.0).validate()

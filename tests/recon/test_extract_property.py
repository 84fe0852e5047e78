"""The adaptive extraction guarantee of docs/EXTRACTION.md, as a property: on random
unions of spheres, capsules and boxes (parts thinner than a voxel, isolated specks),
at random resolutions, coarse resolutions and offsets, the adaptive sign grid equals
the dense one except on inside/outside components that hold no evaluated sample.

The examples are drawn from a fixed seed, so CI runs the same cases every time;
``RECON_PROPERTY_EXAMPLES=N`` runs N of them (and ``RECON_PROPERTY_RANDOM=1`` new ones)
to search further by hand."""

import os

import numpy as np
import pytest
import scipy.ndimage as ndi
import torch

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from recon.errors import FieldError  # noqa: E402
from recon.extract import ExtractConfig, Extractor, _block_size  # noqa: E402
from recon.field import Bounds, Field, FieldKind  # noqa: E402

EXAMPLES = int(os.environ.get("RECON_PROPERTY_EXAMPLES", "20"))


class UnionField(Field):
    """Signed distance (exact outside each part, a lower bound inside the union) to a
    union of spheres, capsules and axis-aligned boxes; float32 norms through
    ``torch.linalg.vector_norm`` (a deterministic field, as the guarantee assumes)."""

    def __init__(self, parts: list[tuple], bounds: Bounds):
        super().__init__(bounds, FieldKind.SIGNED_DISTANCE)
        self.parts = parts

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        d = torch.full((len(points),), float("inf"))
        for kind, a, b, r in self.parts:
            a, b = torch.tensor(a, dtype=torch.float32), torch.tensor(b, dtype=torch.float32)
            if kind == "capsule":  # a sphere when a == b
                ab = b - a
                t = ((points - a) @ ab / max(float(ab @ ab), 1e-12)).clamp(0, 1)
                di = torch.linalg.vector_norm(points - (a + t[:, None] * ab), dim=1) - r
            else:  # box: centre a, half-sizes b
                q = (points - a).abs() - b
                di = torch.linalg.vector_norm(q.clamp(min=0), dim=1) + q.max(1).values.clamp(max=0)
            d = torch.minimum(d, di)
        return d


coordinate = st.floats(-0.75, 0.75, allow_nan=False, width=32)
point = st.tuples(coordinate, coordinate, coordinate)
radius = st.one_of(st.floats(0.002, 0.02), st.floats(0.02, 0.4))  # thinner than a voxel, or a body part
capsule = st.tuples(st.just("capsule"), point, point, radius)
sphere = point.flatmap(lambda p: st.tuples(st.just("capsule"), st.just(p), st.just(p), radius))
box = st.tuples(st.just("box"), point, st.tuples(*[st.floats(0.002, 0.3)] * 3), st.just(0.0))
part = st.one_of(capsule, sphere, box)


@settings(max_examples=EXAMPLES, deadline=None, derandomize=not os.environ.get("RECON_PROPERTY_RANDOM"),
          database=None)
@given(parts=st.lists(part, min_size=1, max_size=5), resolution=st.integers(16, 56),
       coarse=st.sampled_from([4, 8, 16, 32]), offset=point)
def test_adaptive_equals_dense_but_on_components_without_samples(parts, resolution, coarse, offset):
    lo = np.asarray(offset) * 0.1 - 1.0
    field = UnionField(parts, Bounds(tuple(lo), tuple(lo + 2.0)))
    probe = field(torch.from_numpy(np.random.default_rng(0).uniform(lo, lo + 2, (4096, 3)).astype(np.float32)))
    hypothesis.assume(bool((probe < 0).any()) and bool((probe > 0).any()))  # a surface the extractor can find

    def run(dense):
        cfg = ExtractConfig(resolution=resolution, coarse_resolution=coarse, dense=dense, progress=False)
        return Extractor(cfg).extract(field, keep_grid=True)

    try:
        d = run(True)
    except FieldError:  # no sign change at this resolution at all: nothing to compare
        hypothesis.assume(False)
    try:
        a = run(False)
        adaptive_inside, evaluated = a.sign_grid, a.evaluated_grid
    except FieldError:
        # every coarse-lattice sample on one side: the adaptive run stops there, which the
        # guarantee allows only if no lattice sample lies in any component of the other side
        lattice = np.zeros(d.grid.shape, bool)
        block = _block_size(d.grid.shape, coarse)
        lattice[tuple(np.ix_(*[np.arange(block - 1, n, block) for n in d.grid.shape]))] = True  # padded k*B - 1
        side = bool(d.sign_grid[lattice].all())
        adaptive_inside, evaluated = np.full(d.grid.shape, side), lattice
    wrong = adaptive_inside != d.sign_grid
    for side in (True, False):
        labels, _ = ndi.label(d.sign_grid == side)
        for lab in np.unique(labels[wrong & (d.sign_grid == side)]):
            component = labels == lab
            assert not evaluated[component].any(), (
                f"{int((wrong & component).sum())} samples differ in a component of {int(component.sum())} that "
                f"holds {int(evaluated[component].sum())} evaluated samples")

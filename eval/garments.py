"""Procedural garments and hair for the synthetic scans of :mod:`eval.scans`.

Every garment is turned into one or more *pieces*: a closed solid given as a signed
distance-like :class:`recon.field.Field` (negative inside, metres) with its own tight
bounds, plus a colour function. :mod:`eval.scans` extracts each piece with
:func:`recon.extract.extract` and unions the pieces with the exact body mesh. This
module knows the garments; :mod:`eval.scans` knows how to combine and save them.

Body coordinates
----------------
Garment boundaries are defined on the body's **rest mesh** (``PosedBody.rest_vertices``,
world axes), so they sit at the same anatomical place in every pose, and in units
that scale with the body:

* ``s_arm`` (per side): position along the rest arm polyline, 0 at the shoulder joint
  (``upperarm01``), 1 at the elbow (``lowerarm01``), 2 at the wrist (``wrist``);
  extrapolated beyond the ends (the hand is > 2).
* ``s_leg`` (per side): 0 at the hip joint (``upperleg01``), 1 at the knee
  (``lowerleg01``), 2 at the ankle (``foot``); the foot is > 2.
* ``u`` (torso): rest height, 0 at the hip joints, 1 at the neck base (``neck01``).
* Part weights from the skinning weights: arm (upper arm down to the fingertips), leg
  (thigh down to the toes), head (head and eyes), neck.

A per-vertex **coverage** ``c`` (metres-like, > 0 where the garment covers the skin)
blends the rules of the parts by their skinning weights (e.g. a sleeve is
``(sleeve - s_arm) * upper-arm length`` on arm vertices, the torso rule elsewhere), so
the boundary is a smooth curve on the skin.

Piece kinds
-----------
* **Tight** (t-shirt, long-sleeve, leggings, shorts, the upper part of dress and jacket,
  the thigh part of wide trousers, shoes, the hair cap): a shell around the covered
  skin, ``max(d - off, -(d + inner), -c)`` where ``d`` is the signed distance to the
  posed body, ``c`` the coverage interpolated at the closest body point (so the hem is a
  clean step of the garment's thickness), ``inner`` a depth inside the body (hidden by
  the union) and ``off = thickness + fold_amplitude * folds`` with ``folds`` a sum of
  random plane waves evaluated at the closest point's *rest* position (folds stick to
  the cloth across poses). A garment on top of another tight one is raised by the
  under-garment's largest offset wherever that one covers the skin (no z-fighting).
* **Skirt-like** (skirt, the skirt of a dress, the hem of a jacket): a shell around a
  vertical axis through the pelvis, its radius a table over height and azimuth: the
  radial function of the 2-D convex hull of every non-arm body vertex between the
  waist and that height (cumulative from the waist down, so it flares and never
  follows the body between the legs; smoothed along the axis without dropping below
  the hull) plus ease, flare and sinusoidal flutes; kept outside a skirt-like layer
  under it (a jacket's hem over a skirt) and outside tight layers; dented
  inward where a hanging hand would cut it; solid in a band at the top (where it holds
  on to the body), hollow and open below, ending at the hem.
* **Cone** (lower legs of wide trousers): the same construction (:class:`AxisShell`)
  around each posed knee-ankle axis: the hull of the shin plus ease, flaring from the
  knee to the hem; its top tapers into the thigh so no ledge shows.
* **Hair volume** (long, bun): a round cone (long) or sphere (bun) behind the head in
  the head bone's frame, unioned with the hair cap.

Thin shells are kept at least ``min_thickness`` thick (three voxels, set by
:mod:`eval.scans`) so that marching cubes never perforates them, and loose shells keep
half of that (at least 4 mm) clear of the body's hull.

The signed distance to the body is the exact point-triangle distance (open3d) signed by
the angle-weighted pseudonormal of the closest feature (face, edge or vertex;
Baerentzen and Aanaes 2005), which is exact for the closed main body surface and about
5x cheaper than a winding number; the eyeballs and the tongue are left out of these
queries (they are separate closed components).

Colours
-------
Per-vertex albedo is a base colour with a procedural pattern (``solid``, ``stripes``,
``checks``, ``dots``) evaluated at *pattern coordinates*: the rest position of the
closest body point for tight pieces (patterns follow the body across poses), (arc
length, height) around the axis for skirt-like and cone pieces. Skin gets a tone with
a faint low-frequency variation; eyes get sclera, iris and pupil.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch

from recon.body import PosedBody
from recon.checks import is_number
from recon.errors import InputError
from recon.field import Bounds, Field, FieldKind
from recon.meshquery import MeshQuery

__all__ = [
    "GARMENT_TYPES",
    "GARMENT_PARAMS",
    "GARMENT_LAYERS",
    "HAIR_STYLES",
    "HAIR_PARAMS",
    "PATTERNS",
    "SKIN_TONES",
    "GARMENT_COLOURS",
    "HAIR_COLOURS",
    "Garment",
    "Hair",
    "BodySurface",
    "Piece",
    "build_pieces",
    "body_colours",
]

# --------------------------------------------------------------------------------------
# Catalogue
# --------------------------------------------------------------------------------------

_TIGHT_FOLDS = {
    "fold_amplitude": (0.003, 0.0, 0.02, "m, extra offset of the fold crests"),
    "fold_wavelength": (0.07, 0.01, 0.5, "m, typical fold spacing"),
}
_TOP = {
    "sleeve": (0.45, 0.0, 1.95, "sleeve end on the arm scale (0 shoulder, 1 elbow, 2 wrist)"),
    "hem": (-0.12, -0.5, 0.6, "hem height on the torso scale (0 hip joints, 1 neck base)"),
    "neckline": (0.03, 0.0, 0.25, "m, depth of the neckline's front dip below the neck base"),
    "thickness": (0.003, 0.001, 0.03, "m, offset of the cloth from the skin"),
}
_BOTTOM = {
    "waist": (0.12, -0.2, 0.6, "waistband height on the torso scale"),
    "thickness": (0.0025, 0.001, 0.03, "m, offset of the cloth from the skin"),
}
_LOOSE = {
    "ease": (0.015, 0.003, 0.15, "m, gap between the body's hull and the cloth at the top"),
    "flare": (0.06, 0.0, 0.5, "m, extra radius at the hem"),
    "flutes": (9.0, 0.0, 30.0, "number of vertical folds around the hem"),
    "flute_amplitude": (0.008, 0.0, 0.05, "m, radial amplitude of the flutes at the hem"),
    "shell": (0.004, 0.001, 0.03, "m, cloth thickness of the loose part"),
}

#: Parameters of every garment type: ``name -> (default, min, max, meaning)``.
GARMENT_PARAMS: dict[str, dict[str, tuple[float, float, float, str]]] = {
    "t-shirt": {**_TOP, **_TIGHT_FOLDS},
    "long-sleeve": {**_TOP, "sleeve": (1.92, 0.0, 1.98, _TOP["sleeve"][3]), **_TIGHT_FOLDS},
    "leggings": {
        "length": (1.96, 0.2, 2.05, "hem on the leg scale (0 hip, 1 knee, 2 ankle)"),
        **_BOTTOM,
        **_TIGHT_FOLDS,
        "fold_amplitude": (0.0015, 0.0, 0.02, _TIGHT_FOLDS["fold_amplitude"][3]),
    },
    "shorts": {
        "length": (0.55, 0.1, 1.3, "hem on the leg scale (0 hip, 1 knee, 2 ankle)"),
        **_BOTTOM,
        "thickness": (0.005, 0.001, 0.03, _BOTTOM["thickness"][3]),
        **_TIGHT_FOLDS,
    },
    "skirt": {
        "waist": (0.14, -0.2, 0.6, "waistband height on the torso scale"),
        "length": (1.1, 0.1, 2.0, "hem height on the leg scale (0 hip, 1 knee, 2 ankle)"),
        "band": (0.03, 0.01, 0.1, "m, height of the solid waistband"),
        **_LOOSE,
    },
    "dress": {
        **_TOP,
        "sleeve": (0.25, 0.0, 1.95, _TOP["sleeve"][3]),
        "neckline": (0.08, 0.0, 0.25, _TOP["neckline"][3]),
        "waist": (0.2, -0.1, 0.6, "height where the skirt starts, torso scale"),
        "length": (1.25, 0.1, 2.0, "hem height on the leg scale"),
        "band": (0.04, 0.01, 0.1, "m, height of the solid top of the skirt"),
        **_LOOSE,
        "flare": (0.1, 0.0, 0.5, _LOOSE["flare"][3]),
        **_TIGHT_FOLDS,
    },
    "wide-trousers": {
        "waist": (0.12, -0.2, 0.6, "waistband height on the torso scale"),
        "thickness": (0.008, 0.002, 0.04, "m, offset of the cloth from the thigh"),
        "length": (2.02, 1.3, 2.1, "hem on the leg scale (2 = ankle joint)"),
        "ease": (0.012, 0.003, 0.1, "m, gap around the leg below the knee"),
        "flare": (0.06, 0.0, 0.3, "m, extra radius at the hem"),
        "flutes": (6.0, 0.0, 20.0, "number of folds around the hem"),
        "flute_amplitude": (0.005, 0.0, 0.03, "m"),
        "shell": (0.004, 0.001, 0.03, "m, cloth thickness below the knee"),
        **_TIGHT_FOLDS,
        "fold_amplitude": (0.005, 0.0, 0.02, _TIGHT_FOLDS["fold_amplitude"][3]),
    },
    "jacket": {
        **_TOP,
        "sleeve": (1.9, 0.3, 1.98, _TOP["sleeve"][3]),
        "neckline": (0.1, 0.0, 0.25, _TOP["neckline"][3]),
        "thickness": (0.009, 0.003, 0.04, "m, offset of the jacket from the skin"),
        "waist": (0.25, 0.0, 0.6, "where the hem part starts standing off, torso scale"),
        "hem": (0.25, -0.3, 1.0, "hem height on the leg scale (0 hip, 1 knee)"),
        "band": (0.03, 0.01, 0.1, "m, solid band where the hem part meets the body"),
        **_LOOSE,
        "ease": (0.03, 0.01, 0.15, "m, stand-off of the hem part from the body's hull"),
        "flare": (0.03, 0.0, 0.3, _LOOSE["flare"][3]),
        "flutes": (0.0, 0.0, 30.0, _LOOSE["flutes"][3]),
        "shell": (0.006, 0.001, 0.03, _LOOSE["shell"][3]),
        **_TIGHT_FOLDS,
        "fold_amplitude": (0.005, 0.0, 0.02, _TIGHT_FOLDS["fold_amplitude"][3]),
    },
    "shoes": {
        "height": (1.92, 1.5, 2.05, "top edge on the leg scale (2 = ankle joint)"),
        "thickness": (0.007, 0.002, 0.03, "m, offset of the shoe from the skin"),
        "fold_amplitude": (0.0, 0.0, 0.01, _TIGHT_FOLDS["fold_amplitude"][3]),
        "fold_wavelength": (0.05, 0.01, 0.5, _TIGHT_FOLDS["fold_wavelength"][3]),
    },
}
#: The garment types, in catalogue order.
GARMENT_TYPES: tuple[str, ...] = tuple(GARMENT_PARAMS)
#: Stacking order (higher = worn on top): decides offsets and the colour at seams.
GARMENT_LAYERS: dict[str, int] = {
    "shoes": 1, "leggings": 2, "shorts": 2, "wide-trousers": 2,
    "t-shirt": 3, "long-sleeve": 3, "dress": 3, "skirt": 4, "jacket": 5,
}  # fmt: skip
_HAIR_LAYER = 6

#: Hair styles and their parameters ``name -> (default, min, max, meaning)``.
HAIR_PARAMS: dict[str, dict[str, tuple[float, float, float, str]]] = {
    "short": {
        "thickness": (0.008, 0.002, 0.04, "m, hair volume over the scalp"),
        "strand_amplitude": (0.002, 0.0, 0.01, "m, relief of the strands"),
    },
    "long": {
        "thickness": (0.015, 0.004, 0.05, "m, hair volume over the scalp"),
        "length": (0.22, 0.08, 0.45, "m, how far the hair falls below the head's centre"),
        "volume": (0.015, 0.0, 0.06, "m, extra width of the fall"),
        "strand_amplitude": (0.003, 0.0, 0.01, "m, relief of the strands"),
    },
    "bun": {
        "thickness": (0.008, 0.002, 0.04, "m, hair volume over the scalp"),
        "bun_radius": (0.045, 0.02, 0.08, "m"),
        "strand_amplitude": (0.002, 0.0, 0.01, "m, relief of the strands"),
    },
}
HAIR_STYLES: tuple[str, ...] = tuple(HAIR_PARAMS)

PATTERNS: tuple[str, ...] = ("solid", "stripes", "checks", "dots")

#: Skin tones (sRGB), light to dark (roughly Fitzpatrick I-VI, two shades each).
SKIN_TONES: tuple[tuple[int, int, int], ...] = (
    (246, 218, 196), (236, 200, 172), (225, 184, 153), (212, 165, 132), (196, 145, 110),
    (176, 125, 92), (152, 104, 74), (126, 84, 58), (100, 66, 46), (78, 52, 38),
)  # fmt: skip
#: Garment base colours (sRGB).
GARMENT_COLOURS: tuple[tuple[int, int, int], ...] = (
    (30, 30, 35), (235, 235, 230), (40, 60, 120), (150, 30, 40), (60, 110, 60),
    (200, 170, 60), (120, 120, 125), (90, 60, 40), (210, 120, 150), (60, 150, 170),
    (230, 110, 40), (110, 70, 140), (170, 150, 120), (20, 40, 70),
)  # fmt: skip
#: Hair colours (sRGB): black, browns, blond, auburn, grey.
HAIR_COLOURS: tuple[tuple[int, int, int], ...] = (
    (25, 20, 18), (55, 38, 28), (90, 62, 40), (140, 105, 70), (200, 170, 110),
    (130, 60, 35), (170, 170, 165),
)  # fmt: skip
_SCLERA = (235, 230, 222)
_PUPIL = (15, 12, 12)


def _check_rgb(what: str, value: Any) -> tuple[int, int, int]:
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):
        arr = np.empty(0)
    if (
        arr.shape != (3,)
        or not all(is_number(v) and float(v).is_integer() and 0 <= v <= 255 for v in arr.tolist())
    ):
        raise InputError(f"{what}: expected an RGB triple of integers in [0, 255], got {value!r}")
    return tuple(int(v) for v in arr.tolist())


def _check_params(
    what: str, params: Mapping[str, Any], table: Mapping[str, tuple[float, float, float, str]]
) -> dict[str, float]:
    if not isinstance(params, Mapping):
        raise InputError(f"{what}: params must be a mapping name -> number, got {type(params).__name__}")
    unknown = sorted(set(params) - set(table))
    if unknown:
        raise InputError(f"{what}: unknown parameter(s) {unknown}; valid parameters: {', '.join(table)}")
    out = {}
    for name, (default, lo, hi, meaning) in table.items():
        value = params.get(name, default)
        if not (is_number(value) and math.isfinite(float(value)) and lo <= float(value) <= hi):
            raise InputError(f"{what}: parameter '{name}' ({meaning}) must be in [{lo}, {hi}], got {value!r}")
        out[name] = float(value)
    return out


@dataclasses.dataclass(frozen=True)
class Garment:
    """One garment: its ``type`` (:data:`GARMENT_TYPES`), base ``colour`` (sRGB), a
    ``pattern`` (:data:`PATTERNS`) drawn in ``pattern_colour`` with period
    ``pattern_scale`` metres, and type-specific ``params`` (:data:`GARMENT_PARAMS`;
    missing ones take the defaults, all are stored). Validated on construction: an
    unknown type raises :class:`~recon.errors.InputError` listing the valid types."""

    type: str
    colour: tuple[int, int, int] = (40, 60, 120)
    pattern: str = "solid"
    pattern_colour: tuple[int, int, int] = (235, 235, 230)
    pattern_scale: float = 0.04
    params: Mapping[str, float] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.type not in GARMENT_PARAMS:
            raise InputError(
                f"unknown garment {self.type!r}; valid garments: {', '.join(GARMENT_TYPES)}"
            )
        what = f"garment {self.type!r}"
        object.__setattr__(self, "colour", _check_rgb(f"{what}: colour", self.colour))
        object.__setattr__(self, "pattern_colour", _check_rgb(f"{what}: pattern_colour", self.pattern_colour))
        if self.pattern not in PATTERNS:
            raise InputError(f"{what}: unknown pattern {self.pattern!r}; valid patterns: {', '.join(PATTERNS)}")
        if not (is_number(self.pattern_scale) and 0.005 <= float(self.pattern_scale) <= 0.5):
            raise InputError(f"{what}: pattern_scale must be in [0.005, 0.5] m, got {self.pattern_scale!r}")
        object.__setattr__(self, "pattern_scale", float(self.pattern_scale))
        object.__setattr__(self, "params", _check_params(what, self.params, GARMENT_PARAMS[self.type]))

    @property
    def layer(self) -> int:
        return GARMENT_LAYERS[self.type]

    def to_dict(self) -> dict[str, Any]:
        return {
            "type": self.type,
            "colour": list(self.colour),
            "pattern": self.pattern,
            "pattern_colour": list(self.pattern_colour),
            "pattern_scale": self.pattern_scale,
            "params": dict(self.params),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Garment":
        if not isinstance(d, Mapping) or "type" not in d:
            raise InputError(f"garment: expected a mapping with a 'type', got {d!r}")
        unknown = sorted(set(d) - {f.name for f in dataclasses.fields(cls)})
        if unknown:
            raise InputError(f"garment: unknown field(s) {unknown}")
        return cls(**{k: (tuple(v) if k.endswith("colour") else v) for k, v in d.items()})


@dataclasses.dataclass(frozen=True)
class Hair:
    """Hair: ``style`` (:data:`HAIR_STYLES`), ``colour`` (sRGB) and style ``params``
    (:data:`HAIR_PARAMS`; missing ones take the defaults)."""

    style: str = "short"
    colour: tuple[int, int, int] = (55, 38, 28)
    params: Mapping[str, float] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.style not in HAIR_PARAMS:
            raise InputError(f"unknown hair style {self.style!r}; valid hair styles: {', '.join(HAIR_STYLES)}")
        what = f"hair {self.style!r}"
        object.__setattr__(self, "colour", _check_rgb(f"{what}: colour", self.colour))
        object.__setattr__(self, "params", _check_params(what, self.params, HAIR_PARAMS[self.style]))

    def to_dict(self) -> dict[str, Any]:
        return {"style": self.style, "colour": list(self.colour), "params": dict(self.params)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Hair":
        if not isinstance(d, Mapping):
            raise InputError(f"hair: expected a mapping, got {d!r}")
        unknown = sorted(set(d) - {"style", "colour", "params"})
        if unknown:
            raise InputError(f"hair: unknown field(s) {unknown}")
        return cls(**{k: (tuple(v) if k == "colour" else v) for k, v in d.items()})


# --------------------------------------------------------------------------------------
# The body as a surface with rest-space coordinates
# --------------------------------------------------------------------------------------


def _polyline_param(points: np.ndarray, nodes: Sequence[np.ndarray]) -> np.ndarray:
    """Position of each point along the polyline ``nodes`` (segment i spans [i, i+1]),
    extrapolated linearly before the first and after the last node."""
    best_d = np.full(len(points), np.inf)
    param = np.zeros(len(points))
    last = len(nodes) - 2
    for i in range(len(nodes) - 1):
        a, b = nodes[i], nodes[i + 1]
        ab = b - a
        t_raw = (points - a) @ ab / float(ab @ ab)
        t = np.clip(t_raw, 0.0, 1.0)
        d = np.linalg.norm(points - (a + t[:, None] * ab), axis=1)
        better = d < best_d
        tt = t.copy()
        if i == 0:
            tt = np.where(t_raw < 0, t_raw, tt)
        if i == last:
            tt = np.where(t_raw > 1, t_raw, tt)
        param = np.where(better, i + tt, param)
        best_d = np.minimum(best_d, d)
    return param


def _group(names: Sequence[str], prefixes: Sequence[str], side: str | None = None) -> np.ndarray:
    out = []
    for n in names:
        base, _, s = n.partition(".")
        out.append(base.startswith(tuple(prefixes)) and (side is None or s == side))
    return np.array(out)


class BodySurface:
    """A posed body prepared for garments: closest-point queries (:class:`MeshQuery`), signed
    distances (pseudonormals), rest-space coordinates (``R``), the body coordinates of
    the module docstring (``s_arm``, ``s_leg``, ``u``), part weights per vertex and the
    coverage rules of the garments."""

    def __init__(self, posed: PosedBody) -> None:
        self.posed = posed
        self.V = np.ascontiguousarray(posed.vertices, dtype=np.float32)
        self.V64 = self.V.astype(np.float64)
        self.F = np.ascontiguousarray(posed.faces, dtype=np.int64)
        self.R = np.asarray(posed.rest_vertices, dtype=np.float64)
        W = np.asarray(posed.skinning_weights, dtype=np.float64)
        names = posed.joint_names
        self.names = names
        self.joints = np.asarray(posed.joints, dtype=np.float64)
        T = np.asarray(posed.bone_transforms, dtype=np.float64)
        self.T = T
        hom = np.concatenate([self.joints, np.ones((len(names), 1))], 1)
        self.rest_joints = np.einsum("jab,jb->ja", np.linalg.inv(T), hom)[:, :3]
        arm = ("upperarm", "lowerarm", "wrist", "finger", "metacarpal")
        leg = ("upperleg", "lowerleg", "foot", "toe")
        self.w_arm = {s: W[:, _group(names, arm, s)].sum(1) for s in "LR"}
        self.w_leg = {s: W[:, _group(names, leg, s)].sum(1) for s in "LR"}
        self.w_head = W[:, _group(names, ("head", "eye"))].sum(1)
        self.w_neck = W[:, _group(names, ("neck",))].sum(1)
        self.w_eye = W[:, _group(names, ("eye",))].sum(1)
        self.w_arms = self.w_arm["L"] + self.w_arm["R"]
        self.w_legs = self.w_leg["L"] + self.w_leg["R"]
        rj = self.rest_joints
        J = lambda n: rj[names.index(n)]  # noqa: E731
        self.s_arm = {
            s: _polyline_param(self.R, [J(f"upperarm01.{s}"), J(f"lowerarm01.{s}"), J(f"wrist.{s}")]) for s in "LR"
        }
        self.s_leg = {
            s: _polyline_param(self.R, [J(f"upperleg01.{s}"), J(f"lowerleg01.{s}"), J(f"foot.{s}")]) for s in "LR"
        }
        self.hip_y = 0.5 * (J("upperleg01.L")[1] + J("upperleg01.R")[1])
        self.neck_rest = J("neck01")
        self.torso_len = float(self.neck_rest[1] - self.hip_y)
        self.u = (self.R[:, 1] - self.hip_y) / self.torso_len
        self.upperarm_len = float(np.linalg.norm(J("lowerarm01.L") - J("upperarm01.L")))
        self.thigh_len = float(np.linalg.norm(J("lowerleg01.L") - J("upperleg01.L")))
        self.shin_len = float(np.linalg.norm(J("foot.L") - J("lowerleg01.L")))
        head = self.w_head > 0.5
        self.head_lo = self.R[head].min(0)
        self.head_hi = self.R[head].max(0)
        self.height = float(self.V[:, 1].max() - self.V[:, 1].min())
        # Garment fields query the main body surface only (the eyeballs and the tongue
        # are separate closed components that would flip the pseudonormal sign nearby);
        # colours query every component (eyes get their own colours).
        self.F_all = self.F
        every = MeshQuery(self.V64, self.F_all, name="posed body")
        labels = every.components(by="vertex")
        self.F = np.ascontiguousarray(self.F_all[labels == np.bincount(labels).argmax()])
        self._queries = {"all": every, "main": MeshQuery(self.V64, self.F, name="posed body (main surface)")}

    # -- posed-space landmarks ---------------------------------------------------------
    def joint(self, name: str) -> np.ndarray:
        return self.joints[self.names.index(name)]

    def posed_torso_y(self, u: float) -> float:
        """World height of the torso coordinate ``u`` (hip joints + u * torso length)."""
        hip = 0.5 * (self.joint("upperleg01.L")[1] + self.joint("upperleg01.R")[1])
        return float(hip + u * self.torso_len)

    def posed_leg_y(self, s: float) -> float:
        """World height of the leg coordinate ``s`` for a body standing straight."""
        hip = 0.5 * (self.joint("upperleg01.L")[1] + self.joint("upperleg01.R")[1])
        if s <= 1.0:
            return float(hip - s * self.thigh_len)
        return float(hip - self.thigh_len - (s - 1.0) * self.shin_len)

    # -- queries -------------------------------------------------------------------------
    def closest(self, points: np.ndarray, *, everything: bool = False) -> dict[str, np.ndarray]:
        """Closest points on the main body surface (``everything``: on every component,
        eyeballs included): ``dist`` (unsigned), ``prim`` (triangle ids), ``bary`` (N, 3)
        barycentric weights, ``point`` (N, 3), ``corners`` (N, 3) vertex ids."""
        query = self._queries["all" if everything else "main"]
        c = query.closest_points(points)
        return {
            "dist": c.distance, "prim": c.triangle, "bary": c.barycentric, "point": c.points,
            "corners": query.faces[c.triangle],
        }  # fmt: skip

    def _pseudonormals(self) -> None:
        """Angle-weighted pseudonormals of faces, edges and vertices (Baerentzen and
        Aanaes 2005): the sign of ``(p - closest) . n`` for the normal of the closest
        feature is the inside/outside sign of ``p`` for a closed mesh."""
        V, F = self.V64, self.F
        tri = V[F]
        fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-30)
        vn = np.zeros_like(V)
        for i in range(3):
            e1 = tri[:, (i + 1) % 3] - tri[:, i]
            e2 = tri[:, (i + 2) % 3] - tri[:, i]
            cosang = (e1 * e2).sum(1) / np.maximum(np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1), 1e-30)
            np.add.at(vn, F[:, i], fn * np.arccos(np.clip(cosang, -1.0, 1.0))[:, None])
        n = len(V)
        # edge i of a face is opposite corner i: (F[:, i+1], F[:, i+2])
        keys = []
        for i in range(3):
            a, b = F[:, (i + 1) % 3], F[:, (i + 2) % 3]
            keys.append(np.minimum(a, b) * n + np.maximum(a, b))
        allk = np.concatenate(keys)
        uk, inv = np.unique(allk, return_inverse=True)
        en = np.zeros((len(uk), 3))
        np.add.at(en, inv, np.tile(fn, (3, 1)))
        self._fn, self._vn, self._en = fn, vn, en
        self._edge_of = inv.reshape(3, -1).T  # (F, 3): edge id opposite each corner

    def signed_distance(self, points: np.ndarray, closest: dict[str, np.ndarray]) -> np.ndarray:
        """Signed distance (negative inside) to the main body surface from the
        pseudonormals at the closest points of :meth:`closest` (``everything=False``)."""
        if not hasattr(self, "_fn"):
            self._pseudonormals()
        prim, bary = closest["prim"], closest["bary"]
        normal = self._fn[prim].copy()
        zero = bary < 1e-6
        nz = zero.sum(1)
        on_edge = nz == 1
        if on_edge.any():
            corner = np.argmax(zero[on_edge], axis=1)
            normal[on_edge] = self._en[self._edge_of[prim[on_edge], corner]]
        on_vertex = nz >= 2
        if on_vertex.any():
            corner = np.argmax(~zero[on_vertex], axis=1)
            normal[on_vertex] = self._vn[closest["corners"][on_vertex, corner]]
        side = ((np.asarray(points, np.float64) - closest["point"]) * normal).sum(1)
        return np.where(side < 0, -closest["dist"], closest["dist"])

    def interp(self, values: np.ndarray, closest: dict[str, np.ndarray]) -> np.ndarray:
        """Per-vertex ``values`` (V,) or (V, k) interpolated at the closest points."""
        vals = values[closest["corners"]]  # (N, 3) or (N, 3, k)
        if vals.ndim == 2:
            return (vals * closest["bary"]).sum(1)
        return (vals * closest["bary"][:, :, None]).sum(1)

    # -- coverages -------------------------------------------------------------------------
    def coverage_top(self, sleeve: float, hem: float, neckline: float) -> np.ndarray:
        """Torso above ``hem`` (torso scale), below the neckline, arms up to ``sleeve``."""
        R = self.R
        nk = self.neck_rest
        front = np.clip((R[:, 2] - nk[2]) / 0.06, 0.0, 1.0)
        neck_y = nk[1] - 0.015 - neckline * front**2
        c_torso = np.minimum((self.u - hem) * self.torso_len, neck_y - R[:, 1])
        c_torso = np.minimum(c_torso, (0.5 - self.w_head - self.w_neck) * 0.1)
        c = (1.0 - self.w_arms) * c_torso
        for s in "LR":
            c = c + self.w_arm[s] * (sleeve - self.s_arm[s]) * self.upperarm_len
        return c

    def coverage_bottom(self, length: float, waist: float) -> np.ndarray:
        """Pelvis below ``waist`` (torso scale) and legs down to ``length`` (leg scale)."""
        c_torso = (waist - self.u) * self.torso_len
        rest = np.clip(1.0 - self.w_legs - self.w_arms, 0.0, None)
        c = rest * c_torso + self.w_arms * -0.05
        for s in "LR":
            c = c + self.w_leg[s] * np.minimum((length - self.s_leg[s]) * self.thigh_len, c_torso + 0.3)
        return c

    def coverage_shoes(self, height: float) -> np.ndarray:
        c = (1.0 - self.w_legs) * -0.05
        for s in "LR":
            c = c + self.w_leg[s] * (self.s_leg[s] - height) * self.shin_len
        return c

    def coverage_hair(self, style: str) -> np.ndarray:
        """Scalp above a hairline: high on the forehead, above (short) or over (long)
        the ears, down to the nape at the back. In rest head coordinates."""
        R = self.R
        lo, hi = self.head_lo, self.head_hi
        centre = 0.5 * (lo + hi)
        eye_y = self.rest_joints[self.names.index("eye.L")][1]
        top = hi[1]
        nape = self.rest_joints[self.names.index("neck03")][1]
        y_front = eye_y + 0.5 * (top - eye_y)
        if style == "long":
            y_side, y_back = eye_y - 0.03, nape - 0.02
        else:
            y_side, y_back = eye_y + 0.03, nape + 0.015
        phi = np.arctan2(R[:, 0] - centre[0], R[:, 2] - centre[2])  # 0 front, +-pi back
        a = 0.5 * (0.5 * (y_front + y_back) + y_side)
        b = 0.5 * (y_front - y_back)
        cc = 0.5 * (0.5 * (y_front + y_back) - y_side)
        hairline = a + b * np.cos(phi) + cc * np.cos(2 * phi)
        c_head = R[:, 1] - hairline
        c = self.w_head * c_head + (1.0 - self.w_head) * np.where(self.w_neck > 0.3, c_head, -0.05)
        c = np.where(self.w_eye > 0.1, -0.05, c)
        return c


# --------------------------------------------------------------------------------------
# Noise and patterns
# --------------------------------------------------------------------------------------


class _Waves:
    """A sum of random plane waves in [-1, 1] (fold and strand relief)."""

    def __init__(self, rng: np.random.Generator, wavelength: float, n: int = 8, vertical: float = 0.0) -> None:
        d = rng.normal(size=(n, 3))
        d[:, 1] *= 1.0 + vertical  # vertical > 0: mostly horizontal ridges
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        lam = wavelength * rng.uniform(0.6, 1.5, size=n)
        self.k = d * (2 * math.pi / lam)[:, None]
        self.phase = rng.uniform(0, 2 * math.pi, size=n)
        amp = rng.uniform(0.5, 1.0, size=n)
        self.amp = amp / amp.sum()

    def __call__(self, q: np.ndarray) -> np.ndarray:
        return (np.sin(q @ self.k.T + self.phase) * self.amp).sum(1)


def _pattern_mask(pattern: str, coords: np.ndarray, scale: float, offset: np.ndarray) -> np.ndarray:
    q = coords / scale + offset
    if pattern == "solid":
        return np.zeros(len(q), bool)
    if pattern == "stripes":
        return np.mod(q[:, 1], 1.0) < 0.4
    if pattern == "checks":
        return (np.floor(q).astype(np.int64).sum(1) % 2) == 1
    if pattern == "dots":
        return np.linalg.norm(q - np.round(q), axis=1) < 0.28
    raise InputError(f"unknown pattern {pattern!r}; valid patterns: {', '.join(PATTERNS)}")  # pragma: no cover


def _pattern_colours(garment: Garment, coords: np.ndarray, offset: np.ndarray, shade: np.ndarray) -> np.ndarray:
    base = np.asarray(garment.colour, np.float64)
    alt = np.asarray(garment.pattern_colour, np.float64)
    mask = _pattern_mask(garment.pattern, coords, garment.pattern_scale, offset)
    rgb = np.where(mask[:, None], alt, base)
    return rgb * shade[:, None]


def body_colours(
    body: BodySurface, closest: dict[str, np.ndarray], skin: Sequence[int], eye_colour: Sequence[int], rng_seed: int
) -> np.ndarray:
    """Skin tone (with a faint low-frequency variation) and eyes (sclera, iris, pupil)
    at points whose closest body points are ``closest``; (N, 3) float RGB in [0, 255]."""
    rest = body.interp(body.R, closest)
    waves = _Waves(np.random.default_rng([rng_seed, 7001]), 0.25, n=6)
    rgb = np.asarray(skin, np.float64)[None] * (1.0 + 0.04 * waves(rest))[:, None]
    eye = body.interp(body.w_eye, closest) > 0.5
    if eye.any():
        out = rgb.copy()
        for s in "LR":
            vids = np.nonzero(body.w_eye > 0.5)[0]
            side = vids[np.sign(body.R[vids, 0]) == (1 if s == "L" else -1)]
            if len(side) == 0:
                continue
            centre = body.R[side].mean(0)
            sel = eye & (np.sign(rest[:, 0]) == (1 if s == "L" else -1))
            d = rest[sel] - centre
            cosang = d[:, 2] / np.maximum(np.linalg.norm(d, axis=1), 1e-9)
            col = np.where(
                (cosang > math.cos(math.radians(12)))[:, None],
                np.asarray(_PUPIL, float),
                np.where((cosang > math.cos(math.radians(30)))[:, None], np.asarray(eye_colour, float), _SCLERA),
            )
            out[sel] = col
        rgb = out
    return rgb


# --------------------------------------------------------------------------------------
# Fields
# --------------------------------------------------------------------------------------


class _NumpyField(Field):
    """A signed-distance-like field computed in numpy (float64 inside)."""

    def __init__(self, bounds: Bounds) -> None:
        super().__init__(bounds, FieldKind.SIGNED_DISTANCE)

    def values(self, p: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        p = points.detach().cpu().numpy().astype(np.float64)
        return torch.from_numpy(self.values(p).astype(np.float32)).to(points.device)


class _TightField(_NumpyField):
    """Shell around the covered skin: ``max(d - off, -(d + inner), -c)``."""

    def __init__(
        self,
        body: BodySurface,
        coverage: np.ndarray,
        thickness: float,
        fold_amplitude: float,
        waves: _Waves,
        inner: float,
        under: Sequence[tuple[np.ndarray, float]] = (),
        bounds: Bounds | None = None,
    ) -> None:
        self.body = body
        self.coverage = coverage
        self.thickness = thickness
        self.fold_amplitude = fold_amplitude
        self.waves = waves
        self.inner = inner
        self.under = list(under)
        covered = coverage > 0
        if not covered.any():
            raise InputError("garment covers no skin (check its length/sleeve/hem parameters)")
        reach = thickness + fold_amplitude + max([m for _, m in self.under] + [0.0])
        lo = body.V[covered].min(0) - reach - 0.02
        hi = body.V[covered].max(0) + reach + 0.02
        super().__init__(bounds or Bounds(tuple(lo), tuple(hi)))

    def max_offset(self) -> float:
        """The largest distance of the cloth from the skin."""
        return self.thickness + self.fold_amplitude + max([m for _, m in self.under] + [0.0])

    def values(self, p: np.ndarray) -> np.ndarray:
        b = self.body
        cl = b.closest(p)
        d = b.signed_distance(p, cl)
        c = b.interp(self.coverage, cl)
        off = np.full(len(p), self.thickness)
        if self.fold_amplitude > 0:
            rest = b.interp(b.R, cl)
            off += self.fold_amplitude * 0.5 * (1.0 + self.waves(rest))
        if self.under:
            lift = np.zeros(len(p))
            for cov_u, top in self.under:
                cu = b.interp(cov_u, cl)
                lift = np.maximum(lift, top * np.clip((cu + 0.02) / 0.02, 0.0, 1.0))
            off += lift
        return np.maximum(np.maximum(d - off, -(d + self.inner)), -c)


def _hull_radial(points_2d: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Radial function (distance from the origin to the boundary along each azimuth
    ``theta``, measured from the first axis toward the second) of the convex hull of
    ``points_2d`` (which must contain the origin), and the hull's vertices."""
    from scipy.spatial import ConvexHull

    hull = ConvexHull(points_2d)
    n = hull.equations[:, :2]
    h = -hull.equations[:, 2]  # n . x <= h inside; h > 0: origin inside
    u = np.stack([np.cos(theta), np.sin(theta)], 1)
    nu = u @ n.T  # (M, E)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(nu > 1e-12, np.maximum(h, 1e-4)[None] / nu, np.inf)
    return r.min(1), points_2d[hull.vertices]


def _circular_smooth(a: np.ndarray, width: int) -> np.ndarray:
    """Moving average of width ``width`` along axis 1, wrapping around."""
    if width <= 1:
        return a
    pad = width // 2
    ext = np.concatenate([a[:, -pad:], a, a[:, :pad]], axis=1)
    c = np.cumsum(np.pad(ext, ((0, 0), (1, 0))), axis=1)
    return (c[:, width:] - c[:, :-width])[:, : a.shape[1]] / width


def _smooth_above(a: np.ndarray, width: int = 5) -> np.ndarray:
    """Smooth along axis 0 without dropping below ``a``: a running max over the window,
    then its running mean (each row's mean covers a max that includes the row)."""
    pad = width // 2
    ext = np.pad(a, ((pad, pad), (0, 0)), mode="edge")
    mx = np.max(np.stack([ext[i : i + len(a)] for i in range(width)]), axis=0)
    ext = np.pad(mx, ((pad, pad), (0, 0)), mode="edge")
    return np.mean(np.stack([ext[i : i + len(a)] for i in range(width)]), axis=0)


class AxisShell:
    """A loose shell around an axis: a radius table over (depth below the top ``h``,
    azimuth ``theta``) built from the convex hull of the body below the top (cumulative,
    so it never follows the body between the legs), plus ease, flare and flutes.

    ``origin``: the top of the axis; ``axis``: unit direction from the top toward the
    hem; ``e1``: unit "front" direction perpendicular to it (theta = 0; theta = pi/2 is
    ``axis x e1`` ... see :meth:`polar`). ``length``: hem depth (m). ``verts``: body
    points whose hull the shell contains; ``dent``: points (hands) the shell must avoid
    (dented inward, never into the hull); ``top_extension``/``taper``: the table is
    extended above the top by ``top_extension`` m with the radius shrinking by
    ``taper`` m per m above ``taper_start`` (cones dive into the thigh). ``band``: solid
    (not hollow) down to this depth; ``shell``: cloth thickness."""

    N_THETA = 96
    STEP = 0.01

    def __init__(
        self,
        *,
        origin: np.ndarray,
        axis: np.ndarray,
        e1: np.ndarray,
        length: float,
        verts: np.ndarray,
        ease: float,
        flare: float,
        flutes: float,
        flute_amplitude: float,
        shell: float,
        band: float,
        rng: np.random.Generator,
        dent: np.ndarray | None = None,
        under: Sequence["AxisShell"] = (),
        top_extension: float = 0.0,
        taper: float = 0.0,
        taper_start: float = 0.0,
        clearance: float = 0.004,
        what: str = "loose garment",
    ) -> None:
        if length < 0.02:
            raise InputError(f"{what}: its hem must lie at least 2 cm below its top, got {length:.3f} m")
        self.origin = np.asarray(origin, np.float64)
        self.axis = np.asarray(axis, np.float64) / np.linalg.norm(axis)
        e1 = np.asarray(e1, np.float64) - (np.asarray(e1, np.float64) @ self.axis) * self.axis
        self.e1 = e1 / np.linalg.norm(e1)
        self.e2 = np.cross(self.axis, self.e1)
        self.length, self.shell, self.band = float(length), float(shell), float(band)
        self.h_start = -float(top_extension)
        n_h = max(4, int(math.ceil((self.length - self.h_start) / self.STEP)) + 1)
        self.hs = np.linspace(self.h_start, self.length, n_h)
        self.theta = np.linspace(-math.pi, math.pi, self.N_THETA, endpoint=False)
        h, r, th = self.polar(verts)
        xy = np.stack([r * np.cos(th), r * np.sin(th)], 1)
        R_hull = np.zeros((n_h, self.N_THETA))
        acc = np.empty((0, 2))
        first = np.nonzero(self.hs >= 0)[0][0]
        order = np.argsort(h)
        h_sorted, xy_sorted = h[order], xy[order]
        lo_i = 0
        for k in range(first, n_h):
            hi_i = np.searchsorted(h_sorted, self.hs[k], side="right")
            new = xy_sorted[lo_i:hi_i] if k > first else xy_sorted[(h_sorted >= -self.STEP) & (h_sorted <= self.hs[k])]
            lo_i = hi_i
            acc = np.concatenate([acc, new])
            if len(acc) < 3:
                near = xy[np.abs(h - self.hs[k]) < 3 * self.STEP]
                acc = np.concatenate([acc, near])
            if len(acc) < 3:
                raise InputError(f"{what}: no body found around its axis at depth {self.hs[k]:.2f} m")
            R_hull[k], acc = _hull_radial(acc, self.theta)
        R_hull[:first] = R_hull[first]
        R_hull = _smooth_above(R_hull, 5)
        s = np.clip(self.hs / self.length, 0.0, 1.0)[:, None]
        phase = rng.uniform(0, 2 * math.pi)
        wobble = rng.uniform(0, 2 * math.pi)
        th = self.theta[None]
        fl = flute_amplitude * s * np.sin(flutes * th + phase + 1.5 * s * np.sin(th + wobble))
        R = _circular_smooth(R_hull + ease + flare * s**1.5, 5) + fl
        floor = R_hull + self.shell + clearance  # never into the body's hull
        if dent is not None and len(dent):
            dh, dr, dth = self.polar(dent)
            ok = (dh >= self.h_start) & (dh <= self.length + 0.02)
            ki = np.clip(np.round((dh[ok] - self.h_start) / (self.hs[1] - self.hs[0])).astype(int), 0, n_h - 1)
            mi = np.round((dth[ok] + math.pi) / (2 * math.pi) * self.N_THETA).astype(int) % self.N_THETA
            r_min = np.full_like(R, np.inf)
            np.minimum.at(r_min, (ki, mi), dr[ok])
            for _ in range(3):  # grow the dent over neighbouring cells
                r_min = np.minimum.reduce(
                    [r_min, np.roll(r_min, 1, 1), np.roll(r_min, -1, 1),
                     np.vstack([r_min[1:], r_min[-1:]]), np.vstack([r_min[:1], r_min[:-1]])]
                )  # fmt: skip
            R = np.minimum(R, r_min - clearance - 0.002)
        for u in under:  # a shell over another one (same axis and frame) stays outside it
            pts = self._table_points()
            uh, _, uth = u.polar(pts)
            inside = (uh >= u.h_start) & (uh <= u.length)
            ur = np.where(inside, u.radius(uh, uth) + u.shell + clearance, 0.0).reshape(R.shape)
            R = np.maximum(R, ur)
        R = np.maximum(R, floor)
        if taper > 0:
            R = R - np.clip(taper_start - self.hs, 0.0, None)[:, None] * taper
        self.R = R
        self.mean_radius = float(R_hull[first].mean())

    def _table_points(self) -> np.ndarray:
        """World points on the axis at each table depth, one unit out at each azimuth."""
        hh, tt = np.meshgrid(self.hs, self.theta, indexing="ij")
        hh, tt = hh.ravel(), tt.ravel()
        return self.origin + hh[:, None] * self.axis + np.cos(tt)[:, None] * self.e1 + np.sin(tt)[:, None] * self.e2

    def polar(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Depth below the top (m), distance from the axis (m) and azimuth of points."""
        d = np.asarray(p, np.float64) - self.origin
        h = d @ self.axis
        x = d @ self.e1
        y = d @ self.e2
        return h, np.hypot(x, y), np.arctan2(y, x)

    def radius(self, h: np.ndarray, theta: np.ndarray) -> np.ndarray:
        n_h = len(self.hs)
        kf = np.clip((h - self.h_start) / (self.hs[-1] - self.h_start) * (n_h - 1), 0, n_h - 1)
        k0 = np.minimum(np.floor(kf).astype(int), n_h - 2)
        wk = kf - k0
        mf = (theta + math.pi) / (2 * math.pi) * self.N_THETA
        m0 = np.floor(mf).astype(int)
        wm = mf - m0
        m0 %= self.N_THETA
        m1 = (m0 + 1) % self.N_THETA
        R = self.R
        return (1 - wk) * ((1 - wm) * R[k0, m0] + wm * R[k0, m1]) + wk * (
            (1 - wm) * R[k0 + 1, m0] + wm * R[k0 + 1, m1]
        )

    def pattern_coords(self, p: np.ndarray) -> np.ndarray:
        """(arc length from the back seam, depth below the top, 0), metres."""
        h, _, th = self.polar(p)
        return np.stack([(th + math.pi) * self.mean_radius, -h, np.zeros(len(h))], 1)

    def bounds(self) -> Bounds:
        rmax = float(self.R.max()) + 0.02
        ends = np.stack([self.origin + self.axis * self.h_start, self.origin + self.axis * self.length])
        ext = np.abs(np.stack([self.e1, self.e2])).sum(0) * rmax
        return Bounds(tuple(ends.min(0) - ext - 0.01), tuple(ends.max(0) + ext + 0.01))


class _AxisShellField(_NumpyField):
    """The solid of an :class:`AxisShell`: inside the radius between its top and its
    hem, hollow (``shell`` thick) below ``band``."""

    def __init__(self, shape: AxisShell) -> None:
        self.shape = shape
        super().__init__(shape.bounds())

    def values(self, p: np.ndarray) -> np.ndarray:
        s = self.shape
        h, r, th = s.polar(p)
        R = s.radius(h, th)
        f = np.maximum.reduce([r - R, s.h_start - h, h - s.length])
        hollow = np.maximum(r - (R - s.shell), s.band - h)
        return np.maximum(f, -hollow)


class _HeadVolumeField(_NumpyField):
    """Long hair (a round cone behind the head) or a bun, in the head bone's frame."""

    def __init__(self, body: BodySurface, style: str, params: Mapping[str, float]) -> None:
        self.style = style
        hidx = body.names.index("head")
        self.T = body.T[hidx]
        self.Tinv = np.linalg.inv(self.T)
        lo, hi = body.head_lo, body.head_hi
        centre = 0.5 * (lo + hi)
        half_w = 0.5 * (hi[0] - lo[0])
        th = params["thickness"]
        if style == "long":
            self.c1 = centre + np.array([0.0, 0.015, -0.01])
            self.r1 = half_w + th + params["volume"]
            self.c2 = centre + np.array([0.0, -params["length"], -0.045])
            self.r2 = 0.8 * self.r1
            self.cut_z = centre[2] - 0.01
        else:  # bun
            r = params["bun_radius"]
            back = lo[2]
            self.c1 = np.array([centre[0], hi[1] - 0.04, back + 0.01])
            self.r1 = r
            self.c2 = self.c1 + np.array([0.0, 0.0, -0.25 * r])
            self.r2 = r
            self.cut_z = np.inf
        # bounds: the shape's box in rest space mapped to the world (8 corners)
        rr = max(self.r1, self.r2)
        blo = np.minimum(self.c1, self.c2) - rr
        bhi = np.maximum(self.c1, self.c2) + rr
        corners = np.array([[x, y, z] for x in (blo[0], bhi[0]) for y in (blo[1], bhi[1]) for z in (blo[2], bhi[2])])
        world = corners @ self.T[:3, :3].T + self.T[:3, 3]
        super().__init__(Bounds(tuple(world.min(0) - 0.02), tuple(world.max(0) + 0.02)))

    def values(self, p: np.ndarray) -> np.ndarray:
        q = p @ self.Tinv[:3, :3].T + self.Tinv[:3, 3]
        d = _round_cone(q, self.c1, self.c2, self.r1, self.r2)
        if np.isfinite(self.cut_z):
            d = np.maximum(d, q[:, 2] - self.cut_z)
        return d


def _round_cone(p: np.ndarray, a: np.ndarray, b: np.ndarray, r1: float, r2: float) -> np.ndarray:
    """Signed distance to a round cone (spheres of radii r1 at a and r2 at b, hulled)
    (Inigo Quilez's exact formula)."""
    ba = b - a
    l2 = float(ba @ ba)
    rr = r1 - r2
    a2 = l2 - rr * rr
    il2 = 1.0 / l2
    pa = p - a
    y = pa @ ba
    z = y - l2
    xv = pa * l2 - y[:, None] * ba
    x2 = (xv * xv).sum(1)
    y2 = y * y * l2
    z2 = z * z * l2
    k = math.copysign(1.0, rr) * rr * rr * x2
    out = np.empty(len(p))
    m1 = np.sign(z) * a2 * z2 > k
    m2 = (~m1) & (np.sign(y) * a2 * y2 < k)
    m3 = ~(m1 | m2)
    out[m1] = np.sqrt(x2[m1] + z2[m1]) * il2 - r2
    out[m2] = np.sqrt(x2[m2] + y2[m2]) * il2 - r1
    out[m3] = (np.sqrt(x2[m3] * a2 * il2) + y[m3] * rr) * il2 - r1
    return out


# --------------------------------------------------------------------------------------
# Pieces
# --------------------------------------------------------------------------------------


@dataclasses.dataclass
class Piece:
    """One closed solid to extract and union: ``field`` (signed distance-like, own
    bounds), ``layer`` (stacking order), ``owner`` (the garment/hair it belongs to, for
    colours) and ``coords`` (pattern coordinates of world points; None: the rest
    position of the closest body point)."""

    name: str
    field: Field
    layer: int
    owner: Any
    coords: Any = None
    offset: float = 0.0  # largest offset from the skin (tight pieces)
    coverage: np.ndarray | None = None


def _seed_rng(seed: int, index: int, salt: int) -> np.random.Generator:
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, index, salt])


def _skirt_shell(
    body: BodySurface, top_y: float, hem_y: float, p: Mapping[str, float], ease: float, shell: float,
    rng: np.random.Generator, under: Sequence[AxisShell], what: str, clearance: float,
) -> AxisShell:
    """A skirt-like :class:`AxisShell` around the vertical through the pelvis."""
    root = body.joint("root").astype(np.float64)
    V = body.V.astype(np.float64)
    keep = (body.w_arms < 0.5) & (body.w_head < 0.5) & (V[:, 1] <= top_y + 0.01) & (V[:, 1] >= hem_y - 0.02)
    arms = (body.w_arms > 0.5) & (V[:, 1] <= top_y) & (V[:, 1] >= hem_y - 0.03)
    return AxisShell(
        origin=np.array([root[0], top_y, root[2]]), axis=np.array([0.0, -1.0, 0.0]), e1=np.array([0.0, 0.0, 1.0]),
        length=top_y - hem_y, verts=V[keep], ease=ease, flare=p["flare"], flutes=p["flutes"],
        flute_amplitude=p["flute_amplitude"], shell=shell, band=p["band"], rng=rng, dent=V[arms],
        under=under, what=what, clearance=clearance,
    )  # fmt: skip


def _leg_cone(
    body: BodySurface, side: str, p: Mapping[str, float], ease: float, shell: float, rng: np.random.Generator,
    clearance: float,
) -> AxisShell:
    """A flared :class:`AxisShell` around the posed knee-ankle axis, tapering into the
    thigh above the knee."""
    knee = body.joint(f"lowerleg01.{side}").astype(np.float64)
    ankle = body.joint(f"foot.{side}").astype(np.float64)
    axis = ankle - knee
    L = float(np.linalg.norm(axis))
    sel = (body.w_leg[side] > 0.5) & (body.s_leg[side] > 0.9) & (body.s_leg[side] < 2.0)
    return AxisShell(
        origin=knee, axis=axis, e1=np.array([0.0, 0.0, 1.0]), length=(p["length"] - 1.0) * L,
        verts=body.V[sel].astype(np.float64), ease=ease, flare=p["flare"], flutes=p["flutes"],
        flute_amplitude=p["flute_amplitude"], shell=shell, band=0.2 * L, rng=rng,
        top_extension=0.12 * L, taper=0.9, taper_start=0.08 * L, what=f"wide-trousers ({side} leg)",
        clearance=clearance,
    )  # fmt: skip


def build_pieces(
    body: BodySurface,
    garments: Sequence[Garment],
    hair: Hair | None,
    *,
    seed: int,
    min_thickness: float,
    inner: float,
) -> list[Piece]:
    """The pieces of ``garments`` and ``hair`` on ``body``, lowest layer first.

    ``min_thickness`` (m): loose shells are at least this thick (two voxels), and keep
    half of it (at least 4 mm) clear of the body; ``inner`` (m): how deep tight shells
    reach into the body."""
    clearance = max(0.004, 0.5 * min_thickness)
    order = sorted(range(len(garments)), key=lambda i: (garments[i].layer, i))
    pieces: list[Piece] = []
    tight_under: list[tuple[np.ndarray, float]] = []  # (coverage, max offset) of tight pieces so far
    shells_under: list[AxisShell] = []

    def tight(name, g, idx, coverage, p, vertical=2.0):
        waves = _Waves(_seed_rng(seed, idx, 11), p["fold_wavelength"], vertical=vertical)
        field = _TightField(body, coverage, p["thickness"], p["fold_amplitude"], waves, inner, under=list(tight_under))
        piece = Piece(name, field, g.layer, g, None, field.max_offset(), coverage)
        pieces.append(piece)
        return piece

    def loose_ease(ease: float, shell: float, extra: Sequence[Piece] = ()) -> float:
        under = max([m for _, m in tight_under] + [q.offset for q in extra] + [0.0])
        return max(ease, under + shell + clearance)

    for idx in order:
        g = garments[idx]
        p = g.params
        t = g.type
        name = f"{t}#{idx}"
        rng = _seed_rng(seed, idx, 23)
        new_tight: list[Piece] = []
        if t in ("t-shirt", "long-sleeve"):
            cov = body.coverage_top(p["sleeve"], p["hem"], p["neckline"])
            new_tight.append(tight(name, g, idx, cov, p))
        elif t in ("leggings", "shorts"):
            cov = body.coverage_bottom(p["length"], p["waist"])
            new_tight.append(tight(name, g, idx, cov, p))
        elif t == "shoes":
            cov = body.coverage_shoes(p["height"])
            new_tight.append(tight(name, g, idx, cov, p, vertical=0.0))
        elif t == "wide-trousers":
            cov = body.coverage_bottom(1.15, p["waist"])
            new_tight.append(tight(name, g, idx, cov, p))
            shell = max(p["shell"], min_thickness)
            for side in "LR":
                shape = _leg_cone(body, side, p, loose_ease(p["ease"], shell), shell, rng, clearance)
                pieces.append(Piece(f"{name}:leg.{side}", _AxisShellField(shape), g.layer, g, shape.pattern_coords))
        elif t in ("skirt", "dress", "jacket"):
            if t in ("dress", "jacket"):
                cov = body.coverage_top(p["sleeve"], p["waist"] - 0.1, p["neckline"])
                new_tight.append(tight(name + ":top", g, idx, cov, p))
            hem_y = body.posed_leg_y(p["hem"] if t == "jacket" else p["length"])
            top_y = body.posed_torso_y(p["waist"])
            shell = max(p["shell"], min_thickness)
            ease = loose_ease(p["ease"], shell, new_tight)
            shape = _skirt_shell(body, top_y, hem_y, p, ease, shell, rng, list(shells_under), t, clearance)
            shells_under.append(shape)
            pieces.append(Piece(f"{name}:skirt", _AxisShellField(shape), g.layer, g, shape.pattern_coords))
        else:  # pragma: no cover - the catalogue and this function must agree
            raise InputError(f"unknown garment {t!r}; valid garments: {', '.join(GARMENT_TYPES)}")
        for piece in new_tight:
            tight_under.append((piece.coverage, piece.offset))

    if hair is not None:
        hp = hair.params
        cov = body.coverage_hair(hair.style)
        waves = _Waves(_seed_rng(seed, 999, 31), 0.012, n=10, vertical=-0.8)
        field = _TightField(body, cov, hp["thickness"], hp["strand_amplitude"], waves, inner)
        pieces.append(Piece(f"hair:{hair.style}", field, _HAIR_LAYER, hair, None, field.max_offset(), cov))
        if hair.style in ("long", "bun"):
            pieces.append(Piece(f"hair:{hair.style}:volume", _HeadVolumeField(body, hair.style, hp), _HAIR_LAYER, hair, None))
    return pieces


def piece_colours(
    piece: Piece, points: np.ndarray, rest: np.ndarray, seed: int, index: int
) -> np.ndarray:
    """(N, 3) float RGB of ``piece`` at world ``points`` (``rest``: rest positions of
    their closest body points)."""
    owner = piece.owner
    coords = rest if piece.coords is None else piece.coords(points)
    rng = _seed_rng(seed, index, 41)
    offset = rng.uniform(0, 1, size=3)
    shade_waves = _Waves(rng, 0.3, n=5)
    if isinstance(owner, Hair):
        strands = _Waves(_seed_rng(seed, 999, 43), 0.006, n=10, vertical=-0.9)
        shade = 1.0 + 0.12 * strands(rest) + 0.05 * shade_waves(rest)
        return np.asarray(owner.colour, np.float64)[None] * shade[:, None]
    shade = 1.0 + 0.03 * shade_waves(coords)
    return _pattern_colours(owner, coords, offset, shade)

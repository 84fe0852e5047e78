"""Body-guided inference: fit an anny body to the image (its mask and the normal net's
front normals, :func:`recon.bodyfit.fit_body`), then digitize with a PIFu model that
reads the body's features (:mod:`pifu.body_features`), through the same pipeline as
PIFu's (:mod:`pifu.digitize`: masks, frames, carving, fill, colours).

The fit is checked before it is trusted: when its silhouette explains the mask less
well than :data:`MIN_FIT_IOU`, or a joint lies more than :data:`MAX_LIMIT_EXCESS_DEG`
beyond its limits, the image is digitized by the unguided PIFu model instead (the
shipped one) and the record and notes say so. A body given by the caller (a benchmark's
GT body, or ``recon digitize --body``) is used as it is.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from recon.errors import InputError, ReconError
from recon.pipeline import MethodField

from ..digitize import PreparedImage, Reconstructor

__all__ = ["GuidedReconstructor", "load", "MIN_FIT_IOU", "MAX_LIMIT_EXCESS_DEG", "crop_camera"]

#: A fitted body whose silhouette has a lower IoU with the mask is not trusted (fallback).
#: Chosen on the held-out views (docs/BENCHMARKS.md, "Body-guided digitization").
MIN_FIT_IOU = 0.7
#: ... nor one with a joint this far (degrees) beyond recon.body.JOINT_LIMITS.
MAX_LIMIT_EXCESS_DEG = 15.0
#: Fits kept per reconstructor (:meth:`GuidedReconstructor.fit_body`).
FIT_CACHE_SIZE = 16


class _ImplausibleFit(ReconError):
    """Raised inside the field's body callback to switch to the fallback model."""

    def __init__(self, fit, reason: str) -> None:
        super().__init__(reason)
        self.fit, self.reason = fit, reason


def crop_camera(prepared: PreparedImage):
    """The network crop's view frame as a :class:`recon.camera.OrthographicCamera` (the
    image camera's world frame, the crop's pixels)."""
    from recon.camera import OrthographicCamera

    f = prepared.frame
    return OrthographicCamera(f.R, f.t, f.scale, f.cx, f.cy, f.size, f.size)


@dataclass
class GuidedReconstructor(Reconstructor):
    """A loaded body-guided PIFu model (``pifu.guided.load(checkpoint)``), digitizing as
    :class:`pifu.digitize.Reconstructor` does with a body fitted to each image."""

    fallback_checkpoint: Path | None = None  # the unguided model (None: the shipped PIFu)
    min_fit_iou: float = MIN_FIT_IOU
    max_limit_excess_deg: float = MAX_LIMIT_EXCESS_DEG
    fit_config: object = None  # a recon.bodyfit.FitConfig (None: its defaults)
    last_fit: object = field(default=None, repr=False)  # the last image's BodyFit (for --save-body, benches)
    _fits: dict = field(default_factory=dict, repr=False)

    @functools.cached_property
    def fallback(self) -> Reconstructor:
        from .. import load as load_pifu

        return load_pifu(self.fallback_checkpoint, self.device)

    def fit_body(self, prepared: PreparedImage, *, use_normals: bool = True):
        """The :class:`recon.bodyfit.BodyFit` of one prepared image: its crop's mask and
        (``use_normals``) the normal net's front normals, in the crop's camera. The last
        few fits are kept, keyed by the crop's pixels, mask and frame, so that digitizing
        one image with several settings (``recon calibrate``) fits its body once."""
        import hashlib
        import json

        from recon.bodyfit import FitConfig, fit_body

        key = hashlib.sha1(prepared.image.numpy().tobytes() + np.packbits(prepared.mask).tobytes()
                           + json.dumps([prepared.frame.to_dict(), use_normals, repr(self.fit_config)],
                                        default=str).encode()).hexdigest()
        if key in self._fits:
            return self._fits[key]
        normals = None
        if use_normals:
            S = self.config.image_size
            img = prepared.image[None].to(self.device)
            with torch.no_grad():
                normals = self.normals_of(prepared, img, S)[0, :3].permute(1, 2, 0).float().cpu().numpy()
            normals[~prepared.mask] = 0.0
        fit = fit_body(prepared.mask, crop_camera(prepared), normals=normals, depth_center=prepared.frame.z_center,
                       cfg=self.fit_config or FitConfig())
        while len(self._fits) >= FIT_CACHE_SIZE:
            self._fits.pop(next(iter(self._fits)))
        self._fits[key] = fit
        return fit

    def plausibility(self, fit) -> str | None:
        """Why ``fit`` is not to be trusted, or None."""
        if not fit.silhouette_iou >= self.min_fit_iou:
            return (f"the fitted body's silhouette matches the mask with IoU {fit.silhouette_iou:.2f} "
                    f"< {self.min_fit_iou:g}")
        if fit.max_limit_excess_deg > self.max_limit_excess_deg:
            return (f"a joint of the fitted body lies {fit.max_limit_excess_deg:.0f} deg beyond its limits "
                    f"(> {self.max_limit_excess_deg:g})")
        return None

    def field(self, image, mask=None, camera=None, *, body=None, save_body: str | Path | None = None,
              force: bool = False, **kwargs) -> MethodField:
        """:meth:`pifu.digitize.Reconstructor.field` with a body: ``body`` given
        (``(vertices, faces)`` in the image camera's world frame, or a callable of the
        prepared image), else fitted to the image; an implausible fit falls back to the
        unguided model (module doc). ``save_body``: write the body used, in the mesh's
        output frame (``force``: over an existing file)."""
        from recon.io import check_output_path

        if save_body is not None:
            save_body = check_output_path(Path(save_body), force=force)
        self.last_fit = None
        seen: dict = {}

        def fitted(prepared: PreparedImage):
            t0 = time.perf_counter()
            fit = self.fit_body(prepared)
            self.last_fit = fit
            seen["fit_seconds"] = time.perf_counter() - t0
            reason = self.plausibility(fit)
            if reason is not None:
                raise _ImplausibleFit(fit, reason)
            return fit.posed.vertices, fit.posed.faces

        def given(prepared: PreparedImage):
            seen["prepared"] = prepared
            v, f = body(prepared) if callable(body) else body
            seen["body"] = (np.asarray(v), np.asarray(f))
            return seen["body"]

        def fitted_and_kept(prepared: PreparedImage):
            seen["prepared"] = prepared
            seen["body"] = fitted(prepared)
            return seen["body"]

        try:
            source = super().field(image, mask, camera, body=given if body is not None else fitted_and_kept, **kwargs)
        except _ImplausibleFit as why:
            source = self.fallback.field(image, mask, camera, **kwargs)
            note = f"body-guided: {why.reason}; digitized by the unguided PIFu model instead"
            source.notes.append(note)
            source.record["body"] = {"source": "fitted", "used": False, "fallback": why.reason,
                                     "fit": _fit_summary(why.fit)}
            source.seconds = {"body_fit": seen.get("fit_seconds", 0.0), **source.seconds}
            return source
        rec = {"source": "given" if body is not None else "fitted", "used": True}
        if body is None:
            rec["fit"] = _fit_summary(self.last_fit)
        source.record["body"] = rec
        if save_body is not None:
            _write_body(seen["body"], seen["prepared"], source, save_body, force)
            source.notes.append(f"the body used is saved in {save_body}")
        return source


def _fit_summary(fit) -> dict:
    return {"silhouette_iou": float(fit.silhouette_iou), "max_limit_excess_deg": float(fit.max_limit_excess_deg),
            "start_yaw_deg": float(fit.start_yaw_deg), "seconds": float(fit.seconds)}


def _write_body(body, prepared: PreparedImage, source: MethodField, path: Path, force: bool) -> None:
    """The body (world vertices, faces) written in the mesh's output frame."""
    import trimesh

    from recon.io import write_mesh

    v, f = body
    cam = prepared.frame.world_to_camera(np.asarray(v, np.float64))
    T = source.to_world if source.to_world is not None else np.eye(4)
    out = cam @ T[:3, :3].T + T[:3, 3]
    faces = np.asarray(f, np.int64)
    if np.linalg.det(T[:3, :3]) < 0:
        faces = faces[:, ::-1]
    write_mesh(trimesh.Trimesh(out, faces, process=False), path, force=force)


def load(checkpoint: str | Path, device: str | torch.device = "cpu") -> GuidedReconstructor:
    """A :class:`GuidedReconstructor` from a ``model.safetensors`` with body features."""
    from ..checkpoint import load_model

    model, inference, info = load_model(Path(checkpoint), device)
    if not model.cfg.body_features:
        raise InputError(f"checkpoint {checkpoint}: a PIFu model without body features (config {model.cfg.name!r}); "
                         f"--method body-guided expects one of `recon train body-guided`")
    return GuidedReconstructor(model, inference, info)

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

__all__ = ["GuidedReconstructor", "load", "MIN_FIT_IOU", "MAX_LIMIT_EXCESS_DEG", "crop_camera", "body_from_file"]

#: A fitted body whose silhouette has a lower IoU with the mask is not trusted (fallback).
#: A judgement, not calibrated: on the held-out views the guided meshes are worse than
#: PIFu's at every fit IoU (docs/BENCHMARKS.md, "Body-guided digitization").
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
    #: start the fit also from the body regressor's estimate, with its pose prior
    #: (pifu.body_regressor; None: the shipped regressor)
    use_regressor: bool = True
    regressor_checkpoint: Path | None = None
    last_fit: object = field(default=None, repr=False)  # the last image's BodyFit (for --save-body, benches)
    _fits: dict = field(default_factory=dict, repr=False)

    @functools.cached_property
    def fallback(self) -> Reconstructor:
        from .. import load as load_pifu

        return load_pifu(self.fallback_checkpoint, self.device)

    def regressor(self):
        """``(regressor, pose prior)`` (:mod:`pifu.body_regressor`), or None without one."""
        if not self.use_regressor:
            return None
        from ..body_regressor import shipped_regressor

        return shipped_regressor(self.regressor_checkpoint)

    def fit_body(self, prepared: PreparedImage, *, use_normals: bool = True):
        """The :class:`recon.bodyfit.BodyFit` of one prepared image: its crop's mask and
        (``use_normals``) the normal net's front normals, in the crop's camera, started
        also from the body regressor's estimate and held by its pose prior. The last
        few fits are kept, keyed by the crop's pixels, mask and frame, so that digitizing
        one image with several settings (``recon calibrate``) fits its body once."""
        import hashlib
        import json

        from recon.bodyfit import FitConfig, fit_body

        key = hashlib.sha1(prepared.image.numpy().tobytes() + np.packbits(prepared.mask).tobytes()
                           + json.dumps([prepared.frame.to_dict(), use_normals, repr(self.fit_config),
                                         self.use_regressor, str(self.regressor_checkpoint)],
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
        camera = crop_camera(prepared)
        starts, prior = (), None
        regressor = self.regressor()
        if regressor is not None:
            from ..body_regressor import predict_body

            net, prior = regressor
            rgb = ((prepared.image.permute(1, 2, 0).float().cpu().numpy() + 1.0) / 2.0).clip(0.0, 1.0)
            starts = (predict_body(net, rgb, prepared.mask).pose(camera),)
        fit = fit_body(prepared.mask, camera, normals=normals, depth_center=prepared.frame.z_center,
                       cfg=self.fit_config or FitConfig(), starts=starts, prior=prior)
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
        (``(vertices, faces)`` in the image camera's world frame, a callable of the
        prepared image giving them, or a mesh file in the output's frame, as
        ``recon fit-body`` and ``save_body`` write it), else fitted to the image; an
        implausible fit falls back to the unguided model (module doc). ``save_body``:
        write the body used, in the mesh's output frame (``force``: over an existing file)."""
        from recon.io import check_output_path

        if save_body is not None:
            save_body = check_output_path(Path(save_body), force=force)
        output_frame = kwargs.get("output_frame", "upright")
        if isinstance(body, (str, Path)):
            body = body_from_file(body, output_frame)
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
            from recon.bodyfit import silhouette_iou

            seen["prepared"] = prepared
            v, f = body(prepared) if callable(body) else body
            seen["body"] = (np.asarray(v, np.float64), np.asarray(f, np.int64))
            seen["given_iou"] = silhouette_iou(*seen["body"], crop_camera(prepared), prepared.mask)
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
            if save_body is not None:  # the body is still worth a look: it shows what the fit saw
                fit = why.fit
                _write_body((fit.posed.vertices, fit.posed.faces), seen["prepared"], output_frame, save_body, force)
                source.notes.append(f"the fitted body (not used) is saved in {save_body}")
            source.record["body"] = {"source": "fitted", "used": False, "fallback": why.reason,
                                     "fit": _fit_summary(why.fit)}
            source.seconds = {"body_fit": seen.get("fit_seconds", 0.0), **source.seconds}
            return source
        rec = {"source": "given" if body is not None else "fitted", "used": True}
        if body is None:
            rec["fit"] = _fit_summary(self.last_fit)
        else:
            rec["silhouette_iou"] = float(seen["given_iou"])
            if not seen["given_iou"] >= self.min_fit_iou:
                source.notes.append(f"body-guided: the given body's silhouette matches the mask with IoU "
                                    f"{seen['given_iou']:.2f} (< {self.min_fit_iou:g}): is it in the output's frame?")
        source.record["body"] = rec
        if save_body is not None:
            _write_body(seen["body"], seen["prepared"], output_frame, save_body, force)
            source.notes.append(f"the body used is saved in {save_body}")
        return source


def body_from_file(path: str | Path, output_frame: str = "upright"):
    """A body callback (prepared image → world vertices, faces) from a mesh file in the
    output frame of ``recon digitize`` (``output_frame`` without a camera), as
    ``recon fit-body`` and ``--save-body`` write it. The file is read (and refused, by
    name) now."""
    from recon.io import read_mesh

    from ..digitize import output_transform

    path = Path(path)
    if not path.is_file():
        raise InputError(f"body {path}: no such file (expected a body mesh as recon fit-body writes)")
    mesh = read_mesh(path)
    v, f = np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)
    if len(v) < 4 or len(f) < 4 or not np.isfinite(v).all():
        raise InputError(f"body {path}: expected a body mesh with finite vertices and faces, got {len(v)} vertices "
                         f"and {len(f)} faces")

    def to_world(prepared: PreparedImage):
        to_out, _ = output_transform(prepared, output_frame)
        inv = np.linalg.inv(to_out)
        cam = v @ inv[:3, :3].T + inv[:3, 3]
        faces = f[:, ::-1] if np.linalg.det(to_out[:3, :3]) < 0 else f
        return prepared.frame.camera_to_world(cam), faces

    return to_world


def _fit_summary(fit) -> dict:
    return {"silhouette_iou": float(fit.silhouette_iou), "max_limit_excess_deg": float(fit.max_limit_excess_deg),
            "start_yaw_deg": float(fit.start_yaw_deg) if np.isfinite(fit.start_yaw_deg) else None, "start": fit.start,
            "seconds": float(fit.seconds)}


def _write_body(body, prepared: PreparedImage, output_frame: str, path: Path, force: bool) -> None:
    """The body (world vertices, faces) written in the mesh's output frame."""
    import trimesh

    from recon.io import write_mesh

    from ..digitize import output_transform

    v, f = body
    cam = prepared.frame.world_to_camera(np.asarray(v, np.float64))
    T, _ = output_transform(prepared, output_frame)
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

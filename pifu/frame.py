"""The view frame: how world points meet the (cropped) image the network sees.

A :class:`ViewFrame` is an orthographic camera (``recon.camera`` axes: x right, y down,
z forward; ``u = scale · x_cam + cx``) restricted to a square image of ``size`` pixels,
plus ``z_center``, the camera depth of the subject's centre plane. It maps

* world points → camera-frame metres (``R X + t``), the frame the digitizer's field
  and mesh live in before they are taken back to the world;
* camera-frame metres → normalised view coordinates: ``x, y`` in [-1, 1] across the
  image (``grid_sample``, ``align_corners=False``) and
  ``z = (z_cam - z_center) · scale / (size / 2)``, the same units, so the query cube
  [-1, 1]³ is the image's square extruded symmetrically about the centre plane.

Orthographic images carry no absolute depth, so ``z_center`` is a convention kept
identically in training and inference: the synthetic views are made by
:meth:`recon.camera.OrthographicCamera.turntable`, whose look-at point (the scan's
centre) lies ``width / scale`` in front of the camera (its default distance), and
that is what :meth:`ViewFrame.from_camera` assumes unless told otherwise.

``mirror`` flips the image left-right (the flip augmentation): normalised ``x`` is
negated, the world is reflected with it, and labels are unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from recon.camera import OrthographicCamera, PinholeCamera
from recon.errors import InputError

__all__ = ["ViewFrame"]


@dataclass(frozen=True)
class ViewFrame:
    R: np.ndarray  # (3, 3) world → camera rotation
    t: np.ndarray  # (3,)
    scale: float  # pixels per metre
    cx: float  # pixel coordinates of the camera axis in the (cropped) image
    cy: float
    size: int  # square image side in pixels
    z_center: float  # camera depth (m) of the subject's centre plane
    mirror: bool = False

    @classmethod
    def from_camera(cls, camera, z_center: float | None = None) -> "ViewFrame":
        """The frame of a full ``recon.camera`` image. Orthographic cameras are exact;
        a pinhole camera is taken as weak perspective (one scale ``fx / z_center`` for the
        whole image, so ``z_center`` is required). Non-square images are refused: crop
        first (:meth:`crop`)."""
        if isinstance(camera, OrthographicCamera):
            scale = camera.scale
            z = camera.width / camera.scale if z_center is None else float(z_center)
        elif isinstance(camera, PinholeCamera):
            if z_center is None or not z_center > 0:
                raise InputError("weak-perspective frame: expected the subject's depth z_center (m) for a pinhole camera")
            K = np.asarray(camera.K)
            if abs(K[0, 0] - K[1, 1]) > 1e-6 * K[0, 0]:
                raise InputError(f"weak-perspective frame: expected square pixels (fx == fy), got {K[0, 0]} and {K[1, 1]}")
            scale, z = float(K[0, 0]) / float(z_center), float(z_center)
        else:
            raise InputError(f"camera: expected an OrthographicCamera or PinholeCamera, got {type(camera).__name__}")
        cx = camera.cx if isinstance(camera, OrthographicCamera) else float(np.asarray(camera.K)[0, 2])
        cy = camera.cy if isinstance(camera, OrthographicCamera) else float(np.asarray(camera.K)[1, 2])
        frame = cls(np.asarray(camera.R, np.float64), np.asarray(camera.t, np.float64), float(scale), float(cx), float(cy),
                    int(max(camera.width, camera.height)), z)
        return frame

    # -- image-space edits (the camera follows the pixels) ------------------------------
    def crop(self, x0: float, y0: float, side: float, out_size: int) -> "ViewFrame":
        """The frame after cropping the square ``[x0, x0 + side) × [y0, y0 + side)`` (pixels)
        and resizing it to ``out_size``² pixels."""
        f = out_size / side
        return replace(self, scale=self.scale * f, cx=(self.cx - x0) * f, cy=(self.cy - y0) * f, size=int(out_size))

    def flipped(self) -> "ViewFrame":
        """The frame of the left-right mirrored image."""
        return replace(self, mirror=not self.mirror)

    # -- coordinates -----------------------------------------------------------------
    def world_to_camera(self, X: np.ndarray) -> np.ndarray:
        return np.asarray(X, np.float64) @ self.R.T + self.t

    def camera_to_world(self, Xc: np.ndarray) -> np.ndarray:
        return (np.asarray(Xc, np.float64) - self.t) @ self.R

    def normalization(self) -> tuple[np.ndarray, np.ndarray]:
        """``(a, b)`` (3,) each: normalised coordinates are ``camera_metres * a + b``
        (the flip included), the one affine map every caller shares."""
        h, m = self.size / 2, -1.0 if self.mirror else 1.0
        a = np.array([self.scale / h * m, self.scale / h, self.scale / h])
        b = np.array([(self.cx / h - 1) * m, self.cy / h - 1, -self.z_center * self.scale / h])
        return a, b

    def camera_to_normalized(self, Xc: np.ndarray) -> np.ndarray:
        """Camera-frame metres (N, 3) → normalised view coordinates (N, 3)."""
        a, b = self.normalization()
        return np.asarray(Xc, np.float64) * a + b

    def normalized_to_camera(self, n: np.ndarray) -> np.ndarray:
        a, b = self.normalization()
        return (np.asarray(n, np.float64) - b) / a

    def world_to_normalized(self, X: np.ndarray) -> np.ndarray:
        return self.camera_to_normalized(self.world_to_camera(X))

    def pixels(self, X: np.ndarray) -> np.ndarray:
        """Pixel coordinates (N, 2) of world points in the (possibly mirrored) image."""
        n = self.world_to_normalized(X)
        return (n[:, :2] + 1) * (self.size / 2)

    def camera_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The query cube [-1, 1]³ in camera-frame metres: (lo, hi)."""
        lo = self.normalized_to_camera(np.array([[-1.0, -1.0, -1.0]]))[0]
        hi = self.normalized_to_camera(np.array([[1.0, 1.0, 1.0]]))[0]
        return np.minimum(lo, hi), np.maximum(lo, hi)

    @property
    def metres_per_unit(self) -> float:
        """Metres per normalised unit (half the image side in metres)."""
        return self.size / 2 / self.scale

    def to_dict(self) -> dict:
        return {"R": self.R.tolist(), "t": self.t.tolist(), "scale": self.scale, "cx": self.cx, "cy": self.cy,
                "size": self.size, "z_center": self.z_center, "mirror": self.mirror}

"""Cameras: pinhole (with OpenCV distortion) and orthographic, in OpenCV conventions.

* World → camera: ``x_cam = R @ X + t`` (``R`` (3, 3) rotation, ``t`` (3,) metres).
* Camera axes: x right, y down, z forward (into the scene).
* Pixels: ``(u, v)`` with ``u`` along image columns; pixel ``(row i, col j)`` has its
  centre at ``(j + 0.5, i + 0.5)``.
* Pinhole: ``(u, v) = K @ distort(x/z, y/z)`` with OpenCV's ``D = (k1, k2, p1, p2, k3)``;
  depth is ``z`` in the camera frame.
* Orthographic: ``u = scale · x + cx``, ``v = scale · y + cy`` with ``scale`` in pixels
  per metre; depth is again camera ``z`` (rays start on the plane ``z = 0``).

Each camera has a JSON form (:meth:`to_dict` / :func:`camera_from_dict`,
:func:`save_camera` / :func:`load_camera`), which ``recon synth`` writes next to
every image. ZJU-MoCap ``annots.npy`` (``T`` in millimetres) and EasyMocap
``intri.yml``/``extri.yml`` (``T`` in metres) are read and written by
:mod:`recon.camera_io`, which converts units at the boundary.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence, Union

import numpy as np

from .errors import InputError

__all__ = [
    "PinholeCamera",
    "OrthographicCamera",
    "Camera",
    "look_at",
    "ring_rig",
    "camera_from_dict",
    "save_camera",
    "load_camera",
]


def _mat(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    arr = as_numbers(name, value, f"numbers of shape {shape}")
    if arr.size == int(np.prod(shape)) and arr.shape != shape:
        arr = arr.reshape(shape)  # (3, 1) translations, (1, 5) distortion rows
    if arr.shape != shape:
        raise InputError(f"camera {name}: expected shape {shape}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise InputError(f"camera {name}: contains NaN or inf")
    return arr


def as_numbers(name: str, value, expected: str) -> np.ndarray:
    """``value`` as float64, refusing strings, None, booleans and ragged lists by name."""
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError):
        raw = None
    if raw is None or not np.issubdtype(raw.dtype, np.number):
        raise InputError(f"camera {name}: expected {expected}, got {_describe(value)}")
    return raw.astype(np.float64)


def _describe(value) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _number(name: str, value, *, positive: bool = False) -> float:
    """A finite real number from a camera file (bools and strings refused)."""
    if isinstance(value, np.ndarray) and value.ndim == 0 and np.issubdtype(value.dtype, np.number):
        value = value.item()
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InputError(f"camera {name}: expected a number, got {_describe(value)}")
    value = float(value)
    if not math.isfinite(value) or (positive and value <= 0):
        raise InputError(f"camera {name}: expected a {'positive ' if positive else ''}finite number, got {value}")
    return value


def _rotation(value) -> np.ndarray:
    R = _mat("R", value, (3, 3))
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-5) or np.linalg.det(R) < 0:
        raise InputError(f"camera R: expected a rotation matrix (orthonormal, det +1), got {R.tolist()}")
    return R


def _points(name: str, X) -> np.ndarray:
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != 3:
        raise InputError(f"{name}: expected points of shape (N, 3), got {X.shape}")
    return X


def _pixels(uv) -> np.ndarray:
    uv = np.asarray(uv, dtype=np.float64)
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise InputError(f"pixels: expected shape (N, 2), got {uv.shape}")
    return uv


def _size(width, height) -> tuple[int, int]:
    width, height = _number("width", width), _number("height", height)
    if int(width) != width or int(height) != height or width < 1 or height < 1:
        raise InputError(f"camera size: expected positive integer width and height, got {width} x {height}")
    return int(width), int(height)


class _Extrinsics:
    R: np.ndarray
    t: np.ndarray
    width: int
    height: int

    @property
    def center(self) -> np.ndarray:
        """Camera centre (pinhole) / a point on the image plane (orthographic), world (3,)."""
        return -self.R.T @ self.t

    @property
    def forward(self) -> np.ndarray:
        """Viewing direction (camera +z) in world coordinates (3,)."""
        return self.R[2].copy()

    def world_to_camera(self, X) -> np.ndarray:
        """World points (N, 3) → camera frame (N, 3)."""
        return _points("points", X) @ self.R.T + self.t

    def camera_to_world(self, Xc) -> np.ndarray:
        return (_points("points", Xc) - self.t) @ self.R

    def pixel_centers(self) -> np.ndarray:
        """(H·W, 2) pixel centres in row-major order (``u = j + 0.5``, ``v = i + 0.5``)."""
        j, i = np.meshgrid(np.arange(self.width) + 0.5, np.arange(self.height) + 0.5)
        return np.stack([j.ravel(), i.ravel()], 1)

    def visible(self, X) -> np.ndarray:
        """(N,) bool: in front of the camera and inside the image."""
        uv, z = self.project(X)
        return (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < self.width) & (uv[:, 1] >= 0) & (uv[:, 1] < self.height)


@dataclass
class PinholeCamera(_Extrinsics):
    """Perspective camera: intrinsics ``K`` (3, 3), distortion ``D`` (5,), extrinsics ``R, t``."""

    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    width: int
    height: int
    D: np.ndarray = field(default_factory=lambda: np.zeros(5))

    def __post_init__(self) -> None:
        self.K = _mat("K", self.K, (3, 3))
        if self.K[0, 0] <= 0 or self.K[1, 1] <= 0 or not np.allclose(self.K[2], [0, 0, 1]):
            raise InputError(f"camera K: expected positive focal lengths and last row (0, 0, 1), got {self.K.tolist()}")
        self.R = _rotation(self.R)
        self.t = _mat("t", self.t, (3,))
        D = as_numbers("D", self.D, "4, 5 or 8 numbers").ravel()
        if not np.isfinite(D).all():
            raise InputError("camera D: contains NaN or inf")
        if D.size not in (4, 5, 8):
            raise InputError(f"camera D: expected 4, 5 or 8 OpenCV distortion coefficients, got {D.size}")
        self.D = np.pad(D, (0, 5 - D.size)) if D.size < 5 else D
        self.width, self.height = _size(self.width, self.height)

    @property
    def distorted(self) -> bool:
        return bool(np.any(self.D != 0))

    def project(self, X) -> tuple[np.ndarray, np.ndarray]:
        """World points (N, 3) → pixels (N, 2) and camera depth z (N,)."""
        Xc = self.world_to_camera(X)
        z = Xc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xn = Xc[:, :2] / z[:, None]
        if self.distorted:
            import cv2

            ok = np.isfinite(xn).all(1)
            pts = np.concatenate([xn, np.ones((len(xn), 1))], 1)
            uv = np.full((len(xn), 2), np.nan)
            if ok.any():
                proj, _ = cv2.projectPoints(pts[ok].reshape(-1, 1, 3), np.zeros(3), np.zeros(3), self.K, self.D)
                uv[ok] = proj.reshape(-1, 2)
            return uv, z
        return xn @ self.K[:2, :2].T + self.K[:2, 2], z

    def normalized_coordinates(self, uv) -> np.ndarray:
        """Pixels (N, 2) → undistorted normalised image coordinates ``(x/z, y/z)`` (N, 2)."""
        uv = _pixels(uv)
        if self.distorted:
            import cv2

            crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
            und = cv2.undistortPoints(uv.reshape(-1, 1, 2), self.K, self.D, None, None, None, crit)
            return und.reshape(-1, 2).astype(np.float64)
        return (uv - self.K[:2, 2]) @ np.linalg.inv(self.K[:2, :2]).T

    def unproject(self, uv, depth) -> np.ndarray:
        """Pixels (N, 2) and camera depths z (N,) → world points (N, 3)."""
        xn = self.normalized_coordinates(uv)
        depth = np.asarray(depth, dtype=np.float64).reshape(-1)
        Xc = np.concatenate([xn * depth[:, None], depth[:, None]], 1)
        return self.camera_to_world(Xc)

    def rays(self, uv=None) -> tuple[np.ndarray, np.ndarray]:
        """World ray origins and unit directions (N, 3) through pixels ``uv`` (default:
        every pixel centre, row-major)."""
        uv = self.pixel_centers() if uv is None else _pixels(uv)
        xn = self.normalized_coordinates(uv)
        d = xn[:, :1] * self.R[0] + xn[:, 1:] * self.R[1] + self.R[2]  # R^T (x, y, 1)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return np.broadcast_to(self.center, d.shape), d

    def to_dict(self) -> dict:
        return {
            "type": "pinhole",
            "K": self.K.tolist(),
            "D": self.D.tolist(),
            "R": self.R.tolist(),
            "t": self.t.tolist(),
            "width": self.width,
            "height": self.height,
        }


@dataclass
class OrthographicCamera(_Extrinsics):
    """Orthographic camera: ``u = scale · x_cam + cx``, ``v = scale · y_cam + cy``."""

    R: np.ndarray
    t: np.ndarray
    scale: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        self.R = _rotation(self.R)
        self.t = _mat("t", self.t, (3,))
        self.scale = _number("scale (pixels per metre)", self.scale, positive=True)
        self.cx, self.cy = _number("cx", self.cx), _number("cy", self.cy)
        self.width, self.height = _size(self.width, self.height)

    @classmethod
    def turntable(
        cls,
        center: Sequence[float],
        size: float,
        yaw_deg: float,
        resolution: int,
        *,
        pitch_deg: float = 0.0,
        distance: float | None = None,
    ) -> "OrthographicCamera":
        """A square view of ``size`` × ``size`` metres at ``resolution``² pixels, looking
        at ``center`` from yaw ``yaw_deg`` about +Y (0°: from the +Z side, i.e. the
        subject's front; 90°: from +X) and ``pitch_deg`` above the horizon. Image up is
        world +Y. Rays start ``distance`` (default ``size``) in front of the centre."""
        c = np.asarray(center, dtype=np.float64)
        if not (size > 0):
            raise InputError(f"size: expected a positive view size in metres, got {size}")
        if not -89.0 <= pitch_deg <= 89.0:
            raise InputError(f"pitch_deg: expected a pitch within [-89, 89] degrees, got {pitch_deg}")
        a, p = math.radians(yaw_deg), math.radians(pitch_deg)
        eye = c + (distance or size) * np.array([math.cos(p) * math.sin(a), math.sin(p), math.cos(p) * math.cos(a)])
        R, t = look_at(eye, c)
        return cls(R, t, resolution / size, resolution / 2, resolution / 2, resolution, resolution)

    def project(self, X) -> tuple[np.ndarray, np.ndarray]:
        Xc = self.world_to_camera(X)
        return Xc[:, :2] * self.scale + np.array([self.cx, self.cy]), Xc[:, 2]

    def unproject(self, uv, depth) -> np.ndarray:
        uv = _pixels(uv)
        depth = np.asarray(depth, dtype=np.float64).reshape(-1)
        xy = (uv - np.array([self.cx, self.cy])) / self.scale
        return self.camera_to_world(np.concatenate([xy, depth[:, None]], 1))

    def rays(self, uv=None) -> tuple[np.ndarray, np.ndarray]:
        """World ray origins on the plane ``z_cam = 0`` and the shared direction (N, 3)."""
        base = -self.t @ self.R  # world position of the camera-frame origin
        if uv is None:  # all pixel centres: an outer sum, cheaper than an (N, 2) @ (2, 3) product
            x = ((np.arange(self.width) + 0.5 - self.cx) / self.scale)[None, :, None] * self.R[0]
            y = ((np.arange(self.height) + 0.5 - self.cy) / self.scale)[:, None, None] * self.R[1]
            origins = (x + y + base).reshape(-1, 3)
        else:
            xy = (_pixels(uv) - np.array([self.cx, self.cy])) / self.scale
            origins = xy[:, :1] * self.R[0] + xy[:, 1:] * self.R[1] + base
        return origins, np.broadcast_to(self.forward, origins.shape)

    def to_dict(self) -> dict:
        return {
            "type": "orthographic",
            "R": self.R.tolist(),
            "t": self.t.tolist(),
            "scale": self.scale,
            "cx": self.cx,
            "cy": self.cy,
            "width": self.width,
            "height": self.height,
        }


Camera = Union[PinholeCamera, OrthographicCamera]


def look_at(eye: Sequence[float], target: Sequence[float], up: Sequence[float] = (0.0, 1.0, 0.0)):
    """``(R, t)`` of an OpenCV camera at ``eye`` looking at ``target`` with world ``up``
    pointing up in the image (camera y is down)."""
    eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
    f = target - eye
    if np.linalg.norm(f) < 1e-12:
        raise InputError("look_at: eye and target coincide")
    f /= np.linalg.norm(f)
    r = np.cross(f, up)
    if np.linalg.norm(r) < 1e-9:
        raise InputError("look_at: the viewing direction is parallel to up; choose another up vector")
    r /= np.linalg.norm(r)
    d = np.cross(f, r)
    R = np.stack([r, d, f])
    return R, -R @ eye


def ring_rig(
    count: int,
    *,
    radius: float = 3.0,
    height: float = 1.0,
    target: Sequence[float] = (0.0, 0.9, 0.0),
    focal: float | None = None,
    width: int = 512,
    image_height: int = 512,
    start_deg: float = 0.0,
) -> list[PinholeCamera]:
    """``count`` pinhole cameras evenly spaced on a horizontal circle of ``radius`` at
    ``height`` metres, all looking at ``target`` (camera 0 in front of the subject, on
    +Z). ``focal`` in pixels defaults to a view that fits 2.2 m at the target."""
    if count < 1:
        raise InputError(f"count: expected at least one camera, got {count}")
    cams = []
    for k in range(count):
        a = math.radians(start_deg + 360.0 * k / count)
        eye = np.array([radius * math.sin(a), height, radius * math.cos(a)])
        R, t = look_at(eye, target)
        dist = float(np.linalg.norm(eye - np.asarray(target)))
        f = focal if focal is not None else min(width, image_height) * dist / 2.2
        K = np.array([[f, 0, width / 2], [0, f, image_height / 2], [0, 0, 1]])
        cams.append(PinholeCamera(K, R, t, width, image_height))
    return cams


def camera_from_dict(data: dict) -> Camera:
    """Inverse of ``camera.to_dict()``."""
    if not isinstance(data, dict) or data.get("type") not in ("pinhole", "orthographic"):
        raise InputError(
            "camera: expected a dict with type 'pinhole' or 'orthographic', got "
            f"{data.get('type') if isinstance(data, dict) else type(data).__name__!r}"
        )
    try:
        if data["type"] == "pinhole":
            return PinholeCamera(data["K"], data["R"], data["t"], data["width"], data["height"], data.get("D", np.zeros(5)))
        return OrthographicCamera(
            data["R"], data["t"], data["scale"], data["cx"], data["cy"], data["width"], data["height"]
        )
    except KeyError as exc:
        raise InputError(f"camera ({data['type']}): missing field {exc.args[0]!r}") from exc


def save_camera(camera: Camera, path: str | Path, *, force: bool = False) -> Path:
    """Write the camera's JSON form (atomically; refuses to overwrite unless ``force``)."""
    from .io import write_json

    return write_json(camera.to_dict(), path, force=force)


def load_camera(path: str | Path) -> Camera:
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError as exc:
        raise InputError(f"camera file {path} does not exist") from exc
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"camera file {path}: expected a JSON camera, could not read it ({exc})") from exc
    try:
        return camera_from_dict(data)
    except InputError as exc:
        raise InputError(f"camera file {path}: {exc}") from exc

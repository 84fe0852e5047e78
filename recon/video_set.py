"""The reader of multi-view videos in the ZJU-MoCap layout, for any video method::

    DIR/annots.npy                 {"cams": {K, D, R, T (mm)}, "ims": [{"ims": [path per camera]}, ...]}
    DIR/<ims path>                 each frame's image of each camera, as annots.npy lists it
    DIR/mask/<ims path>.png        or mask_cihp/: the subject's mask (0/1 or 0/255)
    DIR/vertices/<n>.npy           the posed body's vertices (V, 3), world metres, any V
    DIR/params/<n>.npy             {"Rh": (1, 3) axis-angle, "Th": (1, 3) m, ...}

A real ZJU-MoCap download and ``recon synth video`` read the same way: a method needs
posed vertices and ``Rh``/``Th``, never a body-model file. ``<n>`` is a frame's
number: the stem of its first image when that is a number (ZJU-MoCap's convention),
else its position in ``ims``. Cameras come with ``t`` in metres (converted once, in
:func:`recon.camera_io.read_zju_annots`); images can be undistorted on reading.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from .errors import InputError

__all__ = ["VideoSet", "read_video_set", "read_trained_video", "MAX_BODY_EXTENT_M"]

#: A body's vertices span less than this (m); more means millimetres, or no body.
MAX_BODY_EXTENT_M = 5.0


@dataclass
class VideoSet:
    """A multi-view video: ``cameras`` (PinholeCamera, ``t`` in metres), the chosen
    ``views`` (camera indices) and ``frames`` (positions in ``ims``), and where each
    frame's files are."""

    root: Path
    cameras: list
    ims: list[list[str]]
    frames: list[int]
    views: list[int]
    mask_dir: Path

    def number(self, frame: int) -> int:
        """The frame's number ``<n>`` (the vertices and params file names)."""
        stem = Path(self.ims[frame][0]).stem
        return int(stem) if stem.isdigit() else frame

    def image_path(self, frame: int, view: int) -> Path:
        return self.root / self.ims[frame][view]

    def mask_path(self, frame: int, view: int) -> Path:
        return (self.mask_dir / self.ims[frame][view]).with_suffix(".png")

    def image(self, frame: int, view: int, undistort: bool = True) -> np.ndarray:
        """(H, W, 3) float32 RGB in [0, 1] (undistorted with the camera's D)."""
        from .image import read_image

        rgb, _ = read_image(self.image_path(frame, view))
        self._check_size(rgb.shape[:2], frame, view, "image")
        return self._undistort(rgb, view) if undistort else rgb

    def mask(self, frame: int, view: int, undistort: bool = True) -> np.ndarray:
        """(H, W) bool: the subject (any value above zero: ZJU stores 0/1, renders 0/255)."""
        import cv2

        path = self.mask_path(frame, view)
        m = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE) if path.is_file() else None
        if m is None:
            raise InputError(f"mask {path}: missing or unreadable (expected {self.mask_dir.name}/<image path>.png "
                             f"for frame {frame}, camera {view})")
        self._check_size(m.shape, frame, view, "mask")
        m = m > 0
        if undistort:
            m = self._undistort(m.astype(np.float32), view, nearest=True) > 0.5
        return m

    def vertices(self, frame: int) -> np.ndarray:
        """(V, 3) float32, world metres."""
        path = self.root / "vertices" / f"{self.number(frame)}.npy"
        try:
            v = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as e:
            raise InputError(f"vertices {path}: missing or not a plain .npy array ({e})") from None
        if v.ndim != 2 or v.shape[1] != 3 or not np.isfinite(v).all():
            raise InputError(f"vertices {path}: expected finite (V, 3) positions, got shape {v.shape}")
        extent = float((v.max(0) - v.min(0)).max())
        if extent > MAX_BODY_EXTENT_M:
            raise InputError(f"vertices {path}: they span {extent:.1f} units; expected metres (a body spans less than "
                             f"{MAX_BODY_EXTENT_M:g} m; millimetres divide by 1000)")
        return v.astype(np.float32)

    def pose(self, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """(Rh (3,) axis-angle, Th (3,) metres) of the frame's body."""
        from .camera_io import safe_load_npy

        path = self.root / "params" / f"{self.number(frame)}.npy"
        if not path.is_file():
            raise InputError(f"params {path}: no such file (expected ZJU-MoCap's params/<n>.npy with Rh and Th)")
        data = safe_load_npy(path)
        try:
            Rh, Th = (np.asarray(data[k], np.float64).reshape(3) for k in ("Rh", "Th"))
        except (KeyError, TypeError, ValueError) as e:
            raise InputError(f"params {path}: expected a dict with Rh and Th of 3 numbers each ({e})") from None
        if not (np.isfinite(Rh).all() and np.isfinite(Th).all()):
            raise InputError(f"params {path}: Rh and Th must be finite")
        return Rh, Th

    def _check_size(self, shape, frame: int, view: int, what: str) -> None:
        cam = self.cameras[view]
        if tuple(shape) != (cam.height, cam.width):
            raise InputError(f"{what} of frame {frame}, camera {view}: {shape[1]}x{shape[0]}, but annots.npy's camera "
                             f"is {cam.width}x{cam.height}")

    def _undistort(self, img: np.ndarray, view: int, nearest: bool = False) -> np.ndarray:
        import cv2

        cam = self.cameras[view]
        D = np.asarray(cam.D, np.float64).ravel()
        if not D.any():
            return img
        K = np.asarray(cam.K, np.float64).copy()
        K[:2, 2] -= 0.5  # OpenCV puts pixel centres at integers, recon's cameras at integer + 0.5
        mx, my = cv2.initUndistortRectifyMap(K, D, None, K, (cam.width, cam.height), cv2.CV_32FC1)
        return cv2.remap(img, mx, my, cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR)


def read_video_set(root: Path, frames: Optional[Sequence[int]] = None,
                   views: Optional[Sequence[int]] = None) -> VideoSet:
    """Open a ZJU-MoCap-layout video: every camera and frame, or the ``frames``
    (positions in ``ims``) and ``views`` (camera indices) asked for. Checks up front that
    each chosen frame has an image and mask per chosen view, its vertices and params."""
    from .camera_io import read_zju_annots

    root = Path(root)
    annots = root / "annots.npy"
    if not annots.is_file():
        raise InputError(f"video {root}: no annots.npy (expected the ZJU-MoCap layout, as `recon synth video` writes)")
    cameras, ims, size = read_zju_annots(annots)
    if not cameras or not ims:
        raise InputError(f"{annots}: lists {len(cameras)} cameras and {len(ims)} frames; expected some of each")
    if any(len(f) != len(cameras) for f in ims):
        bad = next(i for i, f in enumerate(ims) if len(f) != len(cameras))
        raise InputError(f"{annots}: frame {bad} lists {len(ims[bad])} images for {len(cameras)} cameras")
    if size is None:  # ZJU-MoCap stores no size: the first image says it
        import dataclasses

        import cv2

        first = cv2.imread(str(root / ims[0][0]))
        if first is None:
            raise InputError(f"image {root / ims[0][0]}: missing or unreadable")
        cameras = [dataclasses.replace(c, width=first.shape[1], height=first.shape[0]) for c in cameras]
    frames = list(range(len(ims))) if frames is None else [int(f) for f in frames]
    views = list(range(len(cameras))) if views is None else [int(v) for v in views]
    for name, chosen, n in (("frames", frames, len(ims)), ("views", views, len(cameras))):
        bad = [i for i in chosen if not 0 <= i < n]
        if bad or not chosen:
            raise InputError(f"{name}: expected indices in 0..{n - 1}, got {bad or 'none'}")
    mask_dir = next((root / d for d in ("mask", "mask_cihp") if (root / d).is_dir()), None)
    if mask_dir is None:
        raise InputError(f"video {root}: no mask/ or mask_cihp/ folder (expected the subject's masks)")
    video = VideoSet(root, cameras, ims, frames, views, mask_dir)
    for f in frames:
        for v in views:
            for path, what in ((video.image_path(f, v), "image"), (video.mask_path(f, v), "mask")):
                if not path.is_file():
                    raise InputError(f"{what} {path}: missing (frame {f}, camera {v} in annots.npy)")
        for sub in ("vertices", "params"):
            path = root / sub / f"{video.number(f)}.npy"
            if not path.is_file():
                raise InputError(f"{sub} {path}: missing for frame {f}")
    return video


def read_trained_video(info: dict, video: Optional[Path] = None, *, all_cameras: bool = False) -> VideoSet:
    """The video a model was trained on, as its model file's ``info`` records it
    (``video``, ``video_frames``, ``video_views``), or ``video`` instead: its trained
    frames, and its training cameras (every camera with ``all_cameras``)."""
    root = Path(video) if video is not None else Path(info.get("video", ""))
    frames = list(info.get("video_frames", [])) or None
    return read_video_set(root, frames, None if all_cameras else info.get("video_views"))

"""The reader of multi-view videos, for any video method, in either of two layouts.

The ZJU-MoCap layout (``annots.npy`` present)::

    DIR/annots.npy                 {"cams": {K, D, R, T (mm)}, "ims": [{"ims": [path per camera]}, ...]}
    DIR/<ims path>                 each frame's image of each camera, as annots.npy lists it
    DIR/mask/<ims path>.png        or mask_cihp/: the subject's mask (0/1 or 0/255)

The EasyMocap layout (``intri.yml`` and ``extri.yml`` present; Neural Body's custom data)::

    DIR/intri.yml                  OpenCV YAML: names (camera names), K_<name> (3, 3), dist_<name> (1, 5)
    DIR/extri.yml                  Rot_<name> (3, 3) or R_<name> (3, 1) Rodrigues, T_<name> (3, 1) metres
    DIR/images/<name>/<frame>.jpg  one folder per camera (.jpg, .jpeg or .png); frames are the sorted stems
    DIR/mask/<name>/<frame>.png    or mask_cihp/: the subject's mask (0/1 or 0/255)

and in both::

    DIR/vertices/<n>.npy           the posed body's vertices (V, 3), world metres, any V
    DIR/params/<n>.npy             {"Rh": (1, 3) axis-angle, "Th": (1, 3) m, ...}

A real ZJU-MoCap download, an EasyMocap capture and ``recon synth video`` read the
same way: a method needs posed vertices and ``Rh``/``Th``, never a body-model file.
``<n>`` is a frame's number: the stem of its first image when that is a number
(ZJU-MoCap's and EasyMocap's convention), else its position in the frames. Cameras
come with ``t`` in metres (converted once, in :mod:`recon.camera_io`); EasyMocap's
files carry no image size, so each camera takes its first image's. Images can be
undistorted on reading.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from .errors import InputError

__all__ = ["VideoSet", "read_video_set", "read_trained_video", "MAX_BODY_EXTENT_M", "MAX_CAMERA_DISTANCE_M"]

#: A body's vertices span less than this (m); more means millimetres, or no body.
MAX_BODY_EXTENT_M = 5.0

#: The cameras' median distance from the world origin is less than this (m); more means millimetres.
MAX_CAMERA_DISTANCE_M = 100.0

#: The image files of an EasyMocap camera folder (compared in lower case).
EASYMOCAP_IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")


@dataclass
class VideoSet:
    """A multi-view video: ``cameras`` (PinholeCamera, ``t`` in metres), the chosen
    ``views`` (camera indices) and ``frames`` (positions in ``ims``), and where each
    frame's files are: ``ims[frame][camera]`` is an image's path under ``root``.
    ``layout`` is ``"zju"`` (a mask is ``mask_dir/<ims path>.png``) or ``"easymocap"``
    (``ims`` paths are ``images/<camera>/<frame><ext>``; a mask is
    ``mask_dir/<camera>/<frame>.png``)."""

    root: Path
    cameras: list
    ims: list[list[str]]
    frames: list[int]
    views: list[int]
    mask_dir: Path
    layout: str = "zju"

    def number(self, frame: int) -> int:
        """The frame's number ``<n>`` (the vertices and params file names)."""
        stem = Path(self.ims[frame][0]).stem
        return int(stem) if stem.isdigit() else frame

    def image_path(self, frame: int, view: int) -> Path:
        return self.root / self.ims[frame][view]

    def mask_path(self, frame: int, view: int) -> Path:
        rel = Path(self.ims[frame][view])
        if self.layout == "easymocap":
            rel = rel.relative_to("images")
        return (self.mask_dir / rel).with_suffix(".png")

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
            where = "<camera>/<frame>.png" if self.layout == "easymocap" else "<image path>.png"
            raise InputError(f"mask {path}: missing or unreadable (expected {self.mask_dir.name}/{where} "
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
            source = f"its first image {self.ims[0][view]}" if self.layout == "easymocap" else "annots.npy's camera"
            raise InputError(f"{what} of frame {frame}, camera {view}: {shape[1]}x{shape[0]}, but {source} "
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
    """Open a multi-view video in the ZJU-MoCap layout (``annots.npy``) or the EasyMocap
    layout (``intri.yml`` + ``extri.yml``): every camera and frame, or the ``frames``
    (positions in ``ims``) and ``views`` (camera indices) asked for. Checks up front that
    each chosen frame has an image and mask per chosen view, its vertices and params."""
    root = Path(root)
    yml = [n for n in ("intri.yml", "extri.yml") if (root / n).is_file()]
    if (root / "annots.npy").is_file():
        layout, (cameras, ims) = "zju", _read_zju(root)
    elif len(yml) == 2:
        layout, (cameras, ims) = "easymocap", _read_easymocap(root)
    else:
        found = f"; found {yml[0]} without {({'intri.yml', 'extri.yml'} - set(yml)).pop()}" if yml else ""
        raise InputError(f"video {root}: no annots.npy (the ZJU-MoCap layout, as `recon synth video` writes) and no "
                         f"intri.yml + extri.yml (the EasyMocap layout){found}")
    frames = list(range(len(ims))) if frames is None else [int(f) for f in frames]
    views = list(range(len(cameras))) if views is None else [int(v) for v in views]
    for name, chosen, n in (("frames", frames, len(ims)), ("views", views, len(cameras))):
        bad = [i for i in chosen if not 0 <= i < n]
        if bad or not chosen:
            raise InputError(f"{name}: expected indices in 0..{n - 1}, got {bad or 'none'}")
    mask_dir = next((root / d for d in ("mask", "mask_cihp") if (root / d).is_dir()), None)
    if mask_dir is None:
        raise InputError(f"video {root}: no mask/ or mask_cihp/ folder (expected the subject's masks)")
    video = VideoSet(root, cameras, ims, frames, views, mask_dir, layout)
    for f in frames:
        for v in views:
            for path, what in ((video.image_path(f, v), "image"), (video.mask_path(f, v), "mask")):
                if not path.is_file():
                    raise InputError(f"{what} {path}: missing (frame {f}, camera {v})")
        for sub in ("vertices", "params"):
            path = root / sub / f"{video.number(f)}.npy"
            if not path.is_file():
                raise InputError(f"{sub} {path}: missing for frame {f}")
    return video


def _read_zju(root: Path) -> tuple[list, list[list[str]]]:
    """ZJU-MoCap's cameras (sized by the first image when annots.npy stores no size)
    and image paths per frame and camera."""
    from .camera_io import read_zju_annots

    annots = root / "annots.npy"
    cameras, ims, size = read_zju_annots(annots)
    if not cameras or not ims:
        raise InputError(f"{annots}: lists {len(cameras)} cameras and {len(ims)} frames; expected some of each")
    if any(len(f) != len(cameras) for f in ims):
        bad = next(i for i, f in enumerate(ims) if len(f) != len(cameras))
        raise InputError(f"{annots}: frame {bad} lists {len(ims[bad])} images for {len(cameras)} cameras")
    if size is None:  # ZJU-MoCap stores no size: the first image says it
        w, h = _image_size(root / ims[0][0])
        cameras = [dataclasses.replace(c, width=w, height=h) for c in cameras]
    return cameras, ims


def _read_easymocap(root: Path) -> tuple[list, list[list[str]]]:
    """EasyMocap's cameras in ``intri.yml``'s order (each sized by its first image) and
    image paths ``images/<camera>/<frame><ext>`` per frame and camera."""
    import cv2

    from .camera_io import read_easymocap

    try:
        by_name = read_easymocap(root)
    except (cv2.error, SystemError) as e:  # a malformed file: OpenCV raises either, the cause inside SystemError
        raise InputError(_yaml_error(root, e)) from None
    names = list(by_name)
    distance = float(np.median([np.linalg.norm(c.center) for c in by_name.values()]))
    if distance > MAX_CAMERA_DISTANCE_M:
        raise InputError(f"{root / 'extri.yml'}: the cameras lie a median {distance:.0f} units from the origin; "
                         f"T looks like millimetres; EasyMocap's extri.yml stores metres (divide T by 1000)")
    files = {n: _camera_images(root, n) for n in names}
    stems = set().union(*files.values())
    for n in names:
        if len(files[n]) != len(stems):
            lacks = _frame_order(stems - set(files[n]))
            raise InputError(f"camera {n!r}: images/{n}/ has images of {len(files[n])} of the cameras' "
                             f"{len(stems)} frames; it lacks frame {lacks[0]}"
                             f"{f' (and {len(lacks) - 1} more)' if len(lacks) > 1 else ''}; every camera needs "
                             f"an image of every frame")
    ims = [[f"images/{n}/{files[n][s]}" for n in names] for s in _frame_order(stems)]
    cameras = []
    for c, n in enumerate(names):
        w, h = _image_size(root / ims[0][c])
        cameras.append(dataclasses.replace(by_name[n], width=w, height=h))
    return cameras, ims


def _yaml_error(root: Path, error: Exception) -> str:
    """The message for OpenCV failing to read ``intri.yml`` or ``extri.yml``: which file, and why."""
    import cv2

    def reason(e: BaseException) -> str:
        e = e.__cause__ if isinstance(e, SystemError) and e.__cause__ is not None else e
        where = re.search(r"\((\d+)\): (.+)$", str(getattr(e, "func", "")))  # the parser's "<file>(<line>): why"
        if where:
            return f"line {where[1]}: {where[2]}"
        lines = str(e).strip().splitlines()
        return lines[-1] if lines else type(e).__name__

    for name in ("intri.yml", "extri.yml"):
        try:
            cv2.FileStorage(str(root / name), cv2.FILE_STORAGE_READ).release()
        except (cv2.error, SystemError) as e:
            return f"{root / name}: not readable as OpenCV FileStorage YAML ({reason(e)})"
    return f"{root}: intri.yml or extri.yml holds a camera entry OpenCV cannot read ({reason(error)})"


def _camera_images(root: Path, name: str) -> dict[str, str]:
    """``images/<name>/``'s image file names by stem (the frame)."""
    folder = root / "images" / name
    if not folder.is_dir():
        raise InputError(f"camera {name!r}: no folder {folder} (expected EasyMocap's images/<camera>/<frame>.jpg "
                         f"for every camera in intri.yml's names)")
    files: dict[str, str] = {}
    for p in sorted(folder.iterdir()):
        if p.is_file() and p.suffix.lower() in EASYMOCAP_IMAGE_SUFFIXES:
            if p.stem in files:
                raise InputError(f"camera {name!r}: frame {p.stem} has two images in {folder} "
                                 f"({files[p.stem]} and {p.name}); expected one")
            files[p.stem] = p.name
    if not files:
        raise InputError(f"camera {name!r}: no images in {folder} (expected "
                         f"{', '.join(EASYMOCAP_IMAGE_SUFFIXES)} files named by frame)")
    return files


def _frame_order(stems) -> list[str]:
    """Frame stems in order: by number when every stem is one, else by name."""
    numeric = all(s.isdigit() for s in stems)
    return sorted(stems, key=lambda s: (int(s), s) if numeric else s)


def _image_size(path: Path) -> tuple[int, int]:
    """(width, height) of an image file."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError(f"image {path}: missing or unreadable")
    return img.shape[1], img.shape[0]


def read_trained_video(info: dict, video: Optional[Path] = None, *, all_cameras: bool = False) -> VideoSet:
    """The video a model was trained on, as its model file's ``info`` records it
    (``video``, ``video_frames``, ``video_views``), or ``video`` instead: its trained
    frames, and its training cameras (every camera with ``all_cameras``)."""
    root = Path(video) if video is not None else Path(info.get("video", ""))
    frames = list(info.get("video_frames", [])) or None
    return read_video_set(root, frames, None if all_cameras else info.get("video_views"))

"""Camera files of the multi-view datasets: ZJU-MoCap ``annots.npy`` and EasyMocap
``intri.yml`` / ``extri.yml``. Units are converted here, at the reader, and nowhere
downstream: ZJU-MoCap stores ``T`` in millimetres, EasyMocap in metres.

``annots.npy`` is a pickled dict (``{"cams": {"K", "D", "R", "T"}, "ims": [...]}``).
:func:`read_zju_annots` never calls ``np.load(allow_pickle=True)``: it parses the
``.npy`` header itself and unpickles the payload with an unpickler that admits only
what such a file holds (numpy arrays and dtypes, dicts, lists, strings, numbers), so
a crafted file cannot run code.
"""

from __future__ import annotations

import math
import os
import pickle
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .camera import PinholeCamera, as_numbers
from .errors import InputError

__all__ = [
    "read_zju_annots",
    "write_zju_annots",
    "read_easymocap",
    "write_easymocap",
    "safe_load_npy",
]

# The globals a numpy object array of plain data may reference while unpickling.
_ALLOWED_GLOBALS = {
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "scalar"),
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
    ("numpy.dtypes", "Float64DType"),
    ("numpy.dtypes", "Float32DType"),
    ("numpy.dtypes", "Int64DType"),
    ("numpy.dtypes", "ObjectDType"),
    ("collections", "OrderedDict"),
    ("_codecs", "encode"),  # bytes written by Python 2 pickles (latin1 strings)
}


class _RestrictedUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str):
        if (module, name) in _ALLOWED_GLOBALS:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"refusing to load {module}.{name}")


def safe_load_npy(path: str | Path) -> Any:
    """Load a ``.npy`` file; object arrays are unpickled with the restricted unpickler.

    Returns the array, or the single object of a 0-d object array (how ``np.save``
    stores a dict)."""
    path = Path(path)
    try:
        fh = open(path, "rb")
    except FileNotFoundError as exc:
        raise InputError(f"{path} does not exist") from exc
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc}") from exc
    with fh:
        try:
            fmt = np.lib.format
            version = fmt.read_magic(fh)
            read_header = fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0
            shape, _, dtype = read_header(fh)
        except ValueError as exc:
            raise InputError(f"{path}: expected a .npy file, found no valid header ({exc})") from exc
        if not dtype.hasobject:
            # a header can claim any shape: refuse one the file cannot hold before numpy allocates it
            claimed = math.prod(int(n) for n in shape) * dtype.itemsize
            held = os.fstat(fh.fileno()).st_size - fh.tell()
            if claimed > held:
                raise InputError(f"{path}: its header claims an array of shape {tuple(shape)} ({claimed:,} bytes) but "
                                 f"the file holds {held:,} bytes after it (expected a complete .npy file)")
            fh.seek(0)
            return np.load(fh, allow_pickle=False)
        try:
            obj = _RestrictedUnpickler(fh, encoding="latin1").load()
        except pickle.UnpicklingError as exc:
            raise InputError(
                f"{path}: refused to unpickle it ({exc}); expected only numpy arrays, dicts, lists, "
                "strings and numbers"
            ) from exc
        except (EOFError, ValueError, TypeError, AttributeError, IndexError) as exc:
            raise InputError(f"{path}: corrupt object array ({exc})") from exc
    if isinstance(obj, np.ndarray) and obj.shape == () and obj.dtype == object:
        return obj.item()
    return obj


def _zju_list(path: Path, cams: dict, key: str) -> list:
    value = cams[key]
    if isinstance(value, np.ndarray) and value.dtype != object and value.ndim >= 1:
        return list(value)  # an array stacked over cameras
    if not isinstance(value, (list, tuple)) and not (isinstance(value, np.ndarray) and value.ndim == 1):
        raise InputError(f"{path}: 'cams'['{key}']: expected a list with one entry per camera, got "
                         f"{type(value).__name__}")
    return list(value)


def _zju_camera(path: Path, i: int, k, d, r, t, size: tuple[int, int]) -> PinholeCamera:
    try:
        t_mm = as_numbers("T", t, "3 numbers (millimetres)")
        if t_mm.size != 3:
            raise InputError(f"camera T: expected 3 numbers (millimetres), got shape {t_mm.shape}")
        return PinholeCamera(k, r, t_mm.reshape(3) / 1000.0, size[0], size[1], d)
    except InputError as exc:
        raise InputError(f"{path}: camera {i}: {exc}") from None


def _zju_frames(path: Path, ims) -> list[list[str]]:
    if not isinstance(ims, (list, tuple, np.ndarray)):
        raise InputError(f"{path}: 'ims': expected a list of frames, got {type(ims).__name__}")
    frames = []
    for f, frame in enumerate(ims):
        if not isinstance(frame, dict) or "ims" not in frame:
            raise InputError(f"{path}: 'ims'[{f}]: expected a dict with 'ims', the image paths of the frame per camera, "
                             f"got {type(frame).__name__}{' without ims' if isinstance(frame, dict) else ''}")
        paths = frame["ims"]
        if not isinstance(paths, (list, tuple, np.ndarray)) or not all(isinstance(x, str) for x in paths):
            raise InputError(f"{path}: 'ims'[{f}]['ims']: expected a list of image paths (strings), got {paths!r:.80}")
        frames.append([str(x) for x in paths])
    return frames


def read_zju_annots(path: str | Path) -> tuple[list[PinholeCamera], list[list[str]], tuple[int, int] | None]:
    """ZJU-MoCap ``annots.npy`` → (cameras with ``t`` in metres, image paths per frame
    and camera, image size if stored).

    ZJU files carry no image size; pass cameras through :meth:`with_size` or give the
    size stored by :func:`write_zju_annots` (key ``"size"``); (1024, 1024) is ZJU's.
    Every structural error is an :class:`InputError` naming the file, the key and, for
    a camera, its index."""
    path = Path(path)
    data = safe_load_npy(path)
    if not isinstance(data, dict) or "cams" not in data:
        raise InputError(f"{path}: expected a dict with 'cams' (ZJU-MoCap annots.npy), got {type(data).__name__}")
    cams = data["cams"]
    if not isinstance(cams, dict):
        raise InputError(f"{path}: 'cams': expected a dict of K, D, R and T lists, got {type(cams).__name__}")
    try:
        K, D, R, T = (_zju_list(path, cams, k) for k in ("K", "D", "R", "T"))
    except KeyError as exc:
        raise InputError(f"{path}: 'cams' lacks {exc.args[0]!r}; expected K, D, R and T") from None
    if not (len(K) == len(D) == len(R) == len(T)):
        raise InputError(f"{path}: K, D, R and T list different numbers of cameras ({len(K)}, {len(D)}, {len(R)}, "
                         f"{len(T)})")
    if not K:
        raise InputError(f"{path}: 'cams' lists no cameras (expected at least one K, D, R and T)")
    size = (1024, 1024)
    if "size" in data:
        value = data["size"]
        if (not isinstance(value, (list, tuple, np.ndarray)) or len(value) != 2
                or not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v > 0 for v in value)):
            raise InputError(f"{path}: 'size': expected [width, height] in pixels, got {value!r:.60}")
        size = (int(value[0]), int(value[1]))
    cameras = [_zju_camera(path, i, k, d, r, t, size) for i, (k, d, r, t) in enumerate(zip(K, D, R, T))]
    ims = _zju_frames(path, data.get("ims", []))
    return cameras, ims, size if "size" in data else None


def write_zju_annots(
    path: str | Path,
    cameras: Sequence[PinholeCamera],
    ims: Sequence[Sequence[str]],
    *,
    force: bool = False,
) -> Path:
    """Write ZJU-MoCap's ``annots.npy`` (``T`` converted to millimetres), plus the image
    size under ``"size"`` (an extra key that ZJU readers ignore)."""
    from .io import atomic_write

    data = {
        "cams": {
            "K": [c.K for c in cameras],
            "D": [c.D.reshape(5, 1) for c in cameras],
            "R": [c.R for c in cameras],
            "T": [(c.t * 1000.0).reshape(3, 1) for c in cameras],
        },
        "ims": [{"ims": list(frame)} for frame in ims],
        "size": [cameras[0].width, cameras[0].height] if cameras else [0, 0],
    }
    return atomic_write(path, lambda fh: np.save(fh, np.array(data, dtype=object), allow_pickle=True), force=force, suffixes=(".npy",))


def _easymocap_names(path: Path, fs) -> list[str]:
    """The camera names of ``intri.yml``. A name written unquoted (``- 01``) is read by
    OpenCV as a number; it is matched back to the one ``K_<name>`` key it stands for."""
    node = fs.getNode("names")
    if node.empty() or not node.isSeq() or node.size() == 0:
        raise InputError(f"{path}: no 'names' list of cameras (expected names: [\"01\", \"02\", ...])")
    keys = [k[2:] for k in fs.root().keys() if k.startswith("K_")]
    names = []
    for i in range(node.size()):
        item = node.at(i)
        if item.isString():
            name = item.string()
        elif item.isInt() or item.isReal():
            number = item.real()
            matches = [k for k in keys if k.lstrip("-").isdigit() and int(k) == number]
            if len(matches) != 1:
                raise InputError(f"{path}: names[{i}] is the number {number:g}, which matches "
                                 f"{'no' if not matches else 'several'} K_<name> keys (expected quoted names)")
            name = matches[0]
        else:
            raise InputError(f"{path}: names[{i}]: expected a camera name (a string)")
        if name in names:
            raise InputError(f"{path}: names lists camera {name!r} twice (expected each camera once)")
        names.append(name)
    return names


def read_easymocap(folder: str | Path, size: tuple[int, int] = (1024, 1024)) -> dict[str, PinholeCamera]:
    """EasyMocap ``intri.yml`` + ``extri.yml`` (OpenCV FileStorage YAML, ``T`` in metres)
    in ``folder`` → cameras by name. The files carry no image size: ``size`` gives it.
    Errors name the file, the camera and the missing or bad key."""
    import cv2

    folder = Path(folder)
    files: dict = {}
    try:
        for name in ("intri.yml", "extri.yml"):
            p = folder / name
            if not p.is_file():
                raise InputError(f"{p} does not exist; expected EasyMocap's intri.yml and extri.yml in {folder}")
            try:
                fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
            except cv2.error as exc:
                raise InputError(f"{p}: not an OpenCV YAML file ({str(exc).strip().splitlines()[-1]})") from None
            if not fs.isOpened():
                raise InputError(f"{p}: not an OpenCV YAML file")
            files[name] = fs
        intri, extri = files["intri.yml"], files["extri.yml"]
        cams = {}
        for n in _easymocap_names(folder / "intri.yml", intri):
            def matrix(fs, file: str, key: str):
                try:
                    return fs.getNode(key).mat()
                except cv2.error:
                    raise InputError(f"{folder / file}: camera {n!r}: {key}: expected an OpenCV matrix "
                                     "(!!opencv-matrix with rows, cols and data)") from None

            K, dist = matrix(intri, "intri.yml", f"K_{n}"), matrix(intri, "intri.yml", f"dist_{n}")
            R = matrix(extri, "extri.yml", f"Rot_{n}")
            if R is None:
                rvec = matrix(extri, "extri.yml", f"R_{n}")
                R = cv2.Rodrigues(rvec.astype(np.float64))[0] if rvec is not None and rvec.size == 3 else None
            T = matrix(extri, "extri.yml", f"T_{n}")
            missing = [f"{file} {key}" for file, key, value in (("intri.yml", f"K_{n}", K),
                       ("extri.yml", f"Rot_{n} or R_{n} (3 numbers)", R), ("extri.yml", f"T_{n}", T)) if value is None]
            if missing:
                raise InputError(f"{folder}: camera {n!r} lacks {', '.join(missing)}")
            if T.size != 3:
                raise InputError(f"{folder / 'extri.yml'}: camera {n!r}: T_{n}: expected 3 numbers (metres), "
                                 f"got shape {T.shape}")
            try:
                cams[n] = PinholeCamera(K, R, T.reshape(3), size[0], size[1], np.zeros(5) if dist is None else dist)
            except InputError as exc:
                raise InputError(f"{folder}: camera {n!r}: {exc}") from None
        return cams
    finally:
        for fs in files.values():
            fs.release()


def write_easymocap(folder: str | Path, cameras: dict[str, PinholeCamera], *, force: bool = False) -> None:
    """Write ``intri.yml`` and ``extri.yml`` for ``cameras`` (by name) into ``folder``."""
    import cv2

    from .io import atomic_output

    folder = Path(folder)
    for fname in ("intri.yml", "extri.yml"):
        with atomic_output(folder / fname, force=force, suffixes=(".yml",)) as tmp:
            fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE)
            fs.startWriteStruct("names", cv2.FileNode_SEQ)
            for n in cameras:
                fs.write("", n)
            fs.endWriteStruct()
            for n, c in cameras.items():
                if fname == "intri.yml":
                    fs.write(f"K_{n}", c.K)
                    fs.write(f"dist_{n}", c.D.reshape(1, 5))
                else:
                    fs.write(f"R_{n}", cv2.Rodrigues(c.R)[0])
                    fs.write(f"Rot_{n}", c.R)
                    fs.write(f"T_{n}", c.t.reshape(3, 1))
            fs.release()

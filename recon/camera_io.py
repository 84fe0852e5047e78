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

import pickle
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .camera import PinholeCamera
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
            _, _, dtype = read_header(fh)
        except ValueError as exc:
            raise InputError(f"{path}: expected a .npy file, found no valid header ({exc})") from exc
        if not dtype.hasobject:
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


def read_zju_annots(path: str | Path) -> tuple[list[PinholeCamera], list[list[str]], tuple[int, int] | None]:
    """ZJU-MoCap ``annots.npy`` → (cameras with ``t`` in metres, image paths per frame
    and camera, image size if stored).

    ZJU files carry no image size; pass cameras through :meth:`with_size` or give the
    size stored by :func:`write_zju_annots` (key ``"size"``); (1024, 1024) is ZJU's."""
    data = safe_load_npy(path)
    if not isinstance(data, dict) or "cams" not in data:
        raise InputError(f"{path}: expected a dict with 'cams' (ZJU-MoCap annots.npy), got {type(data).__name__}")
    cams = data["cams"]
    try:
        K, D, R, T = (list(cams[k]) for k in ("K", "D", "R", "T"))
    except KeyError as exc:
        raise InputError(f"{path}: 'cams' lacks {exc.args[0]!r}; expected K, D, R and T") from exc
    if not (len(K) == len(D) == len(R) == len(T)):
        raise InputError(f"{path}: K, D, R and T list different numbers of cameras")
    size = tuple(int(v) for v in data["size"]) if "size" in data else (1024, 1024)
    cameras = [
        PinholeCamera(np.asarray(k), np.asarray(r), np.asarray(t, np.float64).reshape(3) / 1000.0, size[0], size[1], np.asarray(d))
        for k, d, r, t in zip(K, D, R, T)
    ]
    ims = [list(frame["ims"]) for frame in data.get("ims", [])]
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


def read_easymocap(folder: str | Path, size: tuple[int, int] = (1024, 1024)) -> dict[str, PinholeCamera]:
    """EasyMocap ``intri.yml`` + ``extri.yml`` (OpenCV FileStorage YAML, ``T`` in metres)
    in ``folder`` → cameras by name. The files carry no image size: ``size`` gives it."""
    import cv2

    folder = Path(folder)
    files = {}
    for name in ("intri.yml", "extri.yml"):
        p = folder / name
        if not p.is_file():
            raise InputError(f"{p} does not exist; expected EasyMocap's intri.yml and extri.yml in {folder}")
        fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
        if not fs.isOpened():
            raise InputError(f"{p}: not an OpenCV YAML file")
        files[name] = fs
    intri, extri = files["intri.yml"], files["extri.yml"]
    names_node = intri.getNode("names")
    names = [names_node.at(i).string() for i in range(names_node.size())]
    if not names:
        raise InputError(f"{folder / 'intri.yml'}: no 'names' list of cameras")
    cams = {}
    for n in names:
        K, dist = intri.getNode(f"K_{n}").mat(), intri.getNode(f"dist_{n}").mat()
        R = extri.getNode(f"Rot_{n}").mat()
        if R is None:
            rvec = extri.getNode(f"R_{n}").mat()
            R = cv2.Rodrigues(rvec)[0] if rvec is not None else None
        T = extri.getNode(f"T_{n}").mat()
        if K is None or R is None or T is None:
            raise InputError(f"{folder}: camera {n!r} lacks K_{n}, R_{n}/Rot_{n} or T_{n}")
        cams[n] = PinholeCamera(K, R, T.reshape(3), size[0], size[1], np.zeros(5) if dist is None else dist)
    for fs in files.values():
        fs.release()
    return cams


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

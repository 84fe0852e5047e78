"""ZJU-MoCap and EasyMocap camera files: round trips, units, and the restricted unpickler."""

import pickle

import numpy as np
import pytest

from recon.camera import ring_rig
from recon.camera_io import read_easymocap, read_zju_annots, safe_load_npy, write_easymocap, write_zju_annots
from recon.errors import InputError, OutputExistsError


def _cams():
    cams = ring_rig(4, radius=3.0, width=640, image_height=480)
    cams[1].D = np.array([-0.1, 0.02, 0.001, 0.0, 0.003])
    return cams


def test_zju_round_trip_and_millimetres(tmp_path):
    cams = _cams()
    ims = [[f"Camera_B{c + 1}/{f:06d}.jpg" for c in range(4)] for f in range(3)]
    path = write_zju_annots(tmp_path / "annots.npy", cams, ims)
    raw = np.load(path, allow_pickle=True).item()  # the file is what ZJU readers expect
    np.testing.assert_allclose(np.asarray(raw["cams"]["T"][0]).ravel(), cams[0].t * 1000)
    back, back_ims, size = read_zju_annots(path)
    assert back_ims == ims and size == (640, 480)
    for a, b in zip(cams, back):
        np.testing.assert_allclose(b.t, a.t, atol=1e-12)  # metres again
        np.testing.assert_allclose(b.K, a.K)
        np.testing.assert_allclose(b.D, a.D)
    with pytest.raises(OutputExistsError):
        write_zju_annots(path, cams, ims)


def test_zju_file_without_size_uses_zju_default(tmp_path):
    c = _cams()[0]
    data = {"cams": {"K": [c.K], "D": [np.zeros((5, 1))], "R": [c.R], "T": [c.t.reshape(3, 1) * 1000]}, "ims": []}
    np.save(tmp_path / "annots.npy", np.array(data, dtype=object), allow_pickle=True)
    cams, ims, size = read_zju_annots(tmp_path / "annots.npy")
    assert size is None and (cams[0].width, cams[0].height) == (1024, 1024)


class _Evil:
    def __reduce__(self):
        import os

        return (os.system, ("echo pwned > /tmp/recon_pwned",))


def test_crafted_npy_cannot_run_code(tmp_path):
    path = tmp_path / "annots.npy"
    np.save(path, np.array({"cams": _Evil()}, dtype=object), allow_pickle=True)
    with pytest.raises(InputError, match="refused to unpickle.*posix.system|refused to unpickle.*os.system"):
        safe_load_npy(path)
    with pytest.raises(InputError, match="refused to unpickle"):
        read_zju_annots(path)


def test_crafted_pickle_with_builtins_eval_is_refused(tmp_path):
    payload = pickle.dumps(np.array([eval], dtype=object))  # references builtins.eval
    path = tmp_path / "x.npy"
    header = {"descr": "|O", "fortran_order": False, "shape": (1,)}
    with open(path, "wb") as fh:
        np.lib.format.write_array_header_1_0(fh, header)
        fh.write(payload)
    with pytest.raises(InputError, match="refusing to load builtins.eval"):
        safe_load_npy(path)


def test_plain_arrays_and_bad_files(tmp_path):
    np.save(tmp_path / "v.npy", np.arange(6.0).reshape(2, 3))
    np.testing.assert_array_equal(safe_load_npy(tmp_path / "v.npy"), np.arange(6.0).reshape(2, 3))
    (tmp_path / "bad.npy").write_bytes(b"hello")
    with pytest.raises(InputError, match="expected a .npy file"):
        safe_load_npy(tmp_path / "bad.npy")
    with pytest.raises(InputError, match="does not exist"):
        safe_load_npy(tmp_path / "none.npy")


def test_easymocap_round_trip_metres(tmp_path):
    cams = {f"{k:02d}": c for k, c in enumerate(_cams())}
    write_easymocap(tmp_path, cams)
    assert "T_00" in (tmp_path / "extri.yml").read_text()
    back = read_easymocap(tmp_path, size=(640, 480))
    assert list(back) == list(cams)
    for n in cams:
        np.testing.assert_allclose(back[n].t, cams[n].t, atol=1e-9)
        np.testing.assert_allclose(back[n].R, cams[n].R, atol=1e-9)
        np.testing.assert_allclose(back[n].K, cams[n].K)
        np.testing.assert_allclose(back[n].D, cams[n].D)
    with pytest.raises(InputError, match="intri.yml"):
        read_easymocap(tmp_path / "missing")

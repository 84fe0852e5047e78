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


def _zju_dict():
    c = _cams()[0]
    return {"cams": {"K": [c.K], "D": [np.zeros((5, 1))], "R": [c.R], "T": [c.t.reshape(3, 1) * 1000]},
            "ims": [{"ims": ["Camera_B1/000000.jpg"]}]}


@pytest.mark.parametrize("change, message", [
    (lambda d: d.update(cams=[1, 2]), r"'cams': expected a dict of K, D, R and T lists, got list"),
    (lambda d: d["cams"].update(K=[np.array([["a"] * 3] * 3)]), r"camera 0: camera K: expected numbers of shape \(3, 3\)"),
    (lambda d: d["cams"].update(K=[5.0]), r"camera 0: camera K: expected shape \(3, 3\), got \(\)"),
    (lambda d: d["cams"].update(K=5.0), r"'cams'\['K'\]: expected a list with one entry per camera, got float"),
    (lambda d: d["cams"].update(T=[np.zeros(2)]), r"camera 0: camera T: expected 3 numbers \(millimetres\), got shape \(2,\)"),
    (lambda d: d["cams"].update(D=[None]), r"camera 0: camera D: expected 4, 5 or 8 numbers"),
    (lambda d: d.update(ims=[1, 2]), r"'ims'\[0\]: expected a dict with 'ims'.*got int"),
    (lambda d: d.update(ims=[{"ims": ["a.jpg"]}, {"paths": []}]), r"'ims'\[1\]: expected a dict with 'ims'.*without ims"),
    (lambda d: d.update(ims=[{"ims": [1, 2]}]), r"'ims'\[0\]\['ims'\]: expected a list of image paths"),
    (lambda d: d.update(cams={"K": [], "D": [], "R": [], "T": []}), r"'cams' lists no cameras"),
    (lambda d: d.update(size="big"), r"'size': expected \[width, height\]"),
])
def test_wrongly_structured_zju_annots_are_named(tmp_path, change, message):
    data = _zju_dict()
    change(data)
    np.save(tmp_path / "annots.npy", np.array(data, dtype=object), allow_pickle=True)
    with pytest.raises(InputError, match=rf"annots.npy: {message}"):
        read_zju_annots(tmp_path / "annots.npy")


def test_npy_header_claiming_a_huge_array_is_refused_unallocated(tmp_path):
    path = tmp_path / "huge.npy"
    with open(path, "wb") as fh:
        np.lib.format.write_array_header_1_0(fh, {"descr": "<f8", "fortran_order": False, "shape": (10**6, 10**6)})
        fh.write(b"\0" * 64)
    with pytest.raises(InputError, match=r"huge.npy: its header claims an array of shape \(1000000, 1000000\) "
                                         r"\(8,000,000,000,000 bytes\) but the file holds 64 bytes"):
        safe_load_npy(path)
    with pytest.raises(InputError, match="huge.npy: its header claims"):
        read_zju_annots(path)


def test_easymocap_files_with_odd_names_and_keys_are_named(tmp_path):
    cams = {f"{k:02d}": c for k, c in enumerate(_cams()[:2])}
    write_easymocap(tmp_path, cams)
    intri = tmp_path / "intri.yml"
    text = intri.read_text()
    # unquoted numeric names, as hand-written files have them: matched back to K_00, K_01
    intri.write_text(text.replace('"00"', "00").replace('"01"', "01"))
    assert list(read_easymocap(tmp_path, size=(640, 480))) == ["00", "01"]
    intri.write_text(text.replace('"01"', '"00"'))
    with pytest.raises(InputError, match="names lists camera '00' twice"):
        read_easymocap(tmp_path)
    intri.write_text(text.replace("K_01", "Kx_01"))
    with pytest.raises(InputError, match=r"camera '01' lacks intri.yml K_01"):
        read_easymocap(tmp_path)
    extri = tmp_path / "extri.yml"
    intri.write_text(text)
    good = extri.read_text()
    extri.write_text(good.replace("Rot_01", "Rotx_01").replace("R_01", "Rx_01"))
    with pytest.raises(InputError, match=r"camera '01' lacks extri.yml Rot_01 or R_01"):
        read_easymocap(tmp_path)
    extri.write_text(good)
    intri.write_text(_negate_first_focal_length(text))
    with pytest.raises(InputError, match=r"camera '00': camera K: expected positive focal lengths"):
        read_easymocap(tmp_path)
    intri.write_text(text.replace("K_01", "K_01: 3\nunused"))
    with pytest.raises(InputError, match=r"intri.yml: camera '01': K_01: expected an OpenCV matrix"):
        read_easymocap(tmp_path)


def _negate_first_focal_length(text: str) -> str:
    """intri.yml with camera 00's K[0, 0] negated."""
    head, rest = text.split("K_00", 1)
    start = rest.index("data: [") + len("data: [")
    return head + "K_00" + rest[:start] + "-" + rest[start:].lstrip()

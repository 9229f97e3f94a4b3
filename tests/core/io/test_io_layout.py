"""Safe readers and small helpers of core.io.layout / pixels / cameras."""

import os

import numpy as np
import pytest

from d3human_addon.core.errors import InputError
from d3human_addon.core.io import layout as L
from d3human_addon.core.io.cameras import check_rigid, intrinsics_from_fov
from d3human_addon.core.io.pixels import labels_from_binary, to_binary, to_rgb8


def test_resolve_inside_refuses_escapes(tmp_path):
    (tmp_path / "a").mkdir()
    assert L.resolve_inside(tmp_path, "a/b.png") == (tmp_path / "a" / "b.png").resolve()
    for bad in ("../x", "a/../../x", "/etc/passwd", ""):
        with pytest.raises(InputError):
            L.resolve_inside(tmp_path, bad)
    os.symlink(tmp_path.parent, tmp_path / "up")
    with pytest.raises(InputError, match="outside"):
        L.resolve_inside(tmp_path, "up/secret")


def test_load_npz_refuses_pickles_and_non_archives(tmp_path):
    np.savez(tmp_path / "obj.npz", a=np.array([{"x": 1}], dtype=object))
    with pytest.raises(InputError, match="Python objects"):
        L.load_npz(tmp_path / "obj.npz")
    np.save(tmp_path / "plain.npy", np.zeros(3))
    os.replace(tmp_path / "plain.npy", tmp_path / "plain.npz")
    with pytest.raises(InputError, match="npz"):
        L.load_npz(tmp_path / "plain.npz")
    with pytest.raises(InputError, match="not found"):
        L.load_npz(tmp_path / "missing.npz")


def test_png_claiming_huge_size_is_refused_before_decoding(tmp_path):
    import struct
    import zlib
    ihdr = struct.pack(">IIBBBBB", 60000, 60000, 8, 2, 0, 0, 0)
    chunk = b"IHDR" + ihdr
    png = b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + chunk + struct.pack(
        ">I", zlib.crc32(chunk))
    (tmp_path / "bomb.png").write_bytes(png)
    with pytest.raises(InputError, match="60000x60000"):
        L.read_image(tmp_path / "bomb.png")


def test_read_json_refuses_deep_nesting_and_bad_utf8(tmp_path):
    (tmp_path / "deep.json").write_text("[" * 100000 + "]" * 100000)
    with pytest.raises(InputError):
        L.read_json(tmp_path / "deep.json")
    (tmp_path / "bad.json").write_bytes(b"\xff\xfe{")
    with pytest.raises(InputError, match="not valid JSON"):
        L.read_json(tmp_path / "bad.json")


def test_pixel_conversions():
    grey16 = np.full((2, 3), 65535, np.uint16)
    assert to_rgb8(grey16).shape == (2, 3, 3) and to_rgb8(grey16).max() == 255
    bgra = np.zeros((2, 2, 4), np.uint8)
    bgra[..., 0] = 255  # blue
    assert to_rgb8(bgra)[0, 0].tolist() == [0, 0, 255]
    rgba_mask = np.zeros((2, 2, 4), np.uint8)
    rgba_mask[0, 0, 3] = 255
    assert to_binary(rgba_mask).tolist() == [[True, False], [False, False]]
    empty = np.zeros((4, 4), bool)
    person = np.ones((4, 4), bool)
    assert (labels_from_binary(person, empty, empty) == 1).all()  # nothing claimed: body


def test_fov_and_rigid_checks():
    K = intrinsics_from_fov(200, 100, 90.0)
    assert K[0, 0] == pytest.approx(100.0) and K[1, 1] == K[0, 0]
    with pytest.raises(InputError):
        intrinsics_from_fov(10, 10, 180.0)
    assert check_rigid(np.eye(4)) == []
    assert check_rigid(np.full((4, 4), np.nan))

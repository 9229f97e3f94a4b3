"""Randomly corrupted copies of a valid folder never crash the validator or the loader.

Each copy either validates (and then loads and reads every frame) or is refused with an
InputError / a report naming files; no other exception escapes.
"""

import json
import os
import shutil

import cv2
import numpy as np
import pytest

from d3human_addon import cli
from d3human_addon.core.errors import InputError
from d3human_addon.core.io.sequence import load_sequence, validate
from tests.core.io.io_testkit import make_sequence, motion

CASES = 120
WEIRD_VALUES = [None, -1, 0, 0.5, "x", "", [], {}, True, [[1, 2], [3]], 2 ** 70, 1e308,
                float("nan"), float("inf"), [[[[[[[[1]]]]]]]], "anny", [[1, 0, 0]] * 3,
                {"K": 1}, list(range(16))]


def _files(root):
    return sorted(p for p in root.rglob("*") if p.is_file())  # dangling links excluded


def _random_array(rng):
    choice = rng.integers(7)
    shape = tuple(int(s) for s in rng.integers(0, 5, size=rng.integers(0, 4)))
    if choice == 0:
        return np.array(["a", "bc"])
    if choice == 1:
        return np.zeros(shape, bool)
    if choice == 2:
        return np.full(shape, np.nan, np.float32)
    if choice == 3:
        return np.zeros(shape, np.complex64)
    if choice == 4:
        return np.array([None, 1], dtype=object)
    if choice == 5:
        return np.array("smpl")
    return rng.normal(size=shape).astype(np.float32)


def _corrupt(root, rng):
    try:
        _corrupt_once(root, rng)
    except OSError:
        pass  # an earlier corruption made this one impossible (a folder where a file was)


def _corrupt_once(root, rng):
    files = _files(root)
    target = files[rng.integers(len(files))]
    op = rng.integers(12)
    if op == 0:
        target.unlink()
    elif op == 1:
        data = target.read_bytes()
        target.write_bytes(data[:rng.integers(0, max(1, len(data)))])
    elif op == 2:
        data = bytearray(target.read_bytes())
        for _ in range(rng.integers(1, 20)):
            if data:
                data[rng.integers(len(data))] = rng.integers(256)
        target.write_bytes(bytes(data))
    elif op == 3:
        target.unlink()
        target.mkdir()
    elif op == 4:
        folder = root / ["images", "masks", "normals"][rng.integers(3)]
        shutil.rmtree(folder, ignore_errors=True)
        folder.write_text("not a folder")
    elif op == 5:
        name = ["sequence.json", "camera.json"][rng.integers(2)]
        try:
            obj = json.loads((root / name).read_text())
        except Exception:
            obj = {}
        if not isinstance(obj, dict):
            obj = {}
        key = list(obj)[rng.integers(len(obj))] if obj and rng.random() < 0.8 else "frames"
        obj[key] = WEIRD_VALUES[rng.integers(len(WEIRD_VALUES))]
        (root / name).write_text(json.dumps(obj))
    elif op == 6:
        try:
            with np.load(root / "motion.npz", allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}
        except Exception:
            arrays = dict(motion("anny", 6))
        key = list(arrays)[rng.integers(len(arrays))]
        arrays[key] = _random_array(rng)
        np.savez(root / "motion.npz", **arrays)
    elif op == 7:
        shape = (int(rng.integers(1, 70)), int(rng.integers(1, 70)))
        channels = int(rng.choice([1, 2, 3, 4]))
        dtype = np.uint16 if rng.random() < 0.3 else np.uint8
        image = rng.integers(0, np.iinfo(dtype).max, shape + (channels,), dtype=dtype)
        ok, buf = cv2.imencode(".png", image if channels != 2 else image[:, :, 0])
        target.write_bytes(buf.tobytes())
    elif op == 8:
        new = target.with_name(["000042.png", "abc.png", "00001.png"][rng.integers(3)])
        if target.suffix == ".png" and not new.exists():
            target.rename(new)
    elif op == 9:
        target.unlink()
        os.symlink(target.name + ".missing", target)  # dangling symlink
    elif op == 10:
        target.write_bytes(rng.integers(0, 256, rng.integers(0, 300), dtype=np.uint8).tobytes())
    else:  # right size, other channel count or bit depth: valid with a warning for images
        channels = int(rng.choice([1, 3, 4]))
        dtype = np.uint16 if rng.random() < 0.5 else np.uint8
        image = rng.integers(0, 3, (48, 64, channels), dtype=dtype)
        image[10:30, 20:40] = 1
        ok, buf = cv2.imencode(".png", image)
        if target.suffix == ".png":
            target.write_bytes(buf.tobytes())


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    return make_sequence(tmp_path_factory.mktemp("fuzz") / "seq")


def test_random_corruptions_never_crash(template, tmp_path, capsys):
    rng = np.random.default_rng(2024)
    outcomes = {"valid": 0, "invalid": 0}
    for case in range(CASES):
        root = shutil.copytree(template, tmp_path / f"case{case}", symlinks=True)
        for _ in range(rng.integers(1, 4)):
            if _files(root):
                _corrupt(root, rng)
        report = validate(root)  # must not raise
        assert all(p.file is not None and p.message for p in report.problems)
        json.dumps(report.to_dict())
        if report.ok:
            outcomes["valid"] += 1
            seq = load_sequence(root)
            for frame in seq:
                assert frame.image.shape == (seq.height, seq.width, 3)
            seq.motion  # noqa: B018 - loads
        else:
            outcomes["invalid"] += 1
            with pytest.raises(InputError):
                load_sequence(root)
        assert cli.main(["validate", str(root), "--json"]) == (0 if report.ok else 1)
        shutil.rmtree(root)
    capsys.readouterr()
    assert outcomes["invalid"] > CASES // 2

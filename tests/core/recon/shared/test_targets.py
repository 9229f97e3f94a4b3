"""FrameTargets holds the frames compact and decodes the frames asked for to the float forms
that the loader made before (the reference below), within the quantisation."""

import dataclasses

import cv2
import numpy as np
import pytest
import torch

from d3human_addon.core.io.layout import LABEL_BACKGROUND
from d3human_addon.core.io.pixels import resize_labels, resize_normals, resize_rgb
from d3human_addon.core.io.sequence import load_sequence
from d3human_addon.core.recon.detail.stage import person_crop
from d3human_addon.core.recon.shared.targets import encode_person, load_targets, working_size
from tests.core.io.io_testkit import FRAMES, HEIGHT, WIDTH, make_sequence, write_png


def float_targets(seq, resolution):
    """The uncompressed forms, frame by frame as the loader computes them before encoding."""
    size = working_size(seq.width, seq.height, resolution)
    out = {"image": [], "person": [], "labels": [], "normals": [], "normal_valid": []}
    for i in range(seq.frames):
        mask = seq.mask(i)
        out["image"].append(resize_rgb(seq.image(i), size).astype(np.float32) / 255.0)
        cover = (mask != LABEL_BACKGROUND).astype(np.float32)
        if (mask.shape[1], mask.shape[0]) != size:
            cover = cv2.resize(cover, size, interpolation=cv2.INTER_AREA)
        out["person"].append(cover)
        out["labels"].append(resize_labels(mask, size).astype(np.int64))
        unit = seq.normals(i)
        unit, ok = resize_normals(unit, np.linalg.norm(unit, axis=2) > 0.5, size)
        out["normals"].append(unit)
        out["normal_valid"].append(ok)
    return {k: torch.from_numpy(np.stack(v)) for k, v in out.items()}


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    root = make_sequence(tmp_path_factory.mktemp("targets") / "seq")
    # A background corner without normals (black decodes to an invalid length) on frame 0.
    normal = cv2.imread(str(root / "normals" / "000000.png"))
    normal[:10, :12] = 0
    write_png(root / "normals" / "000000.png", normal)
    return load_sequence(root)


def stored_bytes(targets) -> int:
    tensors = [getattr(targets, f.name) for f in dataclasses.fields(targets)]
    return sum(x.nbytes for x in tensors if isinstance(x, torch.Tensor))


@pytest.mark.parametrize("resolution", [WIDTH, 40])
def test_decoded_targets_match_the_float_forms(sequence, resolution):
    t = load_targets(sequence, resolution)
    ref = float_targets(sequence, resolution)
    every = torch.arange(t.frames)
    assert t.size == tuple(ref["person"].shape[1:]) and t.frames == FRAMES
    image = t.image(every)
    assert image.dtype == torch.float32 and torch.equal(image, ref["image"])
    person = t.person(every)
    assert person.dtype == torch.float32
    assert (person - ref["person"]).abs().max() <= 0.5 / 255 + 1e-7
    # The 1/2 threshold the losses and masks use is kept exactly.
    assert torch.equal(person > 0.5, ref["person"] > 0.5)
    assert torch.equal(t.person_mask(every), ref["person"] > 0.5)
    labels = t.labels(every)
    assert labels.dtype == torch.int64 and torch.equal(labels, ref["labels"])
    valid = t.normal_valid(every)
    assert torch.equal(valid, ref["normal_valid"]) and not bool(valid[0, 2, 2])
    normals = t.normals(every)
    assert normals.dtype == torch.float32
    assert (normals - ref["normals"]).abs().max() < 0.01
    assert torch.all(normals[~valid] == 0)
    cos = (normals[valid] * ref["normals"][valid]).sum(-1).clamp(-1, 1)
    assert torch.rad2deg(torch.arccos(cos)).max() < 0.5
    assert torch.equal(t.person_union(), (ref["person"] > 0).any(0))


def test_frames_are_held_in_under_ten_bytes_per_pixel(sequence, tmp_path):
    t = load_targets(sequence, 40)
    H, W = t.size
    per_pixel = stored_bytes(t) / (t.frames * H * W)
    assert per_pixel == 9
    bare = load_targets(load_sequence(make_sequence(tmp_path / "bare", normals=False)), 40)
    assert not bare.has_normals and bare.normals(0) is None and bare.normal_valid(0) is None
    assert stored_bytes(bare) / (bare.frames * H * W) == 5


def test_batch_decodes_only_the_frames_asked_for(sequence):
    t = load_targets(sequence, 40)
    H, W = t.size
    frames = torch.tensor([4, 1])
    b = t.batch(frames)
    shapes = {"image": (2, H, W, 3), "person": (2, H, W), "labels": (2, H, W),
              "normals": (2, H, W, 3), "normal_valid": (2, H, W)}
    assert {k: tuple(v.shape) for k, v in b.items()} == shapes
    dtypes = {"image": torch.float32, "person": torch.float32, "labels": torch.int64,
              "normals": torch.float32, "normal_valid": torch.bool}
    assert {k: v.dtype for k, v in b.items()} == dtypes
    every = torch.arange(t.frames)
    for key, decode in [("image", t.image), ("person", t.person), ("labels", t.labels),
                        ("normals", t.normals), ("normal_valid", t.normal_valid)]:
        assert torch.equal(b[key], decode(every)[frames])
    assert torch.equal(t.normals(1), b["normals"][1])  # an int: one frame, no batch axis


def test_encode_person_keeps_the_half_threshold():
    cover = np.linspace(0, 1, 100001, dtype=np.float32)
    k = encode_person(cover)
    assert np.abs(k / 255.0 - cover).max() <= 0.5 / 255 + 1e-7
    assert np.array_equal(k / 255.0 > 0.5, cover > 0.5)
    assert encode_person(np.array([0.5]))[0] == 127 and encode_person(np.array([1.0]))[0] == 255


def test_person_crop_is_the_box_of_the_union(sequence):
    t = load_targets(sequence, WIDTH)
    union = t.person_union()
    rows, cols = person_crop(union, 2)
    ys, xs = torch.nonzero(union, as_tuple=True)
    assert rows == slice(max(int(ys.min()) - 2, 0), min(int(ys.max()) + 3, HEIGHT))
    assert cols == slice(max(int(xs.min()) - 2, 0), min(int(xs.max()) + 3, WIDTH))
    assert person_crop(torch.zeros(4, 5, dtype=torch.bool), 2) == (slice(0, 4), slice(0, 5))

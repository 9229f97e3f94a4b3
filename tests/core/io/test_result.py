"""The result-folder reader: one error policy (InputError naming the file), no body model
needed, and a sequence reference that moves with the folders but never leaves their parent."""

import json
import shutil
from importlib.metadata import version

import numpy as np
import pytest

from d3human_addon.core.errors import InputError
from d3human_addon.core.io.atomic import save_npz
from d3human_addon.core.io.ply import write_ply
from d3human_addon.core.io.result import (load_result, read_info, sequence_of,
                                          sequence_reference, update_info, write_bones)
from d3human_addon.core.version import __version__

from .io_testkit import make_sequence

BONES = ["root", "spine", "head"]


def make_result(root, frames=3, sequence=None):
    """A minimal SMPL-family result folder (no model file exists anywhere)."""
    folder = root / "result"
    tet = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], np.float32)
    faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], np.int32)
    write_ply(folder / "template" / "cloth.ply", tet, faces[:2])
    write_ply(folder / "template" / "body.ply", tet, faces)
    weights = np.tile(np.array([[0.5, 0.5, 0.0]], np.float32), (4, 1))
    save_npz(folder / "skin.npz", bone_names=np.asarray(BONES, np.str_),
             parents=np.array([-1, 0, 1], np.int32), rest_joints=np.zeros((3, 3), np.float32),
             cloth_weights=weights, body_weights=weights)
    save_npz(folder / "motion.npz", body_model=np.array("smpl"),
             betas=np.arange(10, dtype=np.float32), poses=np.zeros((frames, 9), np.float32),
             trans=np.zeros((frames, 3), np.float32))
    transforms = np.tile(np.eye(4), (frames, 3, 1, 1))
    transforms[:, 0, 2, 3] = np.arange(frames)          # the root rises 1 m a frame
    write_bones(folder, transforms)
    update_info(folder, {"body_model": "smpl", "frames": frames,
                         **({"sequence": sequence_reference(folder, sequence)} if sequence
                            else {})},
                stage="template", config={"resolution": 64})
    return folder


def test_reads_an_smpl_result_without_its_model_file(tmp_path):
    result = load_result(make_result(tmp_path))
    assert result.body_model == "smpl" and result.bone_names == BONES
    assert result.frames == 3 and result.bone_transforms[2, 0, 2, 3] == 2.0
    np.testing.assert_array_equal(result.shape, np.arange(10))
    assert result.template_settings == {"resolution": 64}
    assert result.sequence is None and result.K is None


def test_the_sequence_is_stored_relative_and_moves_with_the_result(tmp_path):
    seq = make_sequence(tmp_path / "shot" / "seq", frames=3)
    folder = make_result(tmp_path / "shot", sequence=seq)
    assert read_info(folder)["sequence"] == "../seq"
    moved = tmp_path / "elsewhere"
    shutil.copytree(tmp_path / "shot", moved)
    shutil.rmtree(tmp_path / "shot")
    result = load_result(moved / "result")
    assert result.sequence == (moved / "seq").resolve()
    assert result.K.shape == (3, 3, 3) and result.width > 0


def test_a_sequence_outside_the_shared_parent_stays_absolute(tmp_path):
    seq = make_sequence(tmp_path / "a" / "seq", frames=3)
    folder = make_result(tmp_path / "b" / "deep", sequence=seq)
    assert read_info(folder)["sequence"] == str(seq.resolve())
    assert load_result(folder).sequence == seq.resolve()


def test_a_relative_path_cannot_leave_the_result_folders_parent(tmp_path):
    make_sequence(tmp_path / "secret" / "seq", frames=3)
    folder = make_result(tmp_path / "shot" / "inner")
    info = read_info(folder)
    info["sequence"] = "../../../secret/seq"
    (folder / "result.json").write_text(json.dumps(info))
    with pytest.raises(InputError, match="result.json: 'sequence' .* points outside"):
        sequence_of(folder, info)


@pytest.mark.parametrize("damage, match", [
    (lambda f: (f / "result.json").unlink(), "result.json: not found"),
    (lambda f: (f / "result.json").write_text("{nope"), "result.json"),
    (lambda f: (f / "result.json").write_text('{"format": "other"}'), "not a d3human result"),
    (lambda f: (f / "bones.npz").unlink(), "bones.npz: not found"),
    (lambda f: save_npz(f / "bones.npz", bone_transforms=np.zeros((3, 2, 4, 4))), "bones.npz"),
    (lambda f: (f / "skin.npz").unlink(), "skin.npz"),
    (lambda f: (f / "template" / "body.ply").unlink(), "body.ply"),
    (lambda f: update_info(f, {"config": None}), "no stage-1 settings"),
    (lambda f: save_npz(f / "skin.npz", **dict(np.load(f / "skin.npz"),
                                                  bone_names=np.array("root"))), "skin.npz"),
])
def test_every_damaged_file_is_named(tmp_path, damage, match):
    folder = make_result(tmp_path)
    damage(folder)
    with pytest.raises(InputError, match=match):
        load_result(folder)


def test_a_damaged_stage_entry_is_replaced_when_written(tmp_path):
    folder = make_result(tmp_path)
    update_info(folder, {"timings": [1, 2]})
    info = update_info(folder, {}, stage="template", timings={"total_s": 1.0})
    assert info["timings"] == {"template": {"total_s": 1.0}}


def test_one_version_source():
    """The installed metadata (pyproject.toml's dynamic version) is the manifest's."""
    assert version("d3human") == __version__

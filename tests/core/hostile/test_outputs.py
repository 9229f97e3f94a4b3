"""Output folders and stage records under hostile conditions: --overwrite aimed at someone's
folder, an unusual umask, a result folder left by another run, a damaged checkpoint, and a
result.json that points at a sequence claiming a billion frames."""

import json
import os
import stat
from pathlib import Path

import numpy as np
import pytest
import torch

from d3human_addon import cli
from d3human_addon.core.errors import InputError
from d3human_addon.core.io import layout as L
from d3human_addon.core.io.atomic import SEQUENCE_PARTS, atomic_dir, save_npz, write_json
from d3human_addon.core.io.ply import write_ply
from d3human_addon.core.io.result import load_result, sequence_reference, update_info
from d3human_addon.core.io.sequence import Sequence, fingerprint
from d3human_addon.core.recon.job import Job
from d3human_addon.core.recon.records import RunIdentity
from d3human_addon.core.recon.request import ReconstructRequest, make_job
from d3human_addon.core.recon.template.settings import load_settings
from tests.core.io.io_testkit import make_sequence, rgb_frame, write_png


def user_folder(root: Path) -> Path:
    folder = root / "thesis"
    folder.mkdir(parents=True)
    (folder / "chapter1.tex").write_text("months of work\n")
    return folder


def assert_untouched(folder: Path) -> None:
    assert (folder / "chapter1.tex").read_text() == "months of work\n"
    assert not [p for p in folder.parent.iterdir() if p.name.startswith(".")], \
        "a temporary folder was left behind"


# --overwrite replaces only d3human's folders ----------------------------------------------

def test_atomic_dir_refuses_to_replace_a_folder_it_did_not_write(tmp_path):
    folder = user_folder(tmp_path)
    with pytest.raises(InputError) as info:
        with atomic_dir(folder, overwrite=True) as tmp:
            (tmp / "sequence.json").write_text("{}")
    assert str(folder) in str(info.value) and "did not write" in str(info.value)
    assert_untouched(folder)


def test_a_foreign_sequence_json_does_not_make_a_folder_ours(tmp_path):
    folder = user_folder(tmp_path)
    (folder / "sequence.json").write_text(json.dumps({"format": "someone-else"}))
    with pytest.raises(InputError, match="did not write"):
        with atomic_dir(folder, overwrite=True):
            pass
    assert_untouched(folder)


def test_a_file_is_never_replaced_by_a_folder(tmp_path):
    path = tmp_path / "notes.txt"
    path.write_text("keep")
    with pytest.raises(InputError, match="not a folder"):
        with atomic_dir(path, overwrite=True):
            pass
    assert path.read_text() == "keep"


def test_our_sequence_an_empty_folder_and_a_frame_folder_are_replaced(tmp_path):
    seq = make_sequence(tmp_path / "seq", frames=2)
    with atomic_dir(seq, overwrite=True) as tmp:
        (tmp / "sequence.json").write_text(json.dumps({"format": L.FORMAT}))
    assert sorted(p.name for p in seq.iterdir()) == ["sequence.json"]

    empty = tmp_path / "empty"
    empty.mkdir()
    with atomic_dir(empty, overwrite=True) as tmp:
        (tmp / "a").write_text("new")
    assert (empty / "a").read_text() == "new"

    seq = make_sequence(tmp_path / "seq2", frames=2)
    with atomic_dir(seq / L.MASKS, overwrite=True) as tmp:
        (tmp / "000000.png").write_bytes(b"x")
    assert sorted(p.name for p in (seq / L.MASKS).iterdir()) == ["000000.png"]
    assert SEQUENCE_PARTS == L.FRAME_FOLDERS


def test_import_overwrite_keeps_a_user_folder(tmp_path, capsys):
    src = tmp_path / "photos"
    for i in range(2):
        write_png(src / f"{i}.png", rgb_frame(32, 24, i))
    folder = user_folder(tmp_path / "out")
    code = cli.main(["import", str(src), "--out", str(folder), "--kind", "images",
                     "--overwrite"])
    err = capsys.readouterr().err
    assert code == 1 and str(folder) in err and "did not write" in err
    assert "Traceback" not in err
    assert_untouched(folder)


def test_synth_overwrite_refuses_before_rendering(tmp_path, capsys):
    folder = user_folder(tmp_path)
    assert cli.main(["synth", str(folder), "--frames", "2", "--overwrite"]) == 1
    err = capsys.readouterr().err
    assert str(folder) in err and "did not write" in err
    assert_untouched(folder)


def test_prepare_overwrite_refuses_before_reading_the_video(tmp_path):
    from d3human_addon.core.prepare.pipeline import prepare_sequence

    folder = user_folder(tmp_path)
    with pytest.raises(InputError, match="did not write") as info:
        prepare_sequence(tmp_path / "clip.mp4", folder, overwrite=True)
    assert str(folder) in str(info.value)
    assert_untouched(folder)


def test_reconstruct_overwrite_keeps_a_user_folder(tmp_path, capsys):
    seq = make_sequence(tmp_path / "seq", frames=2)
    folder = user_folder(tmp_path)
    code = cli.main(["reconstruct", str(seq), "--out", str(folder), "--device", "cpu",
                     "--overwrite"])
    err = capsys.readouterr().err
    assert code == 1 and str(folder) in err and "did not write" in err
    assert_untouched(folder)


def test_reconstruct_overwrite_never_removes_a_sequence(tmp_path, capsys):
    seq = make_sequence(tmp_path / "seq", frames=2)
    for out in (seq, tmp_path):  # the sequence itself, and a folder holding it
        code = cli.main(["reconstruct", str(seq), "--out", str(out), "--device", "cpu",
                         "--overwrite"])
        err = capsys.readouterr().err
        assert code == 1 and "sequence folder" in err and "Traceback" not in err
    assert (seq / "sequence.json").is_file() and len(list((seq / "images").iterdir())) == 2


def test_import_overwrite_never_replaces_a_result(tmp_path):
    result = tmp_path / "result"
    result.mkdir()
    (result / "result.json").write_text(json.dumps({"format": "d3human-result"}))
    with pytest.raises(InputError, match="it is a reconstruction result"):
        with atomic_dir(result, overwrite=True):
            pass
    assert (result / "result.json").is_file()


# The umask --------------------------------------------------------------------------------

@pytest.fixture
def umask():
    saved = os.umask(0o022)
    os.umask(saved)

    def set_mask(value):
        os.umask(value)

    yield set_mask
    os.umask(saved)


@pytest.mark.parametrize("mask", [0o022, 0o077])
def test_atomic_writes_honour_the_umask(tmp_path, umask, mask):
    umask(mask)
    write_json(tmp_path / "a.json", {"a": 1})
    save_npz(tmp_path / "b.npz", x=np.zeros(2))
    with atomic_dir(tmp_path / "folder") as tmp:
        (tmp / "c.txt").write_text("c")
    for name, full in (("a.json", 0o666), ("b.npz", 0o666), ("folder", 0o777)):
        mode = stat.S_IMODE((tmp_path / name).stat().st_mode)
        assert mode == full & ~mask, f"{name}: {oct(mode)} under umask {oct(mask)}"


# Stage records ----------------------------------------------------------------------------

def finished_template(out: Path, seq: Path, settings: dict) -> None:
    """What a finished stage 1 of `seq` leaves behind (its record and result.json entry)."""
    identity = RunIdentity(seq, fingerprint(seq), {"template": settings})
    update_info(out, {"sequence": sequence_reference(out, seq), "body_model": "anny"},
                stage="template", config=settings)
    save_npz(out / "bones.npz", bone_transforms=np.tile(np.eye(4), (2, 1, 1, 1)))
    write_json(out / "stage_template.done", identity.record("template"))


def quick_settings(**overrides) -> dict:
    return load_settings("quick", overrides).to_dict()


def request(seq, out, **fields):
    return ReconstructRequest(sequence=seq, out=out, stages=("template",), device="cpu",
                              **fields)


def test_a_marker_from_another_sequence_is_refused(tmp_path, capsys):
    seq_a = make_sequence(tmp_path / "a", frames=2)
    seq_b = make_sequence(tmp_path / "b", frames=3)
    out = tmp_path / "result"
    finished_template(out, seq_a, quick_settings())
    make_job(request(seq_a, out))  # its own run carries on

    code = cli.main(["reconstruct", str(seq_b), "--out", str(out), "--stages", "template",
                     "--device", "cpu"])
    err = capsys.readouterr().err
    assert code == 1 and "Traceback" not in err
    assert str(out) in err and "another sequence" in err and str(seq_a.resolve()) in err
    assert "--overwrite" in err and "--out" in err


def test_a_changed_sequence_and_other_settings_are_refused(tmp_path):
    seq = make_sequence(tmp_path / "seq", frames=2)
    out = tmp_path / "result"
    finished_template(out, seq, quick_settings())
    with pytest.raises(InputError, match=r"other settings \(steps \d+ -> 7\)"):
        make_job(request(seq, out, overrides={"steps": 7}))
    (seq / "camera.json").write_text((seq / "camera.json").read_text() + " ")
    with pytest.raises(InputError, match="before it changed") as info:
        make_job(request(seq, out))
    assert str(out) in str(info.value)


def test_stage_2_alone_checks_the_sequence_of_stage_1_but_not_its_settings(tmp_path):
    seq_a = make_sequence(tmp_path / "a", frames=2)
    seq_b = make_sequence(tmp_path / "b", frames=3)
    out = tmp_path / "result"
    finished_template(out, seq_a, quick_settings(steps=7))
    make_job(ReconstructRequest(sequence=seq_a, out=out, stages=("detail",), device="cpu"))
    with pytest.raises(InputError, match="stage 'template' there was made from another"):
        make_job(ReconstructRequest(sequence=seq_b, out=out, stages=("detail",), device="cpu"))


def test_a_marker_without_its_result_is_refused_not_trusted(tmp_path):
    seq = make_sequence(tmp_path / "seq", frames=2)
    out = tmp_path / "result"
    out.mkdir()
    (out / "stage_template.done").write_text("done\n")  # an older marker, nothing else
    with pytest.raises(InputError, match="no record of it") as info:
        make_job(request(seq, out))
    assert str(out) in str(info.value)


def test_an_older_marker_is_checked_against_result_json(tmp_path):
    seq_a = make_sequence(tmp_path / "a", frames=2)
    seq_b = make_sequence(tmp_path / "b", frames=2)
    out = tmp_path / "result"
    finished_template(out, seq_a, quick_settings())
    (out / "stage_template.done").write_text("done\n")
    make_job(request(seq_a, out))
    with pytest.raises(InputError, match="another sequence"):
        make_job(request(seq_b, out))


def test_overwrite_starts_a_result_of_ours_over(tmp_path):
    seq_a = make_sequence(tmp_path / "a", frames=2)
    seq_b = make_sequence(tmp_path / "b", frames=2)
    out = tmp_path / "result"
    finished_template(out, seq_a, quick_settings())
    make_job(request(seq_b, out, overwrite=True))
    assert not out.exists()  # the Job creates it afresh


# Checkpoints ------------------------------------------------------------------------------

class Counter:
    """The smallest Stage: one parameter, counted up."""

    name = "fit"
    total_steps = 5

    def __init__(self):
        self.value = torch.zeros(1)

    def step(self, index):
        self.value += 1
        return {"fit": float(self.value)}

    def reduce_learning_rate(self, factor):
        pass

    def state_dict(self):
        return {"value": self.value.clone()}

    def load_state_dict(self, state):
        self.value.copy_(state["value"])

    def finish(self, result_dir, emit):
        pass


def damaged_checkpoints(path: Path):
    yield b"not a checkpoint at all"
    torch.save({"next_step": 2, "stage": {"value": torch.zeros(1)}}, path)
    yield path.read_bytes()[:40]                    # cut short
    torch.save({"next_step": 2, "stage": {}}, path)
    yield path.read_bytes()                         # the stage's state missing
    torch.save({"weights": 1}, path)
    yield path.read_bytes()                         # not ours


def test_a_damaged_checkpoint_says_so_and_how_to_start_over(tmp_path):
    path = tmp_path / "checkpoint_fit.pt"
    for data in list(damaged_checkpoints(tmp_path / "scratch.pt")):
        path.write_bytes(data)
        job = Job(tmp_path, [("fit", Counter)])
        job.start()
        assert job.wait(300)
        assert isinstance(job.error, InputError), job.error
        message = job.drain()[-1].message
        assert str(path) in message and "damaged" in message and "delete it" in message
        assert "weights_only" not in message and "Traceback" not in message


def test_a_checkpoint_of_another_run_is_refused(tmp_path):
    mine = RunIdentity(tmp_path / "seq", "a" * 64, {"fit": {"steps": 5}})
    other = RunIdentity(tmp_path / "seq", "b" * 64, {"fit": {"steps": 5}})
    torch.save({"next_step": 2, "stage": {"value": torch.ones(1)}, "run": other.record("fit")},
               tmp_path / "checkpoint_fit.pt")
    with pytest.raises(InputError, match="another sequence"):
        Job(tmp_path, [("fit", Counter)], identity=mine).run()
    torch.save({"next_step": 2, "stage": {"value": torch.ones(1)}, "run": mine.record("fit")},
               tmp_path / "checkpoint_fit.pt")
    Job(tmp_path, [("fit", Counter)], identity=mine).run()
    assert json.loads((tmp_path / "stage_fit.done").read_text()) == mine.record("fit")


# A result.json pointing at a hostile sequence ---------------------------------------------

def tiny_result(root: Path, seq: Path) -> Path:
    folder = root / "result"
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], np.float32)
    faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], np.int32)
    write_ply(folder / "template" / "cloth.ply", verts, faces)
    write_ply(folder / "template" / "body.ply", verts, faces)
    weights = np.ones((4, 1), np.float32)
    save_npz(folder / "skin.npz", bone_names=np.array(["root"]), parents=np.array([-1]),
             rest_joints=np.zeros((1, 3), np.float32), cloth_weights=weights,
             body_weights=weights)
    save_npz(folder / "motion.npz", body_model=np.array("anny"),
             phenotype=np.full(6, 0.5, np.float32))
    save_npz(folder / "bones.npz", bone_transforms=np.tile(np.eye(4), (2, 1, 1, 1)))
    update_info(folder, {"body_model": "anny", "sequence": sequence_reference(folder, seq)},
                stage="template", config={"resolution": 64})
    return folder


def test_a_billion_frame_sequence_behind_a_result_is_refused(tmp_path):
    seq = make_sequence(tmp_path / "seq", frames=2)
    folder = tiny_result(tmp_path, seq)
    assert load_result(folder).K.shape == (2, 3, 3)  # the sound pair loads

    meta = json.loads((seq / L.SEQUENCE_JSON).read_text())
    meta["frames"] = 1_000_000_000
    (seq / L.SEQUENCE_JSON).write_text(json.dumps(meta))
    with pytest.raises(InputError) as info:
        load_result(folder)
    message = str(info.value)
    assert str(folder / "result.json") in message and "1000000000" in message
    with pytest.raises(InputError, match="'frames' is 1000000000 but .* holds 2 frame files"):
        Sequence(seq)  # the unvalidated reader refuses it too, before sizing anything

    meta["frames"] = 1e9
    (seq / L.SEQUENCE_JSON).write_text(json.dumps(meta))
    with pytest.raises(InputError, match="frames"):
        load_result(folder)

"""`d3human validate` and `d3human import` through d3human_addon.cli.main."""

import json

import numpy as np

from d3human_addon import cli
from tests.core.io.io_testkit import (make_sequence, motion, numbered_frames, person_masks,
                                      write_png, write_video)


def test_validate_text_and_json(tmp_path, capsys):
    seq = make_sequence(tmp_path / "seq")
    assert cli.main(["validate", str(seq)]) == 0
    assert "OK" in capsys.readouterr().out
    (seq / "masks" / "000002.png").unlink()
    assert cli.main(["validate", str(seq)]) == 1
    out = capsys.readouterr().out
    assert "INVALID" in out and "masks/000002.png" in out
    assert cli.main(["validate", str(seq), "--json"]) == 1
    report = json.loads(capsys.readouterr().out)
    assert report["ok"] is False and report["errors"] >= 1
    assert any(p["file"] == "masks/000002.png" for p in report["problems"])


def test_video_to_valid_sequence(tmp_path, capsys):
    """The phone-video path: video, then SAM2 masks, then a motion fit."""
    video = write_video(tmp_path / "clip.mp4", numbered_frames(8, 96, 64))
    seq = tmp_path / "seq"
    assert cli.main(["import", str(video), "--out", str(seq), "--kind", "video",
                     "--frames", "0:8:2", "--resolution", "48", "--fov", "55"]) == 0
    out = capsys.readouterr().out
    assert "still missing" in out and "masks/" in out and "motion.npz" in out
    meta = json.loads((seq / "sequence.json").read_text())
    assert (meta["frames"], meta["width"], meta["height"]) == (4, 48, 32)

    sam2 = tmp_path / "sam2"
    for i in range(8):  # SAM2 ran on every video frame at full resolution
        full, cloth, body = person_masks(96, 64, i)
        for name, m in (("masks_full", full), ("masks_cloth", cloth), ("masks_body", body)):
            write_png(sam2 / name / f"{i:05d}.png", m.astype(np.uint8) * 255)
    assert cli.main(["import", str(sam2), "--out", str(seq)]) == 0  # kind guessed: masks
    np.savez(tmp_path / "fit.npz", **motion("smplx", 4))
    assert cli.main(["import", str(tmp_path / "fit.npz"), "--out", str(seq)]) == 0
    assert "complete and valid" in capsys.readouterr().out
    assert cli.main(["validate", str(seq)]) == 0
    assert json.loads((seq / "sequence.json").read_text())["body_model"] == "smplx"


def test_import_errors_exit_1_with_message(tmp_path, capsys):
    seq = make_sequence(tmp_path / "seq")
    assert cli.main(["import", str(tmp_path / "nothing.mp4"), "--out", str(seq)]) == 1
    assert "not found" in capsys.readouterr().err
    src = tmp_path / "frames"
    write_png(src / "0.png", np.zeros((8, 8, 3), np.uint8))
    assert cli.main(["import", str(src), "--out", str(seq), "--kind", "images"]) == 1
    assert "--overwrite" in capsys.readouterr().err
    assert cli.main(["import", str(src), "--out", str(seq)]) == 1  # cannot guess the kind
    assert "--kind" in capsys.readouterr().err
    assert cli.main(["import", str(src), "--out", str(seq), "--kind", "labels",
                     "--resolution", "4"]) == 1
    assert "--resolution" in capsys.readouterr().err
    assert cli.main(["validate", str(seq)]) == 0  # nothing was touched


def test_masks_from_explicit_folders_and_quiet_validate(tmp_path, capsys):
    seq = make_sequence(tmp_path / "seq", frames=2)
    dirs = {k: tmp_path / k for k in ("p", "c", "b")}
    for i in range(2):
        full, cloth, body = person_masks(64, 48, i)
        for key, m in (("p", full), ("c", cloth), ("b", body)):
            write_png(dirs[key] / f"{i}.png", m.astype(np.uint8) * 255)
    assert cli.main(["import", str(tmp_path), "--out", str(seq), "--kind", "masks",
                     "--full", str(dirs["p"]), "--cloth", str(dirs["c"]),
                     "--body", str(dirs["b"]), "--overwrite"]) == 0
    (seq / "images" / "extra.txt").write_text("x")
    (seq / "camera.json").unlink()
    capsys.readouterr()
    assert cli.main(["validate", str(seq), "--quiet"]) == 1
    out = capsys.readouterr().out
    assert "camera.json" in out and "extra.txt" not in out

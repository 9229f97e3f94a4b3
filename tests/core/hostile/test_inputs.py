"""Hostile input through the command line: crafted image headers, FIFOs and other
non-regular files named like frames, file names that are not UTF-8 or hold terminal escape
codes, broken meshes and frame specs for `eval`, and camera.json with many bad entries.

Every case must end with exit code 1 and a message naming the file and the reason, never a
traceback. Cases that could hang (a FIFO) run the CLI in a subprocess with a timeout.
"""

import json
import os
import struct
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from d3human_addon import cli
from d3human_addon.core.io import layout as L
from d3human_addon.core.io.ply import write_ply
from d3human_addon.core.io.report import printable
from d3human_addon.core.io.sequence import validate
from tests.core.io.io_testkit import camera, make_sequence, motion, write_png
from tests.helpers import ROOT

needs_fifo = pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs POSIX FIFOs")


def run_cli(capsys, *args) -> tuple[int, str]:
    code = cli.main([str(a) for a in args])
    out = capsys.readouterr()
    text = out.out + out.err
    assert "Traceback" not in text
    return code, text


def run_cli_process(*args, timeout: float = 120, env: dict | None = None):
    """The CLI in a fresh interpreter (so a hang is a test failure, not a stuck run)."""
    result = subprocess.run([sys.executable, "-m", "d3human_addon.cli", *map(os.fsencode, args)],
                            cwd=ROOT, capture_output=True, timeout=timeout,
                            env={**os.environ, **(env or {})})
    text = result.stdout + result.stderr
    assert b"Traceback" not in text, text.decode("utf-8", "replace")
    return result.returncode, text


# --- crafted image headers (a file named .png may hold any format) ----------------------

def _jpeg(width: int, height: int) -> bytes:
    ok, buf = cv2.imencode(".jpg", np.zeros((8, 8), np.uint8))
    data = bytearray(buf.tobytes())
    sof = data.index(b"\xff\xc0")
    data[sof + 5:sof + 9] = struct.pack(">HH", height, width)
    return bytes(data)


def _tiff(tags: dict[int, int], order: str = "<", big: bool = False) -> bytes:
    entries = sorted(tags.items())
    if big:
        head = (b"II+\x00" if order == "<" else b"MM\x00+") + struct.pack(order + "HHQ", 8, 0, 16)
        ifd = struct.pack(order + "Q", len(entries)) + b"".join(
            struct.pack(order + "HHQQ", tag, 16, 1, value) for tag, value in entries)
        return head + ifd + struct.pack(order + "Q", 0)
    head = (b"II*\x00" if order == "<" else b"MM\x00*") + struct.pack(order + "I", 8)
    ifd = struct.pack(order + "H", len(entries)) + b"".join(
        struct.pack(order + "HHII", tag, 4, 1, value) for tag, value in entries)
    return head + ifd + struct.pack(order + "I", 0)


def _webp(chunk: bytes, payload: bytes) -> bytes:
    body = b"WEBP" + chunk + struct.pack("<I", len(payload)) + payload
    return b"RIFF" + struct.pack("<I", len(body)) + body


HUGE = {"width": 256, "height": 257}
BOMBS = {
    "jpeg": (_jpeg(12000, 12000), "(JPEG) claims 12000x12000 pixels"),
    "tiff little-endian": (_tiff({256: 20000, 257: 20000}), "(TIFF) claims 20000x20000"),
    "tiff big-endian": (_tiff({256: 20000, 257: 20000}, ">"), "(TIFF) claims 20000x20000"),
    "bigtiff": (_tiff({256: 30000, 257: 30000}, big=True), "(TIFF) claims 30000x30000"),
    "tiff huge tiles": (_tiff({256: 16, 257: 16, 322: 65536, 323: 65536}), "in tiles of"),
    "webp lossy": (_webp(b"VP8 ", b"\x00\x00\x00\x9d\x01\x2a" + struct.pack("<HH", 16383, 16383)),
                   "(WebP) claims 16383x16383"),
    "webp lossless": (_webp(b"VP8L", b"\x2f" + struct.pack("<I", 16383 | 16383 << 14)),
                      "(WebP) claims 16384x16384"),
    "webp extended": (_webp(b"VP8X", b"\x00" * 4 + (19999).to_bytes(3, "little") * 2),
                      "(WebP) claims 20000x20000"),
    "bmp": (b"BM" + b"\x00" * 12 + struct.pack("<Iii", 40, 20000, -20000) + b"\x00" * 40,
            "(BMP) claims 20000x20000"),
    "gif": (b"GIF89a" + struct.pack("<HH", 65535, 65535) + b"\x00" * 16,
            "(GIF) claims 65535x65535"),
    "ppm": (b"P6\n20000 20000\n255\n" + b"\x00" * 16, "holds PNM data"),
    "openexr": (b"\x76\x2f\x31\x01" + b"\x00" * 60, "holds OpenEXR data"),
    "unknown": (b"certainly not an image", "unknown file signature"),
    "empty": (b"", "empty file"),
}


@pytest.fixture
def decoded(monkeypatch):
    """First bytes of every buffer that reached cv2.imdecode."""
    seen = []
    real = cv2.imdecode

    def spy(buf, flags):
        seen.append(bytes(np.asarray(buf)[:32]))
        return real(buf, flags)

    monkeypatch.setattr(L.cv2, "imdecode", spy)
    return seen


@pytest.mark.parametrize("case", sorted(BOMBS))
def test_image_header_is_checked_before_decoding(case, tmp_path, capsys, decoded):
    data, reason = BOMBS[case]
    seq = make_sequence(tmp_path / "seq", frames=2, normals=False)
    (seq / "images" / "000001.png").write_bytes(data)
    code, text = run_cli(capsys, "validate", seq)
    assert code == 1
    line = next(line for line in text.splitlines() if "images/000001.png" in line)
    assert line.lstrip().startswith("error:") and reason in line
    assert data[:32] not in decoded or not data  # refused before any decoder saw it


def test_image_import_refuses_a_bomb_named_png(tmp_path, capsys, decoded):
    src = tmp_path / "frames"
    write_png(src / "0.png", np.zeros((8, 8, 3), np.uint8))
    (src / "1.png").write_bytes(BOMBS["jpeg"][0])
    code, text = run_cli(capsys, "import", src, "--out", tmp_path / "seq", "--kind", "images")
    assert code == 1
    assert f"{src / '1.png'}: image (JPEG) claims 12000x12000 pixels" in text
    assert not (tmp_path / "seq").exists()


# --- FIFOs and other non-regular files named like frames --------------------------------

def _fifo(path: Path) -> None:
    path.unlink(missing_ok=True)
    os.mkfifo(path)


@needs_fifo
@pytest.mark.parametrize("name", ["masks/000001.png", "images/000000.png", "camera.json",
                                  "sequence.json", "motion.npz"])
def test_fifo_in_a_sequence_is_reported_not_opened(name, tmp_path):
    seq = make_sequence(tmp_path / "seq", frames=2, normals=False)
    _fifo(seq / name)
    code, text = run_cli_process("validate", seq)
    assert code == 1
    line = next(line for line in text.decode().splitlines() if name in line)
    assert "error" in line and ("FIFO" in line or "not a regular file" in line)


@needs_fifo
def test_fifo_among_source_images_is_an_input_error(tmp_path):
    src = tmp_path / "frames"
    write_png(src / "0.png", np.zeros((8, 8, 3), np.uint8))
    _fifo(src / "1.png")
    code, text = run_cli_process("import", src, "--out", tmp_path / "seq", "--kind", "images")
    assert code == 1
    assert f"{src / '1.png'}: is a FIFO (named pipe), not an image file".encode() in text


@needs_fifo
def test_fifo_mesh_is_an_input_error(tmp_path, gt_seq):
    result = make_result(tmp_path / "result")
    _fifo(result / "frames" / "body_000000.ply")
    code, text = run_cli_process("eval", result, "--gt", gt_seq, "--no-baseline",
                                 "--samples", "200", "--frames", "0")
    assert code == 1
    assert b"body_000000.ply: mesh is a FIFO (named pipe), not a regular file" in text


@pytest.mark.parametrize("kind", ["folder", "broken link"])
def test_non_regular_frame_entries_are_errors(kind, tmp_path, capsys):
    seq = make_sequence(tmp_path / "seq", frames=3, normals=False)
    path = seq / "masks" / "000001.png"
    path.unlink()
    if kind == "folder":
        path.mkdir()
    else:
        path.symlink_to(tmp_path / "nowhere.png")
    code, text = run_cli(capsys, "validate", seq)
    assert code == 1
    expected = "a folder" if kind == "folder" else "a broken symbolic link"
    assert f"error: masks/000001.png: is {expected}, not an image file" in text
    assert "gap" not in text  # the entry is reported once, not also as a missing frame


# --- file names that are not UTF-8 or hold terminal escape codes ------------------------

HOSTILE_NAME = b"seq\xff\x1b[2J\x1b]0;owned\x07"


def _hostile_dir(parent: Path, name: bytes = HOSTILE_NAME) -> Path:
    try:
        path = Path(os.fsdecode(os.path.join(os.fsencode(parent), name)))
        path.mkdir()
    except (OSError, UnicodeError):
        pytest.skip("the file system refuses non-UTF-8 names")
    return path


def _assert_escaped(text: bytes) -> None:
    assert b"\x1b" not in text and b"\x07" not in text and b"\xff" not in text
    assert b"seq\\xff\\x1b[2J\\x1b]0;owned\\x07" in text


def test_validate_prints_hostile_names_escaped_on_strict_utf8(tmp_path):
    seq = make_sequence(_hostile_dir(tmp_path), frames=2, normals=False)
    (seq / "masks" / "000001.png").unlink()
    (seq / "images" / os.fsdecode(b"stray\xfe\x1b[31m.png")).write_bytes(b"x")
    code, text = run_cli_process("validate", seq, env={"PYTHONIOENCODING": "utf-8:strict"})
    assert code == 1
    _assert_escaped(text)
    assert b"images/stray\\xfe\\x1b[31m.png: ignored" in text
    assert b"error: masks/: holds 1 frames" in text


def test_import_prints_hostile_names_escaped_on_strict_utf8(tmp_path):
    seq = make_sequence(_hostile_dir(tmp_path), frames=2, normals=False)
    np.savez(tmp_path / "fit.npz", **motion("smpl", 2))
    env = {"PYTHONIOENCODING": "utf-8:strict"}
    code, text = run_cli_process("import", tmp_path / "fit.npz", "--out", seq,
                                 "--kind", "motion", "--overwrite", env=env)
    assert code == 0
    _assert_escaped(text)
    assert b"complete and valid" in text
    (seq / "masks" / "000000.png").write_bytes(b"")  # now an error naming the folder
    code, text = run_cli_process("import", tmp_path / "fit.npz", "--out", seq,
                                 "--kind", "motion", "--overwrite", env=env)
    assert code == 0 and b"problem(s) left" in text
    _assert_escaped(text)


def test_error_messages_print_hostile_names_escaped(tmp_path):
    src = _hostile_dir(tmp_path)
    (src / "0.png").write_bytes(BOMBS["unknown"][0])
    code, text = run_cli_process("import", src, "--out", tmp_path / "out", "--kind", "images",
                                 env={"PYTHONIOENCODING": "utf-8:strict"})
    assert code == 1
    _assert_escaped(text)
    assert b"0.png: image does not decode: not a PNG" in text


def test_report_text_is_safe_for_blender_strings(tmp_path):
    """The Validate operator stores format_text() in a UTF-8 string property."""
    seq = make_sequence(_hostile_dir(tmp_path), frames=2, normals=False)
    (seq / "images" / os.fsdecode(b"\xe9t\xe9\x9b.png")).write_bytes(b"x")
    text = validate(seq).format_text()
    text.encode("utf-8")  # no surrogates left
    assert all(c.isprintable() for line in text.splitlines() for c in line)
    assert "\\xe9t\\xe9\\x9b.png" in text


def test_printable_escapes_controls_but_keeps_text():
    assert printable("caf\u00e9 / 人") == "caf\u00e9 / 人"
    assert printable("a\x1b[0m\u202eb") == "a\\x1b[0m\\u202eb"
    assert printable(os.fsdecode(b"x\xff")) == "x\\xff"
    assert printable("one\ntwo") == "one\\x0atwo"
    assert printable("one\ntwo", keep_newlines=True) == "one\ntwo"


# --- eval: broken meshes and frame specs -------------------------------------------------

def _tetra(scale: float) -> tuple[np.ndarray, np.ndarray]:
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], np.float64) * scale
    return verts, np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])


def _write_frames(folder: Path, frames=range(3)) -> None:
    for index in frames:
        for part, scale in (("cloth", 0.3), ("body", 0.5)):
            write_ply(folder / f"{part}_{index:06d}.ply", *_tetra(scale))


@pytest.fixture(scope="module")
def gt_seq(tmp_path_factory):
    seq = tmp_path_factory.mktemp("gt") / "seq"
    _write_frames(seq / "ground_truth" / "frames")
    return seq


def make_result(folder: Path) -> Path:
    _write_frames(folder / "frames")
    return folder


def _eval(capsys, result, gt_seq, *extra) -> tuple[int, str]:
    return run_cli(capsys, "eval", result, "--gt", gt_seq, "--no-baseline",
                   "--samples", "200", *extra)


BAD_MESHES = {
    "face index past the end": (lambda v, f: (v, f + [0, 0, 10]), "vertex index 11 outside 0..3"),
    "negative face index": (lambda v, f: (v, f - 4), "vertex index -4 outside 0..3"),
    "zero area": (lambda v, f: (np.zeros_like(v), f), "has no surface"),
    "non-finite vertex": (lambda v, f: (np.where(v == v.max(), np.nan, v), f),
                          "non-finite vertex coordinates"),
}


@pytest.mark.parametrize("case", sorted(BAD_MESHES))
def test_eval_refuses_broken_meshes(case, tmp_path, capsys, gt_seq):
    result = make_result(tmp_path / "result")
    change, reason = BAD_MESHES[case]
    write_ply(result / "frames" / "cloth_000001.ply", *change(*_tetra(0.3)))
    code, text = _eval(capsys, result, gt_seq, "--frames", "1")
    assert code == 1
    assert f"{result / 'frames' / 'cloth_000001.ply'}: " in text and reason in text


def test_eval_refuses_a_point_cloud(tmp_path, capsys, gt_seq):
    result = make_result(tmp_path / "result")
    (result / "frames" / "body_000000.ply").write_bytes(
        b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
        b"property float z\nend_header\n0 0 0\n1 1 1\n")
    code, text = _eval(capsys, result, gt_seq, "--frames", "0")
    assert code == 1
    assert "body_000000.ply: has no triangles" in text


@pytest.mark.parametrize("spec, reason", [
    ("0:4:1:9", "expected e.g."), ("1-", "expected e.g."), ("a", "expected e.g."),
    ("-3", "expected e.g."), ("5-2", "runs backwards"), ("::0", "step must not be 0"),
    ("7", "no ground truth for frame(s) [7]"), ("10-20", "selects none of the frames"),
    ("5:9", "selects none of the frames"), ("9" * 5000, "expected e.g.")])
def test_eval_refuses_malformed_frame_specs(spec, reason, tmp_path, capsys, gt_seq):
    code, text = _eval(capsys, make_result(tmp_path / "result"), gt_seq, "--frames", spec)
    assert code == 1
    assert f"--frames {spec!r}" in text and reason in text


def test_eval_caps_a_huge_range_to_the_frames_that_exist(tmp_path, capsys, gt_seq):
    code, text = _eval(capsys, make_result(tmp_path / "result"), gt_seq,
                       "--frames", "1-300000000")
    assert code == 0
    assert json.loads(text)["frames"] == [1, 2]


@pytest.mark.parametrize("spec", [" ", "9" * 5000, "0:4:1:9", "1:2:0"])
def test_import_refuses_malformed_frame_ranges(spec, tmp_path, capsys):
    src = tmp_path / "frames"
    write_png(src / "0.png", np.zeros((8, 8, 3), np.uint8))
    code, text = run_cli(capsys, "import", src, "--out", tmp_path / "seq", "--kind", "images",
                         "--frames", spec)
    assert code == 1
    assert f"frame range {spec!r}" in text


# --- camera.json: every entry is checked ------------------------------------------------

def test_every_camera_problem_is_reported(tmp_path, capsys):
    seq = make_sequence(tmp_path / "seq", frames=5, normals=False)
    K, T = camera()
    good = {"K": K.tolist(), "world_to_camera": T.tolist()}
    skewed = np.array(T)
    skewed[0, 0] = 2.0
    frames = [{"K": [[1, 2], [3, 4]], "world_to_camera": T.tolist()},  # bad K shape
              good,
              {"K": K.tolist()},  # no world_to_camera
              {"K": K.tolist(), "world_to_camera": skewed.tolist()},  # not rigid
              "not an object",
              good]  # one camera too many for 5 frames
    (seq / "camera.json").write_text(json.dumps({"frames": frames}))
    code, text = run_cli(capsys, "validate", seq)
    assert code == 1
    for expected in ("camera.json: has 6 cameras in 'frames' but the sequence has 5 frames",
                     "camera.json: frames[0].K has shape (2, 2), expected (3, 3)",
                     "camera.json: frames[2] has no world_to_camera",
                     "camera.json: frames[3]: world_to_camera rotation is not orthonormal",
                     "camera.json: frames[4] must be an object"):
        assert expected in text


def test_static_camera_reports_both_matrices(tmp_path, capsys):
    seq = make_sequence(tmp_path / "seq", frames=2, normals=False)
    (seq / "camera.json").write_text(json.dumps({"K": "f=500", "world_to_camera": [1, 2]}))
    code, text = run_cli(capsys, "validate", seq)
    assert code == 1
    assert "camera.json: camera.K must be a 3x3 array of numbers" in text
    assert "camera.json: camera.world_to_camera has shape (2,), expected (4, 4)" in text


def test_many_bad_cameras_are_counted_not_listed(tmp_path, capsys):
    seq = make_sequence(tmp_path / "seq", frames=2, normals=False)
    (seq / "camera.json").write_text(json.dumps({"frames": [{}] * 1000}))
    code, text = run_cli(capsys, "validate", seq)
    assert code == 1
    camera_lines = [line for line in text.splitlines() if "camera.json" in line]
    assert len(camera_lines) == 51
    # 1 count problem + 2 per entry (no K, no world_to_camera), 50 of them listed
    assert camera_lines[-1].endswith("... and 1951 more problem(s) like these")

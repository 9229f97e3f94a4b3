"""Hostile .npz and .pkl files: every loader answers with an InputError naming the file.

Covers the safe .npz reader (core/io/npz.py) and what reads through it (motion.npz, SMPL model
files, `d3human validate` and `d3human import --kind motion`), and the restricted unpickler's
handling of deep and self-referencing containers.
"""

import io
import os
import pickle
import re
import struct
import subprocess
import sys
import zipfile

import numpy as np
import pytest
import scipy.sparse as sp

from d3human_addon import cli
from d3human_addon.core.body.motion import load_motion, save_motion
from d3human_addon.core.body.safe_pickle import MAX_DEPTH, safe_load_pickle
from d3human_addon.core.body.smpl_backend import SMPLBody
from d3human_addon.core.errors import InputError
from d3human_addon.core.io.npz import INFLATE_GRACE, MAX_NPZ_BYTES, read_npz
from tests.core.body.body_reference import make_smpl_arrays
from tests.core.io.io_testkit import make_sequence, motion

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(__file__))))


# ---- builders of hostile archives ----------------------------------------------------------
def npy_header(shape, dtype) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": np.lib.format.dtype_to_descr(
        np.dtype(dtype)), "fortran_order": False, "shape": tuple(shape)})
    return buf.getvalue()


def add_member(path, name, payload_chunks, compress=zipfile.ZIP_STORED):
    """Append a raw member (bytes written as given) to a zip, creating it if needed."""
    with zipfile.ZipFile(path, "a", compress) as archive, archive.open(name, "w") as fh:
        for chunk in payload_chunks:
            fh.write(chunk)
    return path


def add_zero_bomb(path, name="junk.npy", size=INFLATE_GRACE + (16 << 20)):
    """An honest deflated uint8 array of zeros past the inflate grace size (~1000:1)."""
    mib = 1 << 20
    header = npy_header((size,), np.uint8)
    return add_member(path, name, [header] + [bytes(mib)] * (size // mib), zipfile.ZIP_DEFLATED)


def add_huge_shape(path, name="pose.npy"):
    """A member whose header declares 8 TB of float64 but which holds 16 bytes."""
    return add_member(path, name, [npy_header((10 ** 12,), np.float64), bytes(16)])


def set_directory_size(path, name, size):
    """Make the zip directory claim `size` uncompressed bytes for member `name`."""
    data = bytearray(path.read_bytes())
    at = data.index(b"PK\x01\x02")  # central directory entries: name at +46, size at +24
    while data[at + 46:at + 46 + len(name)] != name.encode():
        at = data.index(b"PK\x01\x02", at + 4)
    struct.pack_into("<L", data, at + 24, size)
    path.write_bytes(bytes(data))
    return path


def flip_byte_of(path, needle: bytes):
    """Flip one byte inside the stored bytes `needle` (a stored member's data): CRC breaks."""
    data = bytearray(path.read_bytes())
    data[data.index(needle) + len(needle) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    return path


def truncate(path):
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    return path


def npy_named_npz(path, array):
    np.save(path.with_suffix(".npy"), array)
    os.replace(path.with_suffix(".npy"), path)
    return path


@pytest.fixture(scope="module")
def bomb_bytes(tmp_path_factory):
    """A valid smpl motion.npz plus an 80 MiB zero member (about 80 KB on disk), as bytes."""
    path = tmp_path_factory.mktemp("bomb") / "motion.npz"
    np.savez(path, **motion("smpl", 6))
    add_zero_bomb(path)
    assert path.stat().st_size < INFLATE_GRACE // 500
    return path.read_bytes()


# ---- core/io/npz.py ------------------------------------------------------------------------
def test_reads_plain_and_compressed_archives(tmp_path):
    arrays = {"a": np.arange(6.0).reshape(2, 3), "s": np.array("smpl"),
              "f": np.asfortranarray(np.ones((3, 2), np.float32)), "e": np.zeros((0, 3))}
    for save in (np.savez, np.savez_compressed):
        save(tmp_path / "ok.npz", **arrays)
        out = read_npz(tmp_path / "ok.npz")
        assert list(out) == list(arrays)
        for key, value in arrays.items():
            assert out[key].dtype == value.dtype and np.array_equal(out[key], value)


def test_zip_bomb_is_refused_before_inflating(tmp_path, bomb_bytes):
    path = tmp_path / "bomb.npz"
    path.write_bytes(bomb_bytes)
    with pytest.raises(InputError, match=r"bomb\.npz: array 'junk' inflates .* zip bomb"):
        read_npz(path)


def test_caps_are_per_member_and_total_and_can_be_lowered(tmp_path):
    path = tmp_path / "two.npz"
    np.savez(path, a=np.zeros(100), b=np.zeros(100))  # 928 bytes each with the header
    assert len(read_npz(path)) == 2
    with pytest.raises(InputError, match=r"two\.npz: array 'a' would take 928 bytes .* 500"):
        read_npz(path, max_bytes=500)
    with pytest.raises(InputError, match=r"two\.npz: the arrays would take more than the 1500"):
        read_npz(path, max_bytes=1500)


def test_directory_claiming_gigabytes_is_refused(tmp_path):
    path = tmp_path / "claims.npz"
    np.savez(path, a=np.zeros(4))
    set_directory_size(path, "a.npy", 0xFFFFFFF0)
    with pytest.raises(InputError, match=r"claims\.npz: array 'a' would take 4\.0 GiB .* "
                                         r"1\.0 GiB"):
        read_npz(path, max_bytes=1 << 30)
    assert MAX_NPZ_BYTES >= 1 << 30  # the default: a long result's detail.npz fits


def test_huge_declared_shape_is_refused_not_allocated(tmp_path):
    path = add_huge_shape(tmp_path / "huge.npz")
    with pytest.raises(InputError, match=r"huge\.npz: array 'pose' declares shape "
                                         r"\(1000000000000,\) float64 .*truncated or forged"):
        read_npz(path)


def test_entry_larger_than_its_shape_needs_is_refused(tmp_path):
    path = add_member(tmp_path / "padded.npz", "a.npy",
                      [npy_header((3,), np.float64), bytes(24), bytes(1 << 20)],
                      zipfile.ZIP_DEFLATED)
    with pytest.raises(InputError, match=r"padded\.npz: array 'a' has 1\.0 MiB more data "
                                         r"than its shape"):
        read_npz(path)


@pytest.mark.parametrize("breaker, reason", [
    (truncate, "damaged or truncated zip"),
    (lambda p: flip_byte_of(p, np.arange(64.0).tobytes()), r"array 'a' .* Bad CRC-32"),
])
def test_broken_archives(tmp_path, breaker, reason):
    path = tmp_path / "broken.npz"
    np.savez(path, a=np.arange(64.0), b=np.ones(3))
    with pytest.raises(InputError, match=r"broken\.npz: .*" + reason):
        read_npz(breaker(path))


def test_corrupt_deflate_data(tmp_path):
    path = tmp_path / "deflate.npz"
    np.savez_compressed(path, a=np.random.default_rng(0).normal(size=2000))
    data = bytearray(path.read_bytes())
    start = data.index(b"a.npy") + len(b"a.npy") + 40
    data[start:start + 200] = bytes(range(200))
    path.write_bytes(bytes(data))
    with pytest.raises(InputError, match=r"deflate\.npz: array 'a' is unreadable"):
        read_npz(path)


@pytest.mark.parametrize("maker, reason", [
    (lambda p: npy_named_npz(p, np.zeros(3)), r"single \.npy array"),
    (lambda p: p.write_bytes(b"garbage!") and p, "not a zip archive"),
    (lambda p: np.savez(p, a=np.array([{}], dtype=object)) or p, "'a' holds Python objects"),
    (lambda p: add_member(p, "notes.txt", [b"hello"]), "'notes.txt' is not a .npy array"),
    (lambda p: add_member(p, "a.npy", [b"not an npy header"]), "'a' is unreadable"),
    (lambda p: add_member(p, "a.npy", [npy_header((-5, 2), np.float64)]), "negative size"),
])
def test_not_an_archive_of_plain_arrays(tmp_path, maker, reason):
    path = tmp_path / "odd.npz"
    with pytest.raises(InputError, match=r"odd\.npz: .*" + reason):
        read_npz(maker(path))


def test_missing_file_folder_and_fifo(tmp_path):
    with pytest.raises(InputError, match=r"nope\.npz: motion file not found"):
        read_npz(tmp_path / "nope.npz", what="motion file")
    with pytest.raises(InputError, match="found a folder"):
        read_npz(tmp_path)
    if hasattr(os, "mkfifo"):  # a FIFO is refused, not waited on
        os.mkfifo(tmp_path / "pipe.npz")
        with pytest.raises(InputError, match=r"pipe\.npz: file is not a regular file"):
            read_npz(tmp_path / "pipe.npz")


# ---- core/body/motion.py: load_motion (result folders, build-blend) ------------------------
def smpl_motion_file(path):
    save_motion(path, "smpl", betas=np.zeros(10), poses=np.zeros((4, 72)),
                trans=np.zeros((4, 3)))
    return path


@pytest.mark.parametrize("breaker, reason", [
    (truncate, "damaged or truncated zip"),
    (lambda p: flip_byte_of(p, np.zeros((4, 72), np.float32).tobytes()), "Bad CRC-32"),
    (lambda p: npy_named_npz(p, np.zeros(3)), r"single \.npy array"),
    (add_huge_shape, "'pose' declares shape"),
    (lambda p: add_zero_bomb(p), "zip bomb"),
    (lambda p: add_member(p, "note.npy", [npy_header((), "<U5"), "hello".encode("utf-32-le")]),
     "'note' must be a numeric array"),
])
def test_load_motion_refuses_hostile_files(tmp_path, breaker, reason):
    path = smpl_motion_file(tmp_path / "motion.npz")
    assert load_motion(path)["poses"].shape == (4, 72)
    with pytest.raises(InputError, match=rf"{tmp_path}/motion\.npz: .*{reason}"):
        load_motion(breaker(path))


# ---- core/body/smpl_backend.py -------------------------------------------------------------
def smpl_file(path, **changes):
    arrays = make_smpl_arrays()
    arrays.update(changes)
    np.savez(path, **arrays)
    return path


@pytest.mark.parametrize("breaker, reason", [
    (truncate, "damaged or truncated zip"),
    (lambda p: flip_byte_of(p, make_smpl_arrays()["v_template"].tobytes()),
     "'v_template' is unreadable .*Bad CRC-32"),
    (lambda p: npy_named_npz(p, make_smpl_arrays()["v_template"]), r"single \.npy array"),
    (lambda p: add_huge_shape(p, "extra.npy"), "'extra' declares shape"),
])
def test_smpl_model_file_broken(tmp_path, breaker, reason):
    path = smpl_file(tmp_path / "SMPL_NEUTRAL.npz")
    assert SMPLBody(path).num_bones == 4
    with pytest.raises(InputError, match=r"SMPL_NEUTRAL\.npz: .*" + reason):
        SMPLBody(breaker(path))


def _with_nan(key, index):
    array = make_smpl_arrays()[key].copy()
    array[index] = np.nan
    return {key: array}


@pytest.mark.parametrize("changes, reason", [
    ({"f": np.zeros((0, 3), np.uint32)}, r"'f' must be \(F, 3\) with F >= 1"),
    ({"kintree_table": np.zeros((2, 0), np.uint32)}, r"'kintree_table' must be \(2, J\)"),
    (_with_nan("v_template", (3, 1)), "'v_template' contains NaN"),
    (_with_nan("J_regressor", (0, 0)), "'J_regressor' contains NaN"),
    ({"weights": np.full((30, 4), np.inf)}, "'weights' contains NaN or infinite"),
    (_with_nan("shapedirs", (0, 0, 0)), "'shapedirs' contains NaN"),
    ({"v_template": np.full((30, 3), 1e300)}, "'v_template' has values too large for float32"),
    ({"f": np.full((40, 3), 1e30)}, "'f' must hold indices"),
])
def test_smpl_model_file_bad_values(tmp_path, changes, reason):
    with pytest.raises(InputError, match=r"m\.npz: " + reason):
        SMPLBody(smpl_file(tmp_path / "m.npz", **changes))


def test_smpl_pickle_sparse_too_large_to_densify(tmp_path):
    arrays = make_smpl_arrays()
    arrays["J_regressor"] = sp.csc_matrix((10 ** 6, 10 ** 6))
    path = tmp_path / "m.pkl"
    path.write_bytes(pickle.dumps(arrays, protocol=4))
    with pytest.raises(InputError, match=r"m\.pkl: 'J_regressor' is a .* too large to densify"):
        SMPLBody(path)


def test_smplx_hand_means_of_the_wrong_size(tmp_path):
    from tests.core.body.body_reference import SMPL_PARENTS
    parents = SMPL_PARENTS[:22] + [15, 15, 15] + [20] * 15 + [21] * 15
    arrays = make_smpl_arrays(parents=parents, n_verts=80, n_shape=20)
    path = tmp_path / "x.npz"
    np.savez(path, **arrays, hands_meanl=np.zeros(45), hands_meanr=np.zeros(44))
    with pytest.raises(InputError, match=r"x\.npz: 'hands_meanl' and 'hands_meanr' must hold 45"):
        SMPLBody(path, kind="smplx", flat_hand_mean=False)


# ---- core/body/safe_pickle.py --------------------------------------------------------------
def deep_list_pickle(depth: int) -> bytes:
    """Protocol-2 opcodes for a list nested `depth` deep (pickle.dumps would recurse)."""
    return b"\x80\x02" + b"]" * depth + b"a" * (depth - 1) + b"."


def test_deep_nesting_is_refused(tmp_path):
    path = tmp_path / "deep.pkl"
    path.write_bytes(deep_list_pickle(200_000))
    with pytest.raises(InputError, match=rf"deep\.pkl: .* more than {MAX_DEPTH} deep"):
        safe_load_pickle(path)
    path.write_bytes(deep_list_pickle(MAX_DEPTH))
    depth, out = 0, safe_load_pickle(path)
    while out:
        depth, out = depth + 1, out[0]
    assert depth == MAX_DEPTH - 1


@pytest.mark.parametrize("build", ["list", "dict", "tuple"])
def test_self_reference_is_refused(tmp_path, build):
    loop = []
    loop.append(loop)
    if build == "dict":
        loop = {"v_template": {}}
        loop["v_template"]["again"] = loop
    elif build == "tuple":
        inner = []
        loop = (inner,)
        inner.append(loop)
    path = tmp_path / "loop.pkl"
    path.write_bytes(pickle.dumps({"x": loop}, protocol=2))
    with pytest.raises(InputError, match=r"loop\.pkl: .*contains itself"):
        safe_load_pickle(path)


def test_shared_containers_stay_shared(tmp_path):
    shared = [np.ones(2)]
    path = tmp_path / "shared.pkl"
    path.write_bytes(pickle.dumps({"a": shared, "b": [shared, shared]}, protocol=2))
    out = safe_load_pickle(path)
    assert out["a"] is out["b"][0] is out["b"][1]
    assert np.array_equal(out["a"][0], np.ones(2))


def test_sparse_indices_out_of_range_are_refused(tmp_path):
    matrix = sp.csc_matrix(np.eye(3))
    matrix.indices[0] = 1000
    path = tmp_path / "sparse.pkl"
    path.write_bytes(pickle.dumps({"J_regressor": matrix}, protocol=2))
    with pytest.raises(InputError, match=r"sparse\.pkl: malformed scipy.sparse csc"):
        safe_load_pickle(path)


def test_smpl_body_on_self_referencing_pickle(tmp_path):
    arrays = dict(make_smpl_arrays())
    loop = []
    loop.append(loop)
    arrays["bs_style"] = loop
    path = tmp_path / "SMPL_NEUTRAL.pkl"
    path.write_bytes(pickle.dumps(arrays, protocol=2))
    with pytest.raises(InputError, match=r"SMPL_NEUTRAL\.pkl: .*contains itself"):
        SMPLBody(path)


# ---- the command line: d3human validate / import --kind motion -----------------------------
def _hostile_motion(kind, path, bomb_bytes):
    if kind == "bomb":
        path.write_bytes(bomb_bytes)
    elif kind == "npy":
        npy_named_npz(path, np.zeros((6, 72), np.float32))
    elif kind == "truncated":
        truncate(path)
    elif kind == "crc":
        flip_byte_of(path, np.load(path)["poses"].tobytes())
    elif kind == "huge":
        add_huge_shape(path, "extra.npy")


REASONS = {"bomb": "zip bomb", "npy": r"single \.npy array",
           "truncated": r"not a readable \.npz archive", "crc": "Bad CRC-32",
           "huge": "'extra' declares shape"}


@pytest.mark.parametrize("kind", list(REASONS))
def test_validate_names_a_hostile_motion_npz(tmp_path, capsys, kind, bomb_bytes):
    seq = make_sequence(tmp_path / "seq", frames=6, body_model="smpl", normals=False)
    _hostile_motion(kind, seq / "motion.npz", bomb_bytes)
    assert cli.main(["validate", str(seq)]) == 1
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    line = next(line for line in captured.out.splitlines() if "motion.npz" in line)
    assert "error" in line and re.search(REASONS[kind], line), line


@pytest.mark.parametrize("kind", ["bomb", "npy", "huge"])
def test_import_motion_names_a_hostile_file(tmp_path, capsys, kind, bomb_bytes):
    seq = make_sequence(tmp_path / "seq", frames=6, body_model="smpl", normals=False)
    src = tmp_path / "fit.npz"
    np.savez(src, **motion("smpl", 6))
    _hostile_motion(kind, src, bomb_bytes)
    assert cli.main(["import", str(src), "--out", str(seq), "--kind", "motion",
                     "--overwrite"]) == 1
    err = capsys.readouterr().err
    assert f"error: {src}: " in err and "Traceback" not in err
    assert re.search(REASONS[kind], err), err


def test_validate_console_on_a_bomb_exits_1_without_traceback(tmp_path, bomb_bytes):
    seq = make_sequence(tmp_path / "seq", frames=6, body_model="smpl", normals=False)
    (seq / "motion.npz").write_bytes(bomb_bytes)
    result = subprocess.run([sys.executable, "-m", "d3human_addon.cli", "validate", str(seq)],
                            capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert result.returncode == 1, result.stderr
    assert "Traceback" not in result.stderr
    assert "motion.npz" in result.stdout and "zip bomb" in result.stdout

"""PC2 files: round trip and the byte layout Blender's Mesh Cache expects."""

import struct

import numpy as np
import pytest

from d3human_addon.core.errors import InputError
from d3human_addon.core.io.pc2 import read_pc2, write_pc2


def test_round_trip_and_header_bytes(tmp_path):
    frames = np.random.default_rng(0).normal(size=(5, 7, 3)).astype(np.float32)
    path = tmp_path / "detail.pc2"
    write_pc2(path, frames, start_frame=2.0)
    data = path.read_bytes()
    assert data[:12] == b"POINTCACHE2\0"
    assert struct.unpack("<iiffi", data[12:32]) == (1, 7, 2.0, 1.0, 5)
    assert len(data) == 32 + frames.size * 4
    back, start, rate = read_pc2(path)
    assert np.array_equal(back, frames) and start == 2.0 and rate == 1.0


def test_truncated_file_is_refused(tmp_path):
    path = tmp_path / "bad.pc2"
    write_pc2(path, np.zeros((2, 3, 3)))
    path.write_bytes(path.read_bytes()[:-4])
    with pytest.raises(InputError, match="bad.pc2"):
        read_pc2(path)

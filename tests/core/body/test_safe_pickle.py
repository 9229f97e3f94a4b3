"""The restricted unpickler refuses anything but arrays, sparse matrices and chumpy arrays."""

import os
import pickle

import numpy as np
import pytest
import scipy.sparse as sp

from d3human_addon.core.body.safe_pickle import safe_load_pickle
from d3human_addon.core.errors import InputError


class _RunsCommand:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


class _Plain:
    pass


def test_refuses_os_system(tmp_path):
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps({"v_template": _RunsCommand(marker)}))
    with pytest.raises(InputError, match=r"evil\.pkl.*system"):
        safe_load_pickle(path)
    assert not marker.exists()


@pytest.mark.parametrize("payload", [_Plain(), eval, np.ma.masked_array([1.0]), np.matrix([[1.0]])])
def test_refuses_other_classes(tmp_path, payload):
    path = tmp_path / "other.pkl"
    path.write_bytes(pickle.dumps({"x": payload}))
    with pytest.raises(InputError, match="other.pkl"):
        safe_load_pickle(path)


def test_loads_arrays_and_sparse(tmp_path):
    data = {"a": np.arange(6, dtype=np.float32).reshape(2, 3), "s": np.float64(2.5),
            "csc": sp.csc_matrix(np.eye(3)), "csr": sp.csr_matrix(np.eye(2)),
            "coo": sp.coo_matrix(np.eye(2)), "name": "lbs", "nested": [np.ones(2)]}
    path = tmp_path / "ok.pkl"
    for protocol in (0, 2, 5):
        path.write_bytes(pickle.dumps(data, protocol=protocol))
        out = safe_load_pickle(path)
        assert np.array_equal(out["a"], data["a"]) and out["a"].dtype == np.float32
        assert out["s"] == 2.5 and out["name"] == "lbs"
        for key in ("csc", "csr", "coo"):
            assert sp.issparse(out[key]) and np.array_equal(out[key].toarray(),
                                                            data[key].toarray())


def test_garbage_is_an_input_error(tmp_path):
    path = tmp_path / "garbage.pkl"
    path.write_bytes(b"\x80\x04not a pickle")
    with pytest.raises(InputError, match="garbage.pkl"):
        safe_load_pickle(path)
    with pytest.raises(InputError, match="missing.pkl"):
        safe_load_pickle(tmp_path / "missing.pkl")

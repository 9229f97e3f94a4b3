"""A restricted unpickler for SMPL-family `.pkl` model files, which come from strangers.

Only these globals can be named by the file; everything else is refused with an InputError
naming the file and the class:
- numpy arrays, dtypes and scalars (the reconstruct helpers numpy's own pickles use), and
  only with `numpy.ndarray` as the array type;
- scipy.sparse csc/csr/coo matrices and arrays, rebuilt here from their data arrays (their
  own `__setstate__` never runs);
- chumpy `Ch` objects (SMPL v1.0 files store `v_template`, `shapedirs`, `posedirs` as such):
  a stand-in keeps their array payload (`x`), so chumpy is not needed.
Nothing is imported on the file's behalf and no callable outside this list is ever called.
"""

from __future__ import annotations

import io
import os
import pickle
from pathlib import Path

import numpy as np

from ..errors import InputError

_SPARSE_FORMATS = ("csc", "csr", "coo")


class _Stand_in:  # noqa: N801 - private
    """Collects the state of an object the pickle builds; converted after loading."""

    kind = "object"

    def __setstate__(self, state):
        self.state = state


class _ChStandIn(_Stand_in):
    kind = "chumpy"


def _sparse_stand_in(fmt: str) -> type:
    return type(f"_Sparse_{fmt}", (_Stand_in,), {"kind": "sparse", "fmt": fmt})


_SPARSE_CLASSES = {fmt: _sparse_stand_in(fmt) for fmt in _SPARSE_FORMATS}


def _reconstruct_array(subtype, shape, dtype):
    if subtype is not np.ndarray:
        raise pickle.UnpicklingError(f"array subtype {subtype!r} is not allowed")
    return np.ndarray.__new__(np.ndarray, shape, dtype)


def _scalar(dtype, data=None):
    if not isinstance(dtype, np.dtype) or dtype.hasobject:
        raise pickle.UnpicklingError("only plain numeric numpy scalars are allowed")
    return np.core.multiarray.scalar(dtype, data)


def _frombuffer(buffer, dtype, shape, order):
    if not isinstance(dtype, np.dtype) or dtype.hasobject:
        raise pickle.UnpicklingError("only plain numeric numpy buffers are allowed")
    return np.frombuffer(buffer, dtype=dtype).reshape(shape, order=order).copy()


def _latin1_encode(text, encoding="latin1"):
    # Python 3 pickles (protocols < 3) store bytes as _codecs.encode(str, "latin1").
    if not isinstance(text, str) or encoding.replace("-", "").lower() != "latin1":
        raise pickle.UnpicklingError("only latin1 byte strings are allowed")
    return text.encode("latin1")


def _copyreg_reconstructor(cls, base, state):
    # Protocols 0/1 build objects through copyreg._reconstructor; allow it for stand-ins only.
    if not (isinstance(cls, type) and issubclass(cls, _Stand_in)) or base is not object:
        raise pickle.UnpicklingError(f"reconstructing {cls!r} is not allowed")
    return cls.__new__(cls)


def _allowed_globals() -> dict[tuple[str, str], object]:
    allowed: dict[tuple[str, str], object] = {}
    for core in ("numpy.core.multiarray", "numpy._core.multiarray"):
        allowed[(core, "_reconstruct")] = _reconstruct_array
        allowed[(core, "scalar")] = _scalar
    for numeric in ("numpy.core.numeric", "numpy._core.numeric"):
        allowed[(numeric, "_frombuffer")] = _frombuffer
    allowed[("numpy", "ndarray")] = np.ndarray
    allowed[("numpy", "dtype")] = np.dtype
    allowed[("copy_reg", "_reconstructor")] = _copyreg_reconstructor
    allowed[("copyreg", "_reconstructor")] = _copyreg_reconstructor
    allowed[("_codecs", "encode")] = _latin1_encode
    for builtins in ("__builtin__", "builtins"):  # harmless containers chumpy state uses
        allowed[(builtins, "object")] = object
        allowed[(builtins, "set")] = set
        allowed[(builtins, "frozenset")] = frozenset
    for module in ("chumpy.ch", "chumpy"):
        allowed[(module, "Ch")] = _ChStandIn
    for fmt, cls in _SPARSE_CLASSES.items():
        for module in (f"scipy.sparse.{fmt}", f"scipy.sparse._{fmt}", "scipy.sparse"):
            allowed[(module, f"{fmt}_matrix")] = cls
            allowed[(module, f"{fmt}_array")] = cls
    return allowed


_ALLOWED = _allowed_globals()


class _RestrictedUnpickler(pickle.Unpickler):
    def find_class(self, module, name):
        try:
            return _ALLOWED[(module, name)]
        except KeyError:
            raise _Refused(f"{module}.{name}") from None

    def persistent_load(self, pid):
        raise pickle.UnpicklingError("persistent ids are not allowed")


class _Refused(pickle.UnpicklingError):
    pass


# Model pickles are a dict of arrays a few levels deep; deeper nesting is refused rather than
# recursed into.
MAX_DEPTH = 32


def _convert(obj, path: Path, memo: dict | None = None, active: set | None = None,
             depth: int = 0):
    """Replace stand-ins by numpy arrays / scipy.sparse matrices, recursively.

    Each container is converted once (`memo`, so shared ones cost nothing more); one that
    contains itself (`active`: the containers being converted) or nesting beyond
    `MAX_DEPTH` is an InputError.
    """
    memo = {} if memo is None else memo
    active = set() if active is None else active
    if not isinstance(obj, (dict, list, tuple, _Stand_in)):
        return obj
    if id(obj) in memo:
        return memo[id(obj)]
    if id(obj) in active:
        raise InputError(f"{path}: the pickle holds a container that contains itself")
    if depth >= MAX_DEPTH:
        raise InputError(f"{path}: the pickle nests containers more than {MAX_DEPTH} deep")
    active.add(id(obj))
    inner = lambda v: _convert(v, path, memo, active, depth + 1)  # noqa: E731
    if isinstance(obj, dict):
        out = {k: inner(v) for k, v in obj.items()}
    elif isinstance(obj, list):
        out = [inner(v) for v in obj]
    elif isinstance(obj, tuple):
        out = tuple(inner(v) for v in obj)
    else:
        out = _from_stand_in(obj, path)
    active.discard(id(obj))
    memo[id(obj)] = out
    return out


def _from_stand_in(obj: _Stand_in, path: Path):
    state = getattr(obj, "state", None)
    if not isinstance(state, dict):
        raise InputError(f"{path}: a {obj.kind} object in the pickle has no usable state")
    if obj.kind == "chumpy":
        if "x" not in state:
            raise InputError(f"{path}: a chumpy object holds no array ('x'); only plain "
                             "chumpy arrays are supported, convert the model to .npz")
        try:
            return np.asarray(state["x"])
        except (ValueError, TypeError, RecursionError, MemoryError) as exc:
            raise InputError(f"{path}: a chumpy object's 'x' is not an array ({exc})") from None
    return _rebuild_sparse(obj.fmt, state, path)


def _rebuild_sparse(fmt: str, state: dict, path: Path):
    import scipy.sparse as sp

    shape = state.get("_shape", state.get("shape"))
    try:
        shape = tuple(int(s) for s in shape)
        data = np.asarray(state["data"])
        if fmt == "coo":
            row = np.asarray(state.get("row", state.get("coords", (None, None))[0]))
            col = np.asarray(state.get("col", state.get("coords", (None, None))[1]))
            return sp.coo_matrix((data, (row, col)), shape=shape)
        indices, indptr = np.asarray(state["indices"]), np.asarray(state["indptr"])
        cls = sp.csc_matrix if fmt == "csc" else sp.csr_matrix
        matrix = cls((data, indices, indptr), shape=shape)
        matrix.check_format(full_check=True)  # indices in range: densifying trusts them
        return matrix
    except (KeyError, TypeError, ValueError, IndexError, OverflowError) as exc:
        raise InputError(f"{path}: malformed scipy.sparse {fmt} matrix ({exc})") from None


def safe_load_pickle(path: str | os.PathLike):
    """Load a model pickle with the restricted unpickler.

    Args:
        path: the `.pkl` file (Python 2 pickles are read with latin1 strings).
    Returns:
        The unpickled object (usually a dict), chumpy arrays as numpy arrays, sparse matrices
        as scipy.sparse.
    Raises:
        InputError naming the file, and the class when the file names a forbidden one.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"{path}: cannot read model file ({exc})") from None
    try:
        obj = _RestrictedUnpickler(io.BytesIO(data), encoding="latin1").load()
    except _Refused as exc:
        raise InputError(f"{path}: refusing to load: the pickle references {exc}, which is not "
                         "a numpy, scipy.sparse or chumpy array (the file may be malicious; "
                         "convert trusted models to .npz)") from None
    except (pickle.UnpicklingError, EOFError, AttributeError, ValueError, TypeError,
            IndexError, KeyError, MemoryError, RecursionError, OverflowError) as exc:
        raise InputError(f"{path}: not a readable model pickle ({type(exc).__name__}: {exc})"
                         ) from None
    return _convert(obj, path)

"""nvdiffrast backend (CUDA only), imported lazily so the core works without it.

nvdiffrast already has the project's pixel convention (row i centred at clip y = -1 + (2i + 1)/H,
row 0 first in memory) and (u, v, z/w, id + 1) output; this module only adapts dtypes and keeps
one RasterizeCudaContext per device, since creating one is expensive.
"""
from __future__ import annotations

import threading

import torch

_lock = threading.Lock()
_contexts: dict = {}
_module = None
_import_error: Exception | None = None


def load():
    """The `nvdiffrast.torch` module, or None when it does not import (reason in `import_error`)."""
    global _module, _import_error
    if _module is None and _import_error is None:
        try:
            import nvdiffrast.torch as dr  # optional dependency, never vendored
            _module = dr
        except Exception as exc:  # a broken CUDA build raises more than ImportError
            _import_error = exc
    return _module


def import_error() -> Exception | None:
    """Why nvdiffrast did not import, after `load()` returned None."""
    return _import_error


def _context(device: torch.device):
    """The device's RasterizeCudaContext; raises what nvdiffrast raised if it cannot make one."""
    dr = load()
    with _lock:
        key = device.index if device.index is not None else torch.cuda.current_device()
        if key not in _contexts:
            try:
                _contexts[key] = dr.RasterizeCudaContext(device=torch.device("cuda", key))
            except Exception as exc:  # nvdiffrast JIT-compiles its plugin here; that can fail
                _contexts[key] = exc
        if isinstance(_contexts[key], Exception):
            raise _contexts[key]
        return _contexts[key]


def usable(device: torch.device) -> bool:
    """True when nvdiffrast imports and can rasterize on this CUDA device."""
    if device.type != "cuda" or load() is None:
        return False
    try:
        _context(device)
    except Exception:
        return False
    return True


def context_error(device: torch.device) -> Exception | None:
    """Why `usable(device)` is False, when nvdiffrast imported but its context failed."""
    key = device.index if device.index is not None else torch.cuda.current_device()
    err = _contexts.get(key)
    return err if isinstance(err, Exception) else None


def rasterize(clip: torch.Tensor, faces: torch.Tensor, H: int, W: int) -> torch.Tensor:
    """(B, V, 4) float32 CUDA clip positions, (F, 3) faces -> (B, H, W, 4) float32 rast."""
    dr = load()
    rast, _ = dr.rasterize(_context(clip.device), clip.float().contiguous(),
                           faces.to(torch.int32).contiguous(), resolution=[H, W])
    return rast


def interpolate(attr: torch.Tensor, rast: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """(V, C) or (B, V, C) attributes -> (B, H, W, C) float32."""
    dr = load()
    out, _ = dr.interpolate(attr.float().contiguous(), rast, faces.to(torch.int32).contiguous())
    return out


def antialias(color: torch.Tensor, rast: torch.Tensor, clip: torch.Tensor, faces: torch.Tensor,
              topology=None) -> torch.Tensor:
    """(B, H, W, C) color -> antialiased color; `topology` is an nvdiffrast topology hash or None."""
    dr = load()
    return dr.antialias(color.float().contiguous(), rast, clip.float().contiguous(),
                        faces.to(torch.int32).contiguous(), topology_hash=topology)


def topology_hash(faces: torch.Tensor):
    """nvdiffrast's reusable edge topology for `antialias`."""
    dr = load()
    return dr.antialias_construct_topology_hash(faces.to(torch.int32).contiguous())

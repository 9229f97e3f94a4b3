"""Differentiable rasterization with nvdiffrast's semantics, on a pure-torch or nvdiffrast backend.

Three verbs, as in nvdiffrast:
- `rasterize(clip_pos, faces, (H, W))` -> rast (B, H, W, 4) = (u, v, z/w, face_id + 1), zeros where
  no triangle covers the pixel centre; u, v are perspective-correct barycentrics of the face's
  vertices 0 and 1 (vertex 2 gets 1 - u - v).
- `interpolate(attr, rast, faces)` -> (B, H, W, C) vertex attributes at the pixel centres.
- `antialias(color, rast, clip_pos, faces)` -> color with silhouette edges blended analytically, the
  only path that gives image losses a gradient with respect to where silhouettes are.

Image convention (docs/conventions.md): pixel row i is centred at ndc y = -1 + (2i + 1)/H and
column j at x = -1 + (2j + 1)/W; with `Camera.project_to_clip` row 0 is the top of the photo
(OpenCV row v = 0). z/w in [-1, 1], smaller is closer. No backface culling.

Backends: "torch" (CPU or CUDA, float32 or float64), "nvdiffrast" (CUDA, float32, needs
`nvdiffrast.torch`), "auto" (nvdiffrast for CUDA tensors when it imports, torch otherwise).
"""
from __future__ import annotations

import threading
import weakref

import torch

from ..errors import ConfigError, InputError
from . import _nvdiffrast, _torch_antialias, _torch_raster

BACKENDS = ("auto", "torch", "nvdiffrast")
# rast stores face ids in a float channel (as nvdiffrast does): exact up to 2**24.
MAX_FACES = 1 << 24


def nvdiffrast_available() -> bool:
    """True when `nvdiffrast.torch` imports and can rasterize on the current CUDA device."""
    return torch.cuda.is_available() and _nvdiffrast.usable(torch.device("cuda"))


def _check_faces(faces, num_verts: int, name: str) -> torch.Tensor:
    if not torch.is_tensor(faces) or faces.dtype not in (torch.int32, torch.int64):
        raise InputError(f"{name}: faces must be an int32/int64 tensor of shape (F, 3)")
    if faces.dim() != 2 or faces.shape[1] != 3:
        raise InputError(f"{name}: faces must have shape (F, 3), got {tuple(faces.shape)}")
    if faces.shape[0] >= MAX_FACES:
        raise InputError(f"{name}: {faces.shape[0]} faces, at most {MAX_FACES - 1} are supported")
    if faces.numel() and (int(faces.min()) < 0 or int(faces.max()) >= num_verts):
        raise InputError(f"{name}: face indices must lie in [0, {num_verts}), got "
                         f"[{int(faces.min())}, {int(faces.max())}]")
    return faces.long()


def _check_clip(clip_pos, name: str) -> torch.Tensor:
    if not torch.is_tensor(clip_pos) or not clip_pos.is_floating_point():
        raise InputError(f"{name}: clip_pos must be a floating-point tensor")
    if clip_pos.dim() == 2:
        clip_pos = clip_pos.unsqueeze(0)
    if clip_pos.dim() != 3 or clip_pos.shape[-1] != 4:
        raise InputError(f"{name}: clip_pos must have shape (B, V, 4) or (V, 4), got "
                         f"{tuple(clip_pos.shape)}")
    return clip_pos


def _check_rast(rast, name: str) -> None:
    if not torch.is_tensor(rast) or rast.dim() != 4 or rast.shape[-1] != 4:
        raise InputError(f"{name}: rast must be the (B, H, W, 4) output of rasterize")


class Rasterizer:
    """A backend choice plus its cached state (nvdiffrast context, edge topologies).

    Args:
        backend: "auto", "torch" or "nvdiffrast".
        max_candidates: torch backend only: candidate (pixel, triangle) tests evaluated at once;
            bounds temporary memory to about 100 bytes each.
    """

    def __init__(self, backend: str = "auto", max_candidates: int = _torch_raster.DEFAULT_MAX_CANDIDATES):
        if backend not in BACKENDS:
            raise ConfigError(f"Unknown rasterizer backend {backend!r}; choose one of {BACKENDS}")
        if int(max_candidates) < 1024:
            raise ConfigError(f"max_candidates must be at least 1024, got {max_candidates}")
        self.backend = backend
        self.max_candidates = int(max_candidates)
        self._topologies: list = []  # [(weakref to faces, faces._version, backend, topology)]
        self._lock = threading.Lock()

    def backend_for(self, device: torch.device) -> str:
        """The concrete backend ("torch" or "nvdiffrast") used for tensors on `device`."""
        device = torch.device(device)
        if self.backend == "torch":
            return "torch"
        if self.backend == "nvdiffrast":
            if device.type != "cuda":
                raise InputError(f"The nvdiffrast backend needs CUDA tensors, got device {device}")
            if _nvdiffrast.load() is None:
                raise ConfigError("backend='nvdiffrast' but nvdiffrast.torch does not import "
                                  f"({_nvdiffrast.import_error()}); install nvdiffrast or use "
                                  "backend='auto'")
            if not _nvdiffrast.usable(device):
                raise ConfigError(f"backend='nvdiffrast' cannot rasterize on {device} "
                                  f"({_nvdiffrast.context_error(device)}); use backend='auto'")
            return "nvdiffrast"
        # auto: nvdiffrast where it works, the torch backend everywhere else.
        return "nvdiffrast" if _nvdiffrast.usable(device) else "torch"

    def rasterize(self, clip_pos: torch.Tensor, faces: torch.Tensor, resolution) -> torch.Tensor:
        """Rasterize triangles; the pixel centre decides coverage.

        Args:
            clip_pos: (B, V, 4) or (V, 4) float32 (float64 on the torch backend), clip coordinates
                (e.g. `Camera.project_to_clip`), any device the backend supports.
            faces: (F, 3) int32/int64 vertex indices, same device.
            resolution: (H, W) ints, pixels.
        Returns:
            (B, H, W, 4) float, clip_pos' dtype and device: (u, v, z/w, face_id + 1), zeros where
            empty. u, v, z/w are differentiable with respect to clip_pos.
        """
        clip_pos = _check_clip(clip_pos, "rasterize")
        faces = _check_faces(faces, clip_pos.shape[1], "rasterize")
        try:
            H, W = (int(r) for r in resolution)
        except (TypeError, ValueError):
            raise InputError(f"rasterize: resolution must be (H, W), got {resolution!r}") from None
        if H <= 0 or W <= 0:
            raise InputError(f"rasterize: resolution must be positive, got {(H, W)}")
        if faces.device != clip_pos.device:
            raise InputError(f"rasterize: faces on {faces.device}, clip_pos on {clip_pos.device}")
        if self.backend_for(clip_pos.device) == "nvdiffrast":
            return _nvdiffrast.rasterize(clip_pos, faces, H, W)
        return _torch_raster.rasterize(clip_pos, faces, H, W, self.max_candidates)

    def interpolate(self, attr: torch.Tensor, rast: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
        """Interpolate vertex attributes at every covered pixel centre.

        Args:
            attr: (V, C) or (B, V, C) float, any unit; B must match rast's batch.
            rast: (B, H, W, 4) output of `rasterize` for the same faces.
            faces: (F, 3) int32/int64.
        Returns:
            (B, H, W, C) float32 (attr's dtype on the torch backend), zeros where empty;
            differentiable in attr and, through rast's u, v, in clip_pos.
        """
        _check_rast(rast, "interpolate")
        if not torch.is_tensor(attr) or not attr.is_floating_point() or attr.dim() not in (2, 3):
            raise InputError("interpolate: attr must be a float tensor of shape (V, C) or (B, V, C)")
        if attr.dim() == 3 and attr.shape[0] == 1 and rast.shape[0] != 1:
            attr = attr[0]
        if attr.dim() == 3 and attr.shape[0] != rast.shape[0]:
            raise InputError(f"interpolate: attr has batch {attr.shape[0]}, rast has {rast.shape[0]}")
        faces = _check_faces(faces, attr.shape[-2], "interpolate")
        if self.backend_for(rast.device) == "nvdiffrast":
            return _nvdiffrast.interpolate(attr, rast, faces)
        return _torch_raster.interpolate(attr, rast, faces)

    def antialias(self, color: torch.Tensor, rast: torch.Tensor, clip_pos: torch.Tensor,
                  faces: torch.Tensor) -> torch.Tensor:
        """Blend colours across silhouette edges so that gradients reach vertex positions.

        Antialias all channels in one call (concatenate them) rather than one call each.

        Args:
            color: (B, H, W, C) float image to antialias (background already composited).
            rast: (B, H, W, 4) output of `rasterize(clip_pos, faces, ...)`.
            clip_pos: (B, V, 4) or (V, 4) float, the positions that were rasterized.
            faces: (F, 3) int32/int64, the faces that were rasterized; edge topology is cached per
                faces tensor (until it is modified in place).
        Returns:
            (B, H, W, C) float, differentiable in color and clip_pos.
        """
        _check_rast(rast, "antialias")
        clip_pos = _check_clip(clip_pos, "antialias")
        if not torch.is_tensor(color) or color.dim() != 4 or tuple(color.shape[:3]) != tuple(rast.shape[:3]):
            raise InputError(f"antialias: color must be (B, H, W, C) matching rast {tuple(rast.shape[:3])}")
        if clip_pos.shape[0] == 1 and rast.shape[0] != 1:
            clip_pos = clip_pos.expand(rast.shape[0], -1, -1)
        if clip_pos.shape[0] != rast.shape[0]:
            raise InputError(f"antialias: clip_pos has batch {clip_pos.shape[0]}, rast has {rast.shape[0]}")
        faces_checked = _check_faces(faces, clip_pos.shape[1], "antialias")
        backend = self.backend_for(rast.device)
        topology = self._topology(faces, faces_checked, backend)
        if backend == "nvdiffrast":
            return _nvdiffrast.antialias(color, rast, clip_pos, faces_checked, topology)
        return _torch_antialias.antialias(color, rast, clip_pos, faces_checked, topology)

    def _topology(self, faces, faces_long, backend):
        with self._lock:
            self._topologies = [e for e in self._topologies if e[0]() is not None]
            for ref, version, kind, topo in self._topologies:
                if ref() is faces and version == faces._version and kind == backend:
                    return topo
            topo = (_nvdiffrast.topology_hash(faces_long) if backend == "nvdiffrast"
                    else _torch_antialias.edge_topology(faces_long))
            self._topologies = (self._topologies + [(weakref.ref(faces), faces._version, backend, topo)])[-4:]
            return topo


_default: dict = {}
_default_lock = threading.Lock()


def get_rasterizer(backend: str = "auto") -> Rasterizer:
    """A shared Rasterizer per backend name (keeps nvdiffrast contexts and topology caches)."""
    with _default_lock:
        if backend not in _default:
            _default[backend] = Rasterizer(backend)
        return _default[backend]


def rasterize(clip_pos, faces, resolution, backend: str = "auto") -> torch.Tensor:
    """`Rasterizer.rasterize` on the shared rasterizer of `backend`."""
    return get_rasterizer(backend).rasterize(clip_pos, faces, resolution)


def interpolate(attr, rast, faces, backend: str = "auto") -> torch.Tensor:
    """`Rasterizer.interpolate` on the shared rasterizer of `backend`."""
    return get_rasterizer(backend).interpolate(attr, rast, faces)


def antialias(color, rast, clip_pos, faces, backend: str = "auto") -> torch.Tensor:
    """`Rasterizer.antialias` on the shared rasterizer of `backend`."""
    return get_rasterizer(backend).antialias(color, rast, clip_pos, faces)

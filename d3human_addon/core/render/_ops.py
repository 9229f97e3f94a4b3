"""Small tensor helpers for the torch backend's hot paths.

On CPU, `index_select` is several times faster than advanced indexing (`t[idx]`, `t[mask]`), and
reductions over a trailing dimension of 3 are far slower than two elementwise ops; both gaps grow
when the thread pool is contended. These helpers keep the fast forms readable.
"""
from __future__ import annotations

import torch


def take(t: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """t[idx] along dim 0 for an index tensor of any shape: (*idx.shape, *t.shape[1:])."""
    return t.index_select(0, idx.reshape(-1)).view(*idx.shape, *t.shape[1:])


def where_true(mask: torch.Tensor) -> torch.Tensor:
    """(N,) int64 flat positions of the True entries of a mask."""
    return mask.reshape(-1).nonzero().squeeze(1)


def all3(t: torch.Tensor) -> torch.Tensor:
    return t[..., 0] & t[..., 1] & t[..., 2]


def min3(t: torch.Tensor) -> torch.Tensor:
    return torch.minimum(torch.minimum(t[..., 0], t[..., 1]), t[..., 2])


def max3(t: torch.Tensor) -> torch.Tensor:
    return torch.maximum(torch.maximum(t[..., 0], t[..., 1]), t[..., 2])


def argmin3(t: torch.Tensor):
    """(min, argmin) over a last dimension of size 3 of a 2-D tensor."""
    first = t[:, 1] < t[:, 0]
    m01 = torch.where(first, t[:, 1], t[:, 0])
    last = t[:, 2] < m01
    return torch.where(last, t[:, 2], m01), torch.where(last, 2, first.long())

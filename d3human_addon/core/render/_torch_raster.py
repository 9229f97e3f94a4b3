"""Pure-torch rasterize and interpolate with nvdiffrast's output semantics (CPU and CUDA).

Coverage is found without autograd, then barycentrics are recomputed differentiably only for the
winning (pixel, triangle) pairs. Triangles are rasterized in homogeneous 2D coordinates (Olano and
Greer): with h_i = (x_i, y_i, w_i) the clip vertices and p = (px, py, 1) a pixel centre in ndc,
e_i = det[p, h_j, h_k] (i, j, k cyclic) are the perspective-correct barycentrics up to one common
factor, and e_i / det[h_0, h_1, h_2] >= 0 for all i holds exactly when the pixel's ray hits the
triangle in front of the camera. That needs no near-plane clipping for triangles that cross w = 0;
pixels whose depth z/w leaves [-1, 1] are dropped, which is nvdiffrast's near/far clipping.
"""
from __future__ import annotations

import torch

from ._ops import all3, max3, min3, take, where_true

# Candidate pixels evaluated at once; bounds the temporary memory to ~100 bytes per candidate.
DEFAULT_MAX_CANDIDATES = 1 << 20
# Triangles whose pixel bounding box fits in s x s (s from this list) are tested on a dense grid
# (pure broadcasting, no gathers); bigger ones are enumerated exactly. Measured on a 27k-face body
# at 256 and 512 px: finer classes (1, 3, 6) or rectangular ones cost more in per-class overhead
# than they save in candidates.
_TILE_SIZES = (2, 4, 8)
_ID_BITS = 31
_ID_MASK = (1 << _ID_BITS) - 1
_EMPTY = torch.iinfo(torch.int64).max


def _triangle_setup(clip: torch.Tensor, faces: torch.Tensor, H: int, W: int):
    """Per-(view, triangle) plane coefficients and pixel bounding boxes (no autograd).

    Returns:
        planes: (K, 3, 4) float; value(px, py) = px * planes[:, 0] + py * planes[:, 1] + planes[:, 2]
            gives (k_0, k_1, k_2, z/w) at ndc (px, py), with k_i = e_i / det.
        boxes: (K, 4) int64 (col0, row0, ncols, nrows), pixels, clamped to the image.
        tri: (K,) int64 flat index b * F + f of each kept triangle.
    """
    B, F = clip.shape[0], faces.shape[0]
    # (component, corner, view, face) so that every per-corner tensor below is contiguous.
    g = clip.index_select(1, faces.reshape(-1)).view(B, F, 3, 4).permute(3, 2, 0, 1).contiguous()
    x, y, z, w = g.unbind(0)                             # (3, B, F) each
    (x0, x1, x2), (y0, y1, y2), (w0, w1, w2) = x.unbind(0), y.unbind(0), w.unbind(0)
    # n_i = h_j x h_k for h = (x, y, w); written out per component because the (B, F)-sized
    # elementwise ops are several times faster than a generic cross product on (B, F, 3, 3).
    n = [(y1 * w2 - w1 * y2, w1 * x2 - x1 * w2, x1 * y2 - y1 * x2),
         (y2 * w0 - w2 * y0, w2 * x0 - x2 * w0, x2 * y0 - y2 * x0),
         (y0 * w1 - w0 * y1, w0 * x1 - x0 * w1, x0 * y1 - y0 * x1)]
    det = x0 * n[0][0] + y0 * n[0][1] + w0 * n[0][2]
    # A triangle is invisible when all its vertices lie outside the same frustum plane; this holds
    # for vertices behind the camera too, since the triangle is the convex hull in clip space.
    culled = torch.zeros_like(det, dtype=torch.bool)
    for c in (x, y, z):
        out, neg = c > w, c < -w
        culled |= (out[0] & out[1] & out[2]) | (neg[0] & neg[1] & neg[2])
    ok = ~culled & (det != 0) & torch.isfinite(det)
    inv_det = 1.0 / torch.where(ok, det, torch.ones_like(det))
    k = [[c * inv_det for c in row] for row in n]        # k_i = a px + b py + c
    z0, z1, z2 = z.unbind(0)
    zplane = [k[0][c] * z0 + k[1][c] * z1 + k[2][c] * z2 for c in range(3)]  # z/w: linear in screen
    planes = torch.stack([k[0][0], k[1][0], k[2][0], zplane[0], k[0][1], k[1][1], k[2][1], zplane[1],
                          k[0][2], k[1][2], k[2][2], zplane[2]], -1)        # (B, F, 12)

    # Pixel bounding boxes; triangles crossing w = 0 project to unbounded regions: whole image.
    vw = clip[..., 3]
    vfront = vw > 0
    vw = torch.where(vfront, vw, torch.ones_like(vw))
    big = 4.0 * (H + W)
    col = (((clip[..., 0] / vw + 1.0) * W - 1.0) * 0.5).clamp(-big, big)  # ndc -> column index
    row = (((clip[..., 1] / vw + 1.0) * H - 1.0) * 0.5).clamp(-big, big)
    col, row, vfront = (t.index_select(1, faces.reshape(-1)).view(B, F, 3) for t in (col, row, vfront))
    front = all3(vfront)
    eps = 1e-4  # keep pixels whose centre lies exactly on the box edge
    c0 = torch.where(front, torch.ceil(min3(col) - eps), 0).clamp_min(0).long()
    r0 = torch.where(front, torch.ceil(min3(row) - eps), 0).clamp_min(0).long()
    c1 = torch.where(front, torch.floor(max3(col) + eps), W - 1).clamp_max(W - 1).long()
    r1 = torch.where(front, torch.floor(max3(row) + eps), H - 1).clamp_max(H - 1).long()
    ncols, nrows = c1 - c0 + 1, r1 - r0 + 1
    keep = ok & (ncols > 0) & (nrows > 0)
    tri = where_true(keep)
    boxes = take(torch.stack([c0, r0, ncols, nrows], -1).reshape(B * F, 4), tri)
    return take(planes.reshape(B * F, 3, 4), tri), boxes, tri


def _depth_keys(zw: torch.Tensor, face: torch.Tensor) -> torch.Tensor:
    """int64 keys ordered by depth then face index: (order-preserving float32 bits << 31) | face."""
    bits = zw.to(torch.float32).contiguous().view(torch.int32)
    # Flip the magnitude bits of negatives so signed-integer order equals float order.
    bits = bits ^ ((bits >> 31) & 0x7FFFFFFF)
    return ((bits.long() + (1 << 31)) << _ID_BITS) | face


def _rasterize_tiles(zbuf, planes, boxes, tri, F, H, W, size, max_candidates, dtype):
    """Triangles whose box fits in size x size pixels: test a dense grid, no per-candidate gathers.

    Planes are evaluated incrementally from each box's corner pixel (value = origin + dx * step_x
    + dy * step_y, fused multiply-adds) on an (S, 4, T) layout: every op runs along the long
    triangle axis with per-triangle coefficients broadcast over the S = size^2 tile offsets.
    The origin is computed in the planes' float64 and the grid in `dtype`: relative to the box
    corner every term is of order one, so float32 loses nothing that matters there.
    """
    HW, S = H * W, size * size
    offs = torch.arange(S, device=planes.device)
    dxi, dyi = (offs % size)[:, None], (offs // size)[:, None]         # (S, 1)
    dx, dy = dxi.to(dtype)[:, :, None], dyi.to(dtype)[:, :, None]
    step = max(1, max_candidates // S)
    for s in range(0, tri.shape[0], step):
        pl, bx, t = planes[s:s + step], boxes[s:s + step], tri[s:s + step]
        x0 = bx[:, 0].to(pl.dtype) * (2.0 / W) + (1.0 / W - 1.0)
        y0 = bx[:, 1].to(pl.dtype) * (2.0 / H) + (1.0 / H - 1.0)
        origin = (pl[:, 2] + pl[:, 0] * x0[:, None] + pl[:, 1] * y0[:, None]).T.to(dtype)  # (4, T)
        val = torch.addcmul(origin.contiguous(), dx, (pl[:, 0] * (2.0 / W)).T.to(dtype).contiguous())
        val.addcmul_(dy, (pl[:, 1] * (2.0 / H)).T.to(dtype).contiguous())   # (S, 4, T)
        zw = val[:, 3]
        inside = torch.minimum(torch.minimum(val[:, 0], val[:, 1]), val[:, 2]) >= 0
        inside &= zw.abs() <= 1.0
        inside &= (dxi < bx[:, 2]) & (dyi < bx[:, 3])             # within the triangle's box
        flat = where_true(inside)
        ti, si = flat % t.shape[0], flat // t.shape[0]
        tt = take(t, ti)
        pix = ((tt // F) * HW + take(bx[:, 1] * W + bx[:, 0], ti)
               + take(dyi[:, 0] * W + dxi[:, 0], si))
        zbuf.scatter_reduce_(0, pix, _depth_keys(take(zw.reshape(-1), flat), tt % F), "amin")


def _rasterize_spans(zbuf, planes, boxes, tri, F, H, W, max_candidates):
    """Triangles with large boxes: enumerate each box's pixels exactly, in bounded chunks."""
    HW = H * W
    counts = boxes[:, 2] * boxes[:, 3]
    ends = counts.cumsum(0)
    ends_host = ends.cpu()  # one sync; chunk bounds are chosen on the host
    start, T = 0, tri.shape[0]
    while start < T:
        done = int(ends_host[start - 1]) if start else 0
        stop = max(int(torch.searchsorted(ends_host, done + max_candidates, right=True)), start + 1)
        cnt = counts[start:stop]
        total = int(ends_host[stop - 1]) - done
        local_tri = torch.repeat_interleave(torch.arange(stop - start, device=cnt.device), cnt,
                                            output_size=total)
        offs = torch.arange(total, device=cnt.device) - take(cnt.cumsum(0) - cnt, local_tri)
        bx = take(boxes[start:stop], local_tri)
        dy = offs // bx[:, 2]
        px, py = bx[:, 0] + offs - dy * bx[:, 2], bx[:, 1] + dy
        pl = take(planes[start:stop], local_tri)
        xs = px.to(pl.dtype) * (2.0 / W) + (1.0 / W - 1.0)
        ys = py.to(pl.dtype) * (2.0 / H) + (1.0 / H - 1.0)
        val = xs[:, None] * pl[:, 0] + ys[:, None] * pl[:, 1] + pl[:, 2]
        zw = val[:, 3]
        inside = (min3(val[:, :3]) >= 0) & (zw >= -1.0) & (zw <= 1.0)
        ci = where_true(inside)
        tt = take(tri[start:stop], take(local_tri, ci))
        pix = (tt // F) * HW + take(py, ci) * W + take(px, ci)
        zbuf.scatter_reduce_(0, pix, _depth_keys(take(zw, ci), tt % F), "amin")
        start = stop


def visible_faces(clip: torch.Tensor, faces: torch.Tensor, H: int, W: int,
                  max_candidates: int = DEFAULT_MAX_CANDIDATES):
    """Z-buffer visibility without autograd.

    Args:
        clip: (B, V, 4) float32/float64, clip coordinates.
        faces: (F, 3) int64 vertex indices.
    Returns:
        pix: (N,) int64 flat pixel index b * H * W + row * W + col of every covered pixel.
        face: (N,) int64 index of the visible face at that pixel.
    """
    with torch.no_grad():
        F = faces.shape[0]
        zbuf = torch.full((clip.shape[0] * H * W,), _EMPTY, dtype=torch.int64, device=clip.device)
        # The plane coefficients divide by the triangle's determinant, tiny for the small
        # triangles of a fine mesh: in float32 their error let ~1% of a body's pixels fall
        # through to faces behind (cracks between adjacent triangles). Set up in float64.
        planes, boxes, tri = _triangle_setup(clip.detach().double(), faces, H, W)
        extent = torch.maximum(boxes[:, 2], boxes[:, 3])
        lower = 0
        for size in _TILE_SIZES:
            sel = where_true((extent > lower) & (extent <= size))
            if sel.numel():
                _rasterize_tiles(zbuf, take(planes, sel), take(boxes, sel), take(tri, sel), F, H, W,
                                 size, max_candidates, clip.dtype)
            lower = size
        sel = where_true(extent > lower)
        if sel.numel():
            _rasterize_spans(zbuf, take(planes, sel), take(boxes, sel), take(tri, sel), F, H, W,
                             max_candidates)
        pix = where_true(zbuf != _EMPTY)
        face = take(zbuf, pix) & _ID_MASK
    return pix, face


def rasterize(clip: torch.Tensor, faces: torch.Tensor, H: int, W: int,
              max_candidates: int = DEFAULT_MAX_CANDIDATES) -> torch.Tensor:
    """nvdiffrast-style rasterization; see `rasterizer.rasterize` for the contract.

    Args:
        clip: (B, V, 4) float32/float64, clip coordinates (differentiable).
        faces: (F, 3) int64.
    Returns:
        (B, H, W, 4) clip's dtype: (u, v, z/w, face + 1), zeros where empty; u, v and z/w carry
        gradients to clip, the id channel does not.
    """
    B, V = clip.shape[0], clip.shape[1]
    pix, face = visible_faces(clip, faces, H, W, max_candidates)
    HW = H * W
    b = pix // HW
    rem = pix - b * HW
    row, col = rem // W, rem % W
    verts = take(clip.reshape(B * V, 4), take(faces, face) + (b * V)[:, None])  # (N, 3, 4)
    (x0, x1, x2), (y0, y1, y2) = verts[..., 0].unbind(-1), verts[..., 1].unbind(-1)
    (z0, z1, z2), (w0, w1, w2) = verts[..., 2].unbind(-1), verts[..., 3].unbind(-1)
    px = col.to(clip.dtype) * (2.0 / W) + (1.0 / W - 1.0)
    py = row.to(clip.dtype) * (2.0 / H) + (1.0 / H - 1.0)
    # e_i = det[p, h_j, h_k]: perspective-correct barycentrics up to a common factor.
    e0 = px * (y1 * w2 - w1 * y2) + py * (w1 * x2 - x1 * w2) + (x1 * y2 - y1 * x2)
    e1 = px * (y2 * w0 - w2 * y0) + py * (w2 * x0 - x2 * w0) + (x2 * y0 - y2 * x0)
    e2 = px * (y0 * w1 - w0 * y1) + py * (w0 * x1 - x0 * w1) + (x0 * y1 - y0 * x1)
    total = e0 + e1 + e2   # det / w of the hit point: zero only for a hit at infinity
    total = torch.where(total == 0, torch.ones_like(total), total)
    zw = (e0 * z0 + e1 * z1 + e2 * z2) / (e0 * w0 + e1 * w1 + e2 * w2)
    vals = torch.stack([e0 / total, e1 / total, zw, (face + 1).to(clip.dtype)], -1)
    out = torch.zeros(B * HW, 4, dtype=clip.dtype, device=clip.device).index_copy(0, pix, vals)
    return out.view(B, H, W, 4)


def interpolate(attr: torch.Tensor, rast: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Barycentric interpolation of vertex attributes; see `rasterizer.interpolate`.

    Args:
        attr: (V, C) or (B, V, C) float.
        rast: (B, H, W, 4) from `rasterize`.
        faces: (F, 3) int64.
    Returns:
        (B, H, W, C), zeros where empty; differentiable in attr and in rast's u, v.
    """
    B, H, W, _ = rast.shape
    flat = rast.reshape(B * H * W, 4)
    ids = flat[:, 3].detach().long()
    pix = where_true(ids > 0)
    vi = take(faces, take(ids, pix) - 1)                              # (N, 3)
    C = attr.shape[-1]
    if attr.dim() == 2:
        a = take(attr, vi)
    else:
        a = take(attr.reshape(-1, C), vi + ((pix // (H * W)) * attr.shape[1])[:, None])  # (N, 3, C)
    uv = take(flat, pix)[:, :2].to(a.dtype)
    val = a[:, 2] + uv[:, 0:1] * (a[:, 0] - a[:, 2]) + uv[:, 1:2] * (a[:, 1] - a[:, 2])
    out = torch.zeros(B * H * W, C, dtype=val.dtype, device=val.device).index_copy(0, pix, val)
    return out.view(B, H, W, C)

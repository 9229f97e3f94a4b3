"""Antialiasing: coverage accuracy, silhouette gradients, topology, winding independence."""
from __future__ import annotations

import math

import torch
import trimesh

from d3human_addon.core.render import Rasterizer, antialias, interpolate, rasterize
from d3human_addon.core.render._torch_antialias import BOUNDARY, NON_MANIFOLD, edge_topology
from d3human_addon.core.render.shading import rasterize_mesh, render_silhouette

from .conftest import look_at_camera


def _quad(x0, x1, y0, y1, zw=0.0):
    clip = torch.tensor([[x0, y0, zw, 1.0], [x1, y0, zw, 1.0], [x1, y1, zw, 1.0], [x0, y1, zw, 1.0]],
                        dtype=torch.float64)
    return clip, torch.tensor([[0, 1, 2], [0, 2, 3]])


def _mask(clip, faces, res):
    rast = rasterize(clip, faces, res, backend="torch")
    hard = (rast[..., 3:4] > 0).to(clip.dtype)
    return antialias(hard, rast, clip, faces, backend="torch")[0, ..., 0]


def test_axis_aligned_edge_gives_exact_pixel_coverage():
    W = H = 16
    for edge_px in (7.2, 7.5, 7.8, 8.4):     # right edge at this column coordinate (OpenCV pixels)
        x1 = (2 * edge_px + 1) / W - 1
        clip, faces = _quad(-0.5, x1, -0.6, 0.6)
        row = _mask(clip, faces, (H, W))[H // 2]
        # Box-filter coverage of pixel j's footprint [j - 0.5, j + 0.5] by the half-plane x < edge.
        expected = torch.tensor([min(max(edge_px - (j - 0.5), 0.0), 1.0) for j in range(W)],
                                dtype=torch.float64)
        right = slice(W // 2 - 3, W)
        assert torch.allclose(row[right], expected[right], atol=1e-9), (edge_px, row)


def test_rotated_square_area_is_accurate():
    W = H = 64
    a, r = math.radians(23.0), 0.55
    corners = [(r * math.cos(a + k * math.pi / 2), r * math.sin(a + k * math.pi / 2)) for k in range(4)]
    clip = torch.tensor([[x, y, 0.0, 1.0] for x, y in corners], dtype=torch.float64)
    faces = torch.tensor([[0, 1, 2], [0, 2, 3]])
    area_px = 2 * r * r * (W / 2) * (H / 2)                  # the square's area in pixels
    hard = (rasterize(clip, faces, (H, W), backend="torch")[..., 3] > 0).sum().item()
    soft = _mask(clip, faces, (H, W)).sum().item()
    assert abs(soft - area_px) < 0.25 * abs(hard - area_px) + 1e-3 or abs(soft - area_px) / area_px < 2e-3


def test_without_antialias_position_gradient_is_zero():
    """Coverage is piecewise constant in vertex positions: only antialias lets silhouettes move."""
    clip0, faces = _quad(-0.43, 0.37, -0.51, 0.29)
    target = _mask(*_quad(-0.3, 0.5, -0.4, 0.4), (24, 24)).detach()
    clip = clip0.clone().requires_grad_(True)
    rast = rasterize(clip, faces, (24, 24), backend="torch")
    plain = interpolate(torch.ones(4, 1, dtype=torch.float64), rast, faces, backend="torch")[0, ..., 0]
    (plain - target).square().sum().backward()
    assert clip.grad is None or clip.grad.abs().max() == 0
    clip.grad = None
    rast = rasterize(clip, faces, (24, 24), backend="torch")
    plain = interpolate(torch.ones(4, 1, dtype=torch.float64), rast, faces, backend="torch")[0, ..., 0]
    smooth = antialias(plain[None, ..., None], rast, clip, faces, backend="torch")[0, ..., 0]
    (smooth - target).square().sum().backward()
    assert clip.grad[:, :2].abs().max() > 0
    # Moving the quad right and up (toward the target) lowers the loss: the gradient says so.
    assert clip.grad[:, 0].sum() < 0 and clip.grad[:, 1].sum() < 0


def test_silhouette_optimization_recovers_translation_and_scale():
    W, H = 64, 48
    cam = look_at_camera((0.0, -4.0, 1.0), (0.0, 0.0, 1.0), W, H, focal=70.0)
    box = trimesh.creation.box(extents=(0.9, 0.5, 0.6))
    verts = torch.tensor(box.vertices, dtype=torch.float64)
    faces = torch.tensor(box.faces)
    centre = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    rasterizer = Rasterizer("torch")

    def place(shift_xz, log_scale):
        shift = torch.stack([shift_xz[0], torch.zeros_like(shift_xz[0]), shift_xz[1]])
        return verts * log_scale.exp() + centre + shift

    true_shift, true_log_scale = torch.tensor([0.21, -0.13], dtype=torch.float64), torch.tensor(0.18,
                                                                                                dtype=torch.float64)
    target = render_silhouette(rasterize_mesh(cam, place(true_shift, true_log_scale), faces,
                                              rasterizer)).detach()
    shift = torch.zeros(2, dtype=torch.float64, requires_grad=True)
    log_scale = torch.zeros((), dtype=torch.float64, requires_grad=True)
    opt = torch.optim.Adam([shift, log_scale], lr=0.02)
    for _ in range(150):
        opt.zero_grad()
        sil = render_silhouette(rasterize_mesh(cam, place(shift, log_scale), faces, rasterizer))
        (sil - target).square().mean().backward()
        opt.step()
    with torch.no_grad():
        err = (cam.world_to_pixels(place(shift, log_scale)) - cam.world_to_pixels(
            place(true_shift, true_log_scale))).norm(dim=-1).max()
    assert err < 0.01 * max(W, H), f"projected corners off by {err:.3f} px"


def test_antialias_does_not_depend_on_winding():
    cam = look_at_camera((0.5, -3.0, 1.3), (0.0, 0.0, 1.0), 40, 40, focal=60.0)
    sphere = trimesh.creation.icosphere(2, radius=0.5)
    verts = torch.tensor(sphere.vertices + [0, 0, 1.0])
    faces = torch.tensor(sphere.faces)
    flipped = faces.clone()
    flipped[::2] = flipped[::2].flip(1)                    # half the faces wound the other way
    a = render_silhouette(rasterize_mesh(cam, verts, faces, Rasterizer("torch")))
    b = render_silhouette(rasterize_mesh(cam, verts, flipped, Rasterizer("torch")))
    assert torch.allclose(a, b, atol=1e-12)
    assert ((a > 0) & (a < 1)).sum() > 20               # the silhouette is blended


def test_interior_edges_are_not_blended():
    """A flat quad split in two triangles: its diagonal is not a silhouette, so colours stay put."""
    clip, faces = _quad(-0.62, 0.58, -0.57, 0.61)
    rast = rasterize(clip, faces, (20, 20), backend="torch")
    color = interpolate(torch.rand(4, 3, dtype=torch.float64), rast, faces, backend="torch")
    out = antialias(color, rast, clip, faces, backend="torch")
    cov = torch.nn.functional.pad(rast[..., 3] > 0, (1, 1, 1, 1))
    inner = (cov[:, 1:-1, 1:-1] & cov[:, :-2, 1:-1] & cov[:, 2:, 1:-1] & cov[:, 1:-1, :-2]
             & cov[:, 1:-1, 2:])                         # covered, and so are all 4 neighbours
    assert inner.sum() > 80 and torch.equal(out[inner], color[inner])


def test_edge_topology():
    # Two triangles sharing edge (1, 2) = slot 1 of face 0 and slot 0 of face 1.
    topo = edge_topology(torch.tensor([[0, 1, 2], [2, 1, 3]]))
    assert topo.opposite.tolist() == [[BOUNDARY, 3, BOUNDARY], [0, BOUNDARY, BOUNDARY]]
    assert topo.face.tolist() == [[-1, 1, -1], [0, -1, -1]]
    assert topo.slot.tolist() == [[-1, 0, -1], [1, -1, -1]]
    # A third face on the same edge makes it non-manifold.
    topo = edge_topology(torch.tensor([[0, 1, 2], [2, 1, 3], [1, 2, 4]]))
    assert topo.opposite[0, 1] == NON_MANIFOLD and topo.opposite[1, 0] == NON_MANIFOLD
    assert topo.opposite[2, 0] == NON_MANIFOLD and topo.face[0, 1] == -1
    faces = torch.tensor(trimesh.creation.icosphere(1).faces)
    topo = edge_topology(faces)
    assert (topo.opposite >= 0).all()
    # Every neighbour points back, and the opposite vertex is the neighbour's third vertex.
    back = topo.face[topo.face, topo.slot]
    assert torch.equal(back, torch.arange(len(faces))[:, None].expand(-1, 3))
    assert torch.equal(faces[topo.face, (topo.slot + 2) % 3], topo.opposite)


def test_silhouette_found_on_finely_tessellated_mesh():
    """Contour faces are sub-pixel slivers here; the walk still finds the silhouette edges."""
    cam = look_at_camera((0.5, -3.0, 1.3), (0.0, 0.0, 1.0), 40, 40, focal=60.0)
    sphere = trimesh.creation.icosphere(3, radius=0.5)     # 1280 faces on a ~20 px disc
    frags = rasterize_mesh(cam, torch.tensor(sphere.vertices + [0, 0, 1.0]), torch.tensor(sphere.faces),
                           Rasterizer("torch"))
    sil = render_silhouette(frags)
    blended = ((sil > 0) & (sil < 1)).sum().item()
    assert blended >= 45                                 # ~56 pixels along a 20 px circle
    r = 0.5 / (0.5 ** 2 + 3.0 ** 2 + 0.3 ** 2) ** 0.5    # sin of the contour cone half angle
    disc = math.pi * (60.0 * r / (1 - r * r) ** 0.5) ** 2
    assert abs(sil.sum().item() - disc) < 0.01 * disc

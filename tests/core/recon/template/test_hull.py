"""The canonical visual hull: where the input motion carries a point into the masks."""

import math

import numpy as np
import torch

from d3human_addon.core.recon.template.hull import dilate_masks, silhouette_hull, view_coverage
from d3human_addon.core.render import Camera

SIZE, FOCAL = 96, 120.0
CENTRE, RADIUS = np.array([0.3, 0.0, 1.0]), 0.15   # a ball held off the turning axis


def camera():
    """Fixed OpenCV camera 3 m in front (-y), looking along +y at height 1 m (world Z up)."""
    R = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])      # rows: right, down, forward
    w2c = np.eye(4)
    w2c[:3, :3], w2c[:3, 3] = R, -R @ np.array([0.0, -3.0, 1.0])
    K = np.array([[FOCAL, 0, (SIZE - 1) / 2], [0, FOCAL, (SIZE - 1) / 2], [0, 0, 1.0]])
    return Camera(torch.tensor(K), torch.tensor(w2c), SIZE, SIZE)


def turning(frames):
    """(N, 1, 4, 4): one bone turning a full circle about the vertical axis."""
    T = np.tile(np.eye(4), (frames, 1, 1, 1))
    for f in range(frames):
        a = 2 * math.pi * f / frames
        T[f, 0, :2, :2] = [[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]
    return torch.tensor(T, dtype=torch.float32)


def ball_masks(cam, transforms):
    """(N, H, W) person coverage of the posed ball, exact per pixel centre (ray distance)."""
    v, u = np.mgrid[0:SIZE, 0:SIZE].astype(np.float64)
    origin, direction = cam.pixels_to_rays(torch.tensor(np.stack([u, v], -1).reshape(-1, 2)))
    origin, direction = origin.reshape(-1, 3).numpy(), direction.reshape(-1, 3).numpy()
    direction = direction / np.linalg.norm(direction, axis=1, keepdims=True)
    masks = []
    for T in transforms.numpy()[:, 0]:
        c = T[:3, :3] @ CENTRE + T[:3, 3]
        along = ((c - origin) * direction).sum(1)
        miss = np.linalg.norm(origin + along[:, None] * direction - c, axis=1)
        masks.append((miss < RADIUS).reshape(SIZE, SIZE))
    return torch.tensor(np.array(masks), dtype=torch.float32)


def test_the_hull_holds_the_ball_and_carves_away_what_any_view_sees_empty():
    cam, transforms = camera(), turning(12)
    inside = dilate_masks(ball_masks(cam, transforms), 1)
    rng = np.random.default_rng(0)
    points = CENTRE + rng.uniform(-0.4, 0.4, (20000, 3))
    distance = np.linalg.norm(points - CENTRE, axis=1)
    one_bone = torch.zeros(len(points), 1, dtype=torch.long)
    keep = silhouette_hull(torch.tensor(points, dtype=torch.float32), one_bone,
                           torch.ones(len(points), 1), transforms, cam, inside, vote=0.8)
    assert keep[distance < 0.9 * RADIUS].all()
    assert not keep[distance > 1.5 * RADIUS].any()
    # The motion matters: the mirror image of the ball (same distance from the turning
    # axis, never in any mask once the ball has turned) is not part of the hull.
    mirrored = points * np.array([-1, 1, 1])
    keep_mirror = silhouette_hull(torch.tensor(mirrored, dtype=torch.float32), one_bone,
                                  torch.ones(len(points), 1), transforms, cam, inside, vote=0.8)
    assert not keep_mirror.any()
    # A lower vote keeps more (fewer views must agree), never less.
    loose = silhouette_hull(torch.tensor(points, dtype=torch.float32), one_bone,
                            torch.ones(len(points), 1), transforms, cam, inside, vote=0.5)
    assert loose.sum() > keep.sum() and (loose | ~keep).all()


def test_points_most_frames_cannot_see_are_not_kept():
    cam, transforms = camera(), turning(12)
    inside = torch.ones(12, SIZE, SIZE, dtype=torch.bool)        # everything is person
    behind = torch.tensor([[0.0, -4.0, 1.0], [0.0, 0.0, 1.0]])    # behind the camera / at centre
    keep = silhouette_hull(behind, torch.zeros(2, 1, dtype=torch.long), torch.ones(2, 1),
                           turning(1).expand(12, -1, -1, -1) * 0 + torch.eye(4), cam, inside, 1.0)
    assert keep.tolist() == [False, True]


def test_dilation_grows_a_pixel_to_a_square():
    person = torch.zeros(1, 9, 9)
    person[0, 4, 4] = 1.0
    grown = dilate_masks(person, 2)
    assert grown.sum() == 25 and grown[0, 2:7, 2:7].all()
    assert dilate_masks(person, 0).sum() == 1


def test_view_coverage_counts_the_azimuth_the_camera_goes_round():
    w2c = camera().world_to_camera
    assert abs(view_coverage(turning(24)[:, 0], w2c) - 345.0) < 1e-6     # 24 views, 15 deg apart
    assert view_coverage(turning(1).expand(24, -1, -1, -1)[:, 0], w2c) == 0.0   # never turns
    half = turning(24)[:12, 0]                                    # half a turn, 12 views
    assert abs(view_coverage(half, w2c) - 165.0) < 1e-6

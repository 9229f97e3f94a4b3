"""Pin weights on surfaces of revolution around a cylinder body: a skirt hangs from its
waistband, leggings from the waistband and tight cuffs, a cape from the shoulders."""

import numpy as np
import pytest

from d3human_addon.core.errors import InputError
from d3human_addon.core.geometry.pinning import boundary_loops, pin_weights

SEGMENTS = 48
BODY_R = 0.15
HUG, WIDTH = 0.02, 0.045


def revolve(radii, heights, center=(0.0, 0.0), top_pole=None):
    """Rings of a profile (radius, height per ring, top ring first) around a vertical axis;
    open at both ends, or closed on top by a pole at height `top_pole`."""
    angles = np.linspace(0, 2 * np.pi, SEGMENTS, endpoint=False)
    verts = [[center[0] + r * np.cos(a), center[1] + r * np.sin(a), z]
             for r, z in zip(radii, heights) for a in angles]
    faces = []
    for ring in range(len(radii) - 1):
        for s in range(SEGMENTS):
            a, b = ring * SEGMENTS + s, ring * SEGMENTS + (s + 1) % SEGMENTS
            c, d = a + SEGMENTS, b + SEGMENTS
            faces += [[a, c, b], [b, c, d]]
    if top_pole is not None:
        pole = len(verts)
        verts.append([center[0], center[1], top_pole])
        faces += [[pole, s, (s + 1) % SEGMENTS] for s in range(SEGMENTS)]
    return np.array(verts), np.array(faces)


def body_cylinder(center=(0.0, 0.0), z0=0.0, z1=1.0, rings=11):
    """A closed cylinder of radius BODY_R: a tube with both ends capped by poles."""
    verts, faces = revolve(np.full(rings, BODY_R), np.linspace(z1, z0, rings), center, z1)
    bottom = len(verts)
    last = (rings - 1) * SEGMENTS
    verts = np.vstack([verts, [[center[0], center[1], z0]]])
    faces = np.vstack([faces, [[bottom, last + (s + 1) % SEGMENTS, last + s]
                               for s in range(SEGMENTS)]])
    return verts, faces


def skirt(rings=40):
    """Hugs the body (1 cm off) over its top 10 cm, then flares to 32 cm at the hem."""
    z = np.linspace(0.9, 0.4, rings)
    r = np.where(z >= 0.8, BODY_R + 0.01, BODY_R + 0.01 + (0.8 - z) / 0.4 * 0.16)
    return revolve(r, z)


def test_skirt_is_pinned_at_the_waistband_only():
    verts, faces = skirt()
    w = pin_weights(verts, faces, *body_cylinder(), hug=HUG, width=WIDTH)
    z = verts[:, 2]
    assert (w > 0).mean() < 0.2
    assert (w[z >= 0.9 - WIDTH + 1e-6] == 1.0).all()          # the waistband band
    assert (w[z < 0.9 - 2 * WIDTH - 0.02] == 0.0).all()       # everything past the falloff
    # One column from the waist down: the weight never grows again.
    column = w[::SEGMENTS]
    assert (np.diff(column) <= 1e-12).all() and column[-1] == 0


def test_tight_top_and_loose_bottom_pins_the_top_only():
    z = np.linspace(0.9, 0.3, 31)
    r = np.where(z >= 0.75, BODY_R + 0.005, BODY_R + 0.08)     # a step out to loose
    verts, faces = revolve(r, z)
    w = pin_weights(verts, faces, *body_cylinder(), hug=HUG, width=WIDTH)
    assert (w[verts[:, 2] >= 0.9 - WIDTH + 1e-6] == 1.0).all()
    assert (w[verts[:, 2] < 0.75] == 0.0).all()


def test_leggings_hang_from_the_waistband_and_tight_cuffs_not_everywhere():
    z = np.linspace(0.9, 0.1, 41)
    verts, faces = revolve(np.full(len(z), BODY_R + 0.005), z)
    w = pin_weights(verts, faces, *body_cylinder(), hug=HUG, width=WIDTH)
    zv = verts[:, 2]
    assert (w[zv >= 0.9 - WIDTH + 1e-6] == 1.0).all()          # waistband
    assert (w[zv <= 0.1 + WIDTH - 1e-6] == 1.0).all()          # the cuff hugs all round
    assert (w[(zv > 0.1 + 2 * WIDTH + 0.02) & (zv < 0.9 - 2 * WIDTH - 0.02)] == 0.0).all()
    assert (w > 0).mean() < 0.3


def test_a_small_hole_in_a_hugging_part_holds_nothing():
    """Leggings with one quad missing mid-thigh: the hole's rim hugs all round, but it is
    a hole (4 edges, about 8 cm), not a cuff."""
    z = np.linspace(0.9, 0.1, 41)
    verts, faces = revolve(np.full(len(z), BODY_R + 0.005), z)
    hole = 20 * SEGMENTS * 2                                 # the first quad of ring 20
    faces = np.delete(faces, [hole, hole + 1], axis=0)
    labels, lengths = boundary_loops(verts, faces)
    assert len(lengths) == 3 and np.sort(lengths)[0] < 0.1
    w = pin_weights(verts, faces, *body_cylinder(), hug=HUG, width=WIDTH)
    assert (w[(verts[:, 2] > 0.3) & (verts[:, 2] < 0.7)] == 0.0).all()


def test_boundary_loops_of_a_tube_are_its_two_rims():
    verts, faces = revolve(np.full(5, 0.2), np.linspace(1.0, 0.0, 5))
    labels, lengths = boundary_loops(verts, faces)
    polygon = 2 * SEGMENTS * 0.2 * np.sin(np.pi / SEGMENTS)
    np.testing.assert_allclose(lengths, [polygon, polygon])
    assert (labels[:SEGMENTS] == labels[0]).all() and (labels[-SEGMENTS:] == labels[-1]).all()
    assert labels[0] != labels[-1] and (labels[SEGMENTS:-SEGMENTS] == -1).all()


def test_each_piece_of_one_object_hangs_from_its_own_top():
    """Two tubes in one mesh around two legs, their tops at different heights: each is
    pinned at its own top, not only the higher one."""
    left_body = body_cylinder((-0.3, 0.0))
    right_body = body_cylinder((0.3, 0.0))
    body_v = np.vstack([left_body[0], right_body[0]])
    body_f = np.vstack([left_body[1], right_body[1] + len(left_body[0])])
    zl, zr = np.linspace(0.9, 0.3, 31), np.linspace(0.6, 0.2, 21)
    left = revolve(np.where(zl >= 0.8, BODY_R + 0.005, BODY_R + 0.1), zl, (-0.3, 0.0))
    right = revolve(np.where(zr >= 0.5, BODY_R + 0.005, BODY_R + 0.1), zr, (0.3, 0.0))
    verts = np.vstack([left[0], right[0]])
    faces = np.vstack([left[1], right[1] + len(left[0])])
    w = pin_weights(verts, faces, body_v, body_f, hug=HUG, width=WIDTH)
    on_right = np.arange(len(verts)) >= len(left[0])
    z = verts[:, 2]
    assert (w[~on_right & (z >= 0.9 - WIDTH + 1e-6)] == 1.0).all()
    assert (w[on_right & (z >= 0.6 - WIDTH + 1e-6)] == 1.0).all()
    assert (w[on_right & (z < 0.5)] == 0.0).all() and (w[~on_right & (z < 0.8)] == 0.0).all()


def test_cape_without_a_top_loop_hangs_from_the_shoulders():
    """A disk resting 1 cm above the body's flat top, then a loose drape: its only loop is
    the hem, so the hugging, upward-facing top holds it."""
    rings = np.linspace(0.0, BODY_R + 0.01, 6)[1:]
    z = np.linspace(1.0, 0.5, 21)[1:]
    radii = np.concatenate([rings, BODY_R + 0.01 + (1.0 - z) * 0.3])
    heights = np.concatenate([np.full(len(rings), 1.01), z])
    verts, faces = revolve(radii, heights, top_pole=1.01)
    w = pin_weights(verts, faces, *body_cylinder(), hug=HUG, width=WIDTH)
    assert (w[verts[:, 2] > 1.005] == 1.0).all()                 # the top holds
    assert (w[verts[:, 2] < 1.0 - 2 * WIDTH] == 0.0).all()       # the drape swings
    assert len(boundary_loops(verts, faces)[1]) == 1


def test_piece_held_nowhere_hangs_from_its_top_loop():
    z = np.linspace(0.9, 0.3, 31)
    verts, faces = revolve(np.full(len(z), BODY_R + 0.15), z)  # 15 cm off the body
    w = pin_weights(verts, faces, *body_cylinder(), hug=HUG, width=WIDTH)
    assert (w[verts[:, 2] >= 0.9 - WIDTH + 1e-6] == 1.0).all()
    assert (w[verts[:, 2] < 0.9 - 2 * WIDTH - 0.02] == 0.0).all()


def test_bad_settings_and_meshes_are_input_errors():
    verts, faces = skirt(10)
    body = body_cylinder()
    with pytest.raises(InputError, match=r"pin band: .*width=0"):
        pin_weights(verts, faces, *body, hug=HUG, width=0.0)
    with pytest.raises(InputError, match=r"garment faces index vertices outside \[0, 5\)"):
        pin_weights(verts[:5], faces, *body, hug=HUG, width=WIDTH)
    with pytest.raises(InputError, match=r"body vertices must have shape \(V, 3\)"):
        pin_weights(verts, faces, body[0][:, :2], body[1], hug=HUG, width=WIDTH)

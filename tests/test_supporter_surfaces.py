"""Giving a table's top back from a chair's mask (backend/perception/support_plane.py,
`return_supporter_surfaces`), on a ray-cast scene with analytic masks.

The camera looks level along +z (optical frame: y down, so up is -y). A table top 0.3 m below
the camera spans z 1-2 m; the back of a chair pushed under it stands at z 2.05 m and rises above
its far edge; a magazine lies flat on the top. The chair's detector box covers the strip of table
top in front of the back, as on the 7-Scenes kitchen.
"""

from __future__ import annotations

import numpy as np

from backend.perception.mask_overlaps import make_masks_exclusive
from backend.perception.mask_overlaps import SupporterSurfaceConfig, return_supporter_surfaces
from backend.perception.support_plane import SupportPlaneConfig
from shared.camera import CameraIntrinsics

K = CameraIntrinsics(width=160, height=120, fx=150.0, fy=150.0, cx=79.5, cy=59.5)
UP = np.array([0.0, -1.0, 0.0])


def chair_behind_table():
    """(depth, table pixels, chair pixels, magazine pixels) of the scene in the module docstring."""
    v, u = np.mgrid[0 : K.height, 0 : K.width].astype(float)
    dx, dy = (u - K.cx) / K.fx, (v - K.cy) / K.fy  # ray direction (dx, dy, 1): t is the depth
    down = np.where(dy > 0, dy, np.nan)
    with np.errstate(invalid="ignore"):
        t_table = 0.3 / down
        t_magazine = 0.29 / down
    table = (np.abs(t_table * dx) <= 0.6) & (t_table >= 1.0) & (t_table <= 2.0)
    magazine = (t_magazine * dx >= 0.3) & (t_magazine * dx <= 0.5) & (t_magazine >= 1.3) & (t_magazine <= 1.6)
    chair = (np.abs(2.05 * dx) <= 0.2) & (2.05 * dy >= -0.1) & (2.05 * dy <= 0.5)
    depth = np.zeros((K.height, K.width), np.float32)
    depth[chair] = 2.05
    table &= ~magazine
    depth[table] = t_table[table]  # nearer than the chair wherever both are hit
    depth[magazine] = t_magazine[magazine]
    chair &= ~table & ~magazine
    return depth, table, chair, magazine


def test_the_strip_of_table_in_a_chairs_box_goes_back_to_the_table():
    depth, table, chair, magazine = chair_behind_table()
    box = np.zeros_like(chair)
    box[50:101, 62:98] = True
    chair_mask = box & (depth > 0)  # what a depth band around the back takes: the back and the strip
    table_mask = table | magazine  # a table's mask grows over what lies on it
    assert (chair_mask & table).sum() > 200
    masks = [table_mask, chair_mask, magazine]
    table_after, chair_after, magazine_after = return_supporter_surfaces(
        masks, depth, K, UP, SupportPlaneConfig(), SupporterSurfaceConfig())
    np.testing.assert_array_equal(chair_after, chair_mask & chair)  # exactly the back
    np.testing.assert_array_equal(table_after, table_mask)
    np.testing.assert_array_equal(magazine_after, magazine)  # flat on the top: it keeps its pixels
    # Control: exclusive masks alone give the strip to the smaller mask, the chair.
    (_, exclusive_chair), = [(b, m) for b, m in make_masks_exclusive(list(zip("tcm", masks)), 0.3) if b == "c"]
    assert (exclusive_chair & table).sum() == (chair_mask & table).sum()
    (_, after_both), = [(b, m) for b, m in make_masks_exclusive(list(zip("tcm", [table_after, chair_after,
                                                                                  magazine_after])), 0.3) if b == "c"]
    assert not (after_both & table).any()


def test_nothing_moves_when_off_when_up_is_wrong_or_when_the_larger_mask_is_small():
    depth, table, chair, magazine = chair_behind_table()
    chair_mask = np.zeros_like(chair)
    chair_mask[50:101, 62:98] = True
    chair_mask &= depth > 0
    masks = [table | magazine, chair_mask]
    for config, up in ((SupporterSurfaceConfig(enabled=False), UP),
                       (SupporterSurfaceConfig(), np.array([0.0, 0.0, 1.0])),  # no level plane along the view axis
                       (SupporterSurfaceConfig(min_extent_m=5.0), UP)):  # the table counts as small
        result = return_supporter_surfaces(masks, depth, K, up, SupportPlaneConfig(), config)
        for before, after in zip(masks, result):
            np.testing.assert_array_equal(before, after)
    # A mask that lies wholly on the top is left whole even when it is not flat enough to keep it:
    # removing everything would only lose the detection.
    strip = table & chair_mask
    result = return_supporter_surfaces([table | magazine, strip], depth, K, UP, SupportPlaneConfig(),
                                       SupporterSurfaceConfig(max_flat_fraction=0.0))
    np.testing.assert_array_equal(result[1], strip)

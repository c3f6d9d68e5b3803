"""Gap filling (rbm_addon.gap_fill, docs/refine.md "Gaps", "Re-seeding"): which joint-frames a
hidden plate leaves unseen, their slerp between the frames either side, checked by hand near 0
and π, and the run masks re-seeding uses."""
import numpy as np
import pytest

from rbm_addon.body import JOINT_NAMES
from rbm_addon.gap_fill import fill_unseen, runs_that_gain, short_runs, unseen_mask
from rbm_addon.layout import preset
from rbm_addon.rotations import axis_angle_to_quat, geodesic_angle

J = {n: i for i, n in enumerate(JOINT_NAMES)}
LAYOUT = preset("rbm-all")


def _about(axis, degrees):
    """Axis-angle [T,3] of turns by ``degrees`` [T] about the unit ``axis``."""
    return np.radians(np.asarray(degrees, dtype=float))[:, None] * np.asarray(axis, dtype=float)


def _angle_to(pose, expected):
    return np.degrees(geodesic_angle(axis_angle_to_quat(pose), axis_angle_to_quat(expected)))


@pytest.mark.parametrize("first, last", [(0.0, 0.5), (10.0, 40.0), (170.0, 190.0), (179.0, 181.0)])
def test_a_gap_is_the_slerp_between_the_frames_either_side(first, last):
    """About one axis slerp turns the angle linearly in time along the shorter arc; across π the
    axis-angle vector flips side, which the comparison as rotations does not see."""
    axis = np.array([1.0, 2.0, -2.0]) / 3.0
    pose = np.zeros((10, 24, 3))
    pose[:, J["left_wrist"]] = _about(axis, np.linspace(first, last, 10) + 25.0 * np.sin(np.arange(10)))
    pose[2, J["left_wrist"]] = _about(axis, [first])[0]
    pose[7, J["left_wrist"]] = _about(axis, [last])[0]
    unseen = np.zeros((10, 24), dtype=bool)
    unseen[3:7, J["left_wrist"]] = True
    out = fill_unseen(pose, unseen)
    expected = _about(axis, first + (np.arange(3, 7) - 2) / 5.0 * (last - first))
    assert _angle_to(out[3:7, J["left_wrist"]], expected).max() < 1e-6
    keep = ~unseen
    np.testing.assert_array_equal(out[keep], pose[keep])


def test_a_gap_at_either_end_holds_the_one_frame_it_has_and_a_never_seen_joint_is_left():
    rng = np.random.default_rng(3)
    pose = rng.normal(size=(12, 24, 3)) * 0.5
    unseen = np.zeros((12, 24), dtype=bool)
    unseen[:4, J["head"]] = True              # hidden from the start
    unseen[9:, J["left_ankle"]] = True        # hidden to the end
    unseen[:, J["right_wrist"]] = True        # never seen: nothing to fill from
    out = fill_unseen(pose, unseen)
    assert _angle_to(out[:4, J["head"]], np.repeat(pose[4:5, J["head"]], 4, axis=0)).max() < 1e-6
    assert _angle_to(out[9:, J["left_ankle"]], np.repeat(pose[8:9, J["left_ankle"]], 3, axis=0)).max() < 1e-6
    np.testing.assert_array_equal(out[:, J["right_wrist"]], pose[:, J["right_wrist"]])
    np.testing.assert_array_equal(out[4:, J["head"]], pose[4:, J["head"]])


def test_only_the_joints_no_remaining_plate_sees_are_unseen():
    """The hand plate hidden: the wrist (nothing below it is plated); the forearm plate hidden:
    nothing (the hand plate below still moves the elbow); the head plate hidden: neck and head."""
    valid = np.ones((20, len(LAYOUT)), dtype=bool)
    valid[5:9, LAYOUT.names.index("l_hand")] = False
    valid[10:12, LAYOUT.names.index("r_forearm")] = False
    valid[14:16, LAYOUT.names.index("head")] = False
    mask = unseen_mask(valid, LAYOUT)
    expected = np.zeros((20, 24), dtype=bool)
    expected[5:9, J["left_wrist"]] = True
    expected[14:16, [J["neck"], J["head"]]] = True
    np.testing.assert_array_equal(mask, expected)
    valid[:, LAYOUT.names.index("l_foot")] = False      # a plate the take never has: no gap
    assert not unseen_mask(valid, LAYOUT)[:, J["left_ankle"]].any()


def test_short_runs_keep_only_the_runs_no_longer_than_asked():
    mask = np.zeros((12, 2), dtype=bool)
    mask[1:3, 0] = mask[5:10, 0] = True        # runs of 2 and 5
    mask[:4, 1] = mask[11:, 1] = True          # runs touching either end: 4 and 1
    expected = np.zeros_like(mask)
    expected[1:3, 0] = expected[11:, 1] = True
    np.testing.assert_array_equal(short_runs(mask, 3), expected)
    np.testing.assert_array_equal(short_runs(mask, 5), mask)
    assert not short_runs(mask, 0).any()


def test_a_reseeded_stretch_is_kept_only_where_it_fits_the_plates_better():
    """Per joint column, a run of the mask survives when its frames' gains sum above zero."""
    mask = np.zeros((8, 2), dtype=bool)
    mask[1:4, 0] = mask[5:7, 0] = True        # runs over frames 1-3 (gain +1) and 5-6 (gain -1)
    mask[2:6, 1] = True                        # one run over frames 2-5: gain 2 - 3 + 0 + 2 = +1
    gain = np.array([9.0, 2.0, 2.0, -3.0, 0.0, 2.0, -3.0, 9.0])
    expected = mask.copy()
    expected[5:7, 0] = False
    np.testing.assert_array_equal(runs_that_gain(mask, gain), expected)
    np.testing.assert_array_equal(runs_that_gain(mask, -gain)[:, 1], False)

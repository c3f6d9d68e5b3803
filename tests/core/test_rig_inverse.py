"""Reading SMPL motion back from pose-bone keys: the inverses in rbm_addon.rig."""
import numpy as np

from rbm_addon import rig
from rbm_addon import rotations as R


def test_pose_bone_values_round_trip_to_smpl_locals_and_trans():
    rng = np.random.default_rng(2)
    local = R.axis_angle_to_quat(rng.normal(scale=0.8, size=(6, 24, 3)))
    rest = R.quat_normalize(rng.normal(size=(24, 4)))
    pose = rig.pose_bone_quaternions(local, rest)
    back = rig.smpl_local_quaternions(pose, rest)
    np.testing.assert_allclose(R.geodesic_angle(back, local), 0, atol=1e-7)
    trans = rng.normal(size=(6, 3))
    loc = rig.root_bone_locations(trans, rest[0])
    np.testing.assert_allclose(rig.trans_from_root_locations(loc, rest[0]), trans, atol=1e-12)
    # Hand-computed: with a world-aligned root bone, core +Y (up) is Blender +Z.
    ident = np.array([1.0, 0, 0, 0])
    np.testing.assert_allclose(rig.root_bone_locations([[0, 1.0, 0]], ident), [[0, 0, 1.0]], atol=1e-12)
    np.testing.assert_allclose(rig.trans_from_root_locations([[0, 0, 1.0]], ident), [[0, 1.0, 0]], atol=1e-12)

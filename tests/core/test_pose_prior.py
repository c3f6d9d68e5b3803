"""The anatomical pose prior of refinement (rbm_addon.pose_prior, docs/refine.md): its
Gauss-Newton terms against finite differences of the energy, and what the hinge term does in a
fit (knees and elbows that are hinges come out as hinges from noisy plates)."""
import numpy as np
import pytest

from rbm_addon.body import JOINT_NAMES, load_body
from rbm_addon.layout import preset
from rbm_addon.pose_prior import GROUPS, HINGES, add_prior_terms, load_prior
from rbm_addon.refine import RefineWeights, refine, right_jacobian_inverse
from rbm_addon.rotations import (axis_angle_to_quat, matrix_to_axis_angle, axis_angle_to_matrix,
                                 quat_multiply, quat_to_axis_angle)
from rbm_addon.synthesis import synthesize
from rbm_addon.tracks import RigidBodyTracks, SmplMotion

J = {n: i for i, n in enumerate(JOINT_NAMES)}
LAYOUT = preset("rbm-all")


def _energy(pose, take_mean, prior, hinge, groups, within):
    """The prior's energy written out from its arrays (independent of add_prior_terms)."""
    e = np.zeros(len(pose))
    for joints, mean, precision, within_precision in prior["groups"].values():
        z = pose[:, list(joints)].reshape(len(pose), -1)
        r, d = z - mean, z - take_mean[list(joints)].reshape(-1)
        e += 0.5 * np.einsum("ti,ij,tj->t", r, precision / groups ** 2, r)
        e += 0.5 * np.einsum("ti,ij,tj->t", d, within_precision / within ** 2, d)
    for (joint, axis, _), sigma in zip(HINGES, prior["hinge_sigma"]):
        off = [k for k in range(3) if k != axis]
        e += 0.5 * np.sum((pose[:, joint, off] / (hinge * sigma)) ** 2, axis=-1)
    return e


def _turned(pose, joint, axis, h):
    out = pose.copy()
    out[:, joint] = matrix_to_axis_angle(axis_angle_to_matrix(pose[:, joint])
                                         @ axis_angle_to_matrix(h * np.eye(3)[axis]))
    return out


@pytest.mark.parametrize("scale", [0.05, 0.6])
def test_prior_gradient_matches_finite_differences_of_its_energy(scale):
    """−g of add_prior_terms is the gradient of the energy w.r.t. each joint's right increment;
    H is symmetric positive semi-definite; joints the prior does not cover get nothing."""
    rng = np.random.default_rng(4)
    prior = load_prior()
    active = [j for j in range(1, 22) if j not in (J["left_foot"], J["right_foot"])]
    pose = rng.normal(size=(3, 24, 3)) * scale
    take_mean = rng.normal(size=(24, 3)) * scale
    n = 3 + 3 * len(active)
    H, g = np.zeros((3, n, n)), np.zeros((3, n))
    weights = dict(hinge=1.5, groups=2.0, within=3.0)
    add_prior_terms(H, g, pose, active, right_jacobian_inverse(pose[:, active]), take_mean, prior=prior,
                    **weights)
    h, numeric = 1e-6, np.zeros((3, n))
    for a, joint in enumerate(active):
        for axis in range(3):
            up = _energy(_turned(pose, joint, axis, h), take_mean, prior, **weights)
            down = _energy(_turned(pose, joint, axis, -h), take_mean, prior, **weights)
            numeric[:, 3 + 3 * a + axis] = (up - down) / (2 * h)
    np.testing.assert_allclose(-g, numeric, atol=1e-5 * max(1.0, np.abs(numeric).max()))
    np.testing.assert_allclose(H, np.swapaxes(H, 1, 2), atol=1e-9)
    assert np.linalg.eigvalsh(H).min() > -1e-9
    covered = {j for joints in GROUPS.values() for j in joints} | {j for j, _, _ in HINGES}
    idle = [3 + 3 * a + k for a, j in enumerate(active) if j not in covered for k in range(3)]
    assert idle and not np.any(g[:, idle]) and not np.any(H[:, idle])
    H0, g0 = np.zeros_like(H), np.zeros_like(g)
    add_prior_terms(H0, g0, pose, active, right_jacobian_inverse(pose[:, active]), take_mean, prior=prior,
                    hinge=0, groups=0, within=0)
    assert not np.any(H0) and not np.any(g0)


def test_learned_hinges_are_tight_and_groups_cover_the_split_joints():
    prior = load_prior()
    assert np.degrees(prior["hinge_sigma"]).max() < 3.0        # knees, elbows: near-hinges
    for joints, mean, precision, within in prior["groups"].values():
        assert mean.shape == (3 * len(joints),) and precision.shape == within.shape == (3 * len(joints),) * 2
        assert np.linalg.eigvalsh(precision).min() > 0 and np.linalg.eigvalsh(within).min() > 0


def test_hinge_prior_keeps_noisy_knees_and_elbows_hinged():
    """Truth: knees and elbows are exact hinges. Plates with 3° / 3 mm noise per frame: with the
    hinge term the fitted knees and elbows turn off their axis far less than without it."""
    body = load_body("open")
    rng = np.random.default_rng(7)
    frames = 30
    t = np.arange(frames)[:, None] / 60.0
    pose = np.zeros((frames, 24, 3))
    pose[:, 1:22] = rng.normal(size=(1, 21, 3)) * 0.1
    for joint, axis, sign in HINGES:
        pose[:, joint] = 0.0
        pose[:, joint, axis] = -sign * (0.7 + 0.3 * np.sin(3 * t[:, 0] + joint))
    trans = np.concatenate([0 * t, 0.9 + 0 * t, 0.3 * t], axis=1)
    betas = rng.normal(size=10) * 0.5
    truth = SmplMotion(betas, pose, trans, 60.0)
    clean = synthesize(body, LAYOUT, betas, pose, trans)
    noise = axis_angle_to_quat(rng.normal(size=clean.positions.shape) * np.radians(3.0))
    tracks = RigidBodyTracks(clean.names, 60.0, clean.positions + rng.normal(size=clean.positions.shape) * 0.003,
                             quat_multiply(clean.quaternions, noise), clean.valid)
    start_pose = pose.copy()
    kick = axis_angle_to_quat(rng.normal(size=(1, 24, 3)) * np.radians(8.0))
    start_pose[:, 1:22] = quat_to_axis_angle(quat_multiply(axis_angle_to_quat(pose), kick))[:, 1:22]
    start = SmplMotion(betas, start_pose, trans, 60.0)
    plain = dict(anatomy=0, anatomy_within=0, smooth_hz=0, betas=0)

    def off_axis(weights):
        out = refine(start, tracks, body, LAYOUT, weights=RefineWeights(**weights), iterations=4)
        return np.degrees(np.mean([np.abs(out.poses[:, j, [k for k in range(3) if k != axis]]).mean()
                                   for j, axis, _ in HINGES]))

    hinged, free = off_axis(dict(plain, hinge=1.0)), off_axis(dict(plain, hinge=0))
    assert free > 1.0                      # the noise does turn an unconstrained knee off its axis
    assert hinged < 0.3 * free

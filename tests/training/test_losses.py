"""Losses: the geodesic proxy of paper Eq. 13 against independent references, its sign invariance
and finite gradients at 0 and near π; the baselines; the torch rotation conversions."""
import numpy as np
import pytest
import torch

from rbm_addon import rotations as R
from training import losses as L

RNG = np.random.default_rng(3)


def random_aa(n, max_angle=np.pi):
    axis = RNG.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    return axis * RNG.uniform(0, max_angle, size=(n, 1))


def t(x):
    return torch.tensor(x, dtype=torch.float64)


def test_geodesic_loss_equals_4_sin2_half_angle():
    a, b = random_aa(500), random_aa(500)
    angle = R.geodesic_angle(R.axis_angle_to_quat(a), R.axis_angle_to_quat(b))  # independent (numpy)
    per = [float(L.geodesic_loss(t(a[i:i + 1]), t(b[i:i + 1]))) for i in range(500)]
    np.testing.assert_allclose(per, 4 * np.sin(angle / 2) ** 2, atol=1e-10)
    # = ½‖R1 − R2‖²_F (docs/field_notes.md, "The geodesic loss, exactly")
    frob = 0.5 * np.sum((R.axis_angle_to_matrix(a) - R.axis_angle_to_matrix(b)) ** 2, axis=(1, 2))
    np.testing.assert_allclose(per, frob, atol=1e-10)


def test_geodesic_loss_zero_at_equality_and_sign_invariant():
    a = random_aa(100)
    assert float(L.geodesic_loss(t(a), t(a))) == pytest.approx(0.0, abs=1e-12)
    # the same rotation written with the other quaternion sign: angle 2π - θ about -axis
    theta = np.linalg.norm(a, axis=1, keepdims=True)
    other = -a / theta * (2 * np.pi - theta)
    assert float(L.geodesic_loss(t(other), t(a))) == pytest.approx(0.0, abs=1e-12)
    q = L.axis_angle_to_quat(t(a))
    q_other = L.axis_angle_to_quat(t(other))
    np.testing.assert_allclose(q_other.numpy(), -q.numpy(), atol=1e-12)  # really -q


@pytest.mark.parametrize("gap", [0.0, 1e-9, 1e-3, np.pi - 1e-4, np.pi])
def test_gradients_finite_at_equality_and_near_pi(gap):
    axis = t(random_aa(4, 1.0))
    axis = axis / axis.norm(dim=-1, keepdim=True)
    pred = (axis * gap).clone().requires_grad_(True)  # gap from the identity, up to exactly π
    L.geodesic_loss(pred, torch.zeros(4, 3, dtype=torch.float64)).backward()
    assert torch.isfinite(pred.grad).all()
    # at exact equality (the identity included) the gradient is finite and zero
    a = torch.cat([t(random_aa(4)), torch.zeros(1, 3, dtype=torch.float64)]).requires_grad_(True)
    L.geodesic_loss(a, a.detach()).backward()
    assert torch.isfinite(a.grad).all() and float(a.grad.abs().max()) < 1e-6


def test_gradient_magnitude_is_2_sin_dtheta():
    """d/dθ 4 sin²(θ/2) = 2 sin θ (docs/field_notes.md): checked along a rotation axis."""
    for theta in (0.1, 1.0, 2.5, 3.0):
        pred = torch.tensor([[0.0, 0.0, theta]], dtype=torch.float64, requires_grad=True)
        L.geodesic_loss(pred, torch.zeros(1, 3, dtype=torch.float64)).backward()
        assert float(pred.grad[0, 2]) == pytest.approx(2 * np.sin(theta), rel=1e-9)


def test_baselines_and_weighted_total():
    a, b = random_aa(24), random_aa(24)
    assert float(L.mse_axis_angle_loss(t(a), t(b))) == pytest.approx(np.mean((a - b) ** 2))
    six = R.matrix_to_sixd(R.axis_angle_to_matrix(a))
    assert float(L.orth6d_loss(t(six), t(a))) == pytest.approx(0.0, abs=1e-12)
    assert float(L.orth6d_loss(t(six), t(b))) == pytest.approx(
        np.mean((six - R.matrix_to_sixd(R.axis_angle_to_matrix(b))) ** 2))
    loss = L.SmplLoss("geodesic", w_beta=2.0, w_pose=3.0, w_trans=5.0)
    pred = {"betas": torch.ones(1, 4, 10), "pose": t(a).reshape(1, 1, 24, 3).expand(1, 4, 24, 3),
            "trans": torch.zeros(1, 4, 3)}
    target = {"betas": torch.zeros(1, 10), "pose": pred["pose"], "trans": torch.ones(1, 4, 3) * 2}
    parts = loss(pred, target)
    assert float(parts["beta"]) == 1.0 and float(parts["trans"]) == 4.0
    assert float(parts["total"]) == pytest.approx(2.0 + 0.0 + 20.0, abs=1e-9)
    # β pulled to the window's mean: frames at 0, 0, 2, 2 (mean 1) spread by 1 about it
    spread = L.SmplLoss("geodesic", w_beta=2.0, w_pose=3.0, w_trans=5.0, w_beta_mean=7.0)
    pred["betas"] = torch.tensor([0.0, 0.0, 2.0, 2.0])[None, :, None].expand(1, 4, 10)
    parts = spread(pred, target)
    assert float(parts["beta_spread"]) == 1.0 and float(parts["beta"]) == 2.0
    assert float(parts["total"]) == pytest.approx(2.0 * 2.0 + 20.0 + 7.0, abs=1e-9)
    with pytest.raises(ValueError):
        L.SmplLoss("l1")


def test_torch_rotations_match_numpy_core():
    a = np.concatenate([random_aa(300), [[0, 0, 0], [1e-9, 0, 0], [0, np.pi, 0]]])
    np.testing.assert_allclose(L.axis_angle_to_quat(t(a)).numpy(), R.axis_angle_to_quat(a), atol=1e-12)
    m = R.axis_angle_to_matrix(a)
    np.testing.assert_allclose(L.quat_to_matrix(t(R.axis_angle_to_quat(a))).numpy(), m, atol=1e-12)
    q = L.matrix_to_quat(t(m)).numpy()
    np.testing.assert_allclose(np.abs(np.sum(q * R.matrix_to_quat(m), -1)), 1.0, atol=1e-9)
    six = R.matrix_to_sixd(m) * 1.7  # unnormalised 6D still maps to the same rotation
    back = L.sixd_to_axis_angle(t(six)).numpy()
    np.testing.assert_allclose(R.axis_angle_to_matrix(back), m, atol=1e-7)

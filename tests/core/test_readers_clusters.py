"""Weighted Kabsch cluster solve: known poses, occlusion, grouping, layout geometry."""
import numpy as np
import pytest

from rbm_addon.errors import RbmInputError
from rbm_addon.readers.clusters import (estimate_reference, group_by_prefix, kabsch, prefix_of,
                                        solve_clusters)
from rbm_addon.rotations import axis_angle_to_matrix, geodesic_angle, matrix_to_quat
from rbm_addon.tracks import MarkerTracks

REF = np.array([[0.04, 0.0, 0.0], [0.0, 0.05, 0.0], [-0.03, -0.02, 0.01], [0.01, -0.03, -0.02]])


def posed(t_len=200, seed=0, noise=0.0):
    rng = np.random.default_rng(seed)
    r = axis_angle_to_matrix(rng.normal(size=(t_len, 3)))
    t = rng.normal(size=(t_len, 3))
    x = np.einsum("tij,mj->tmi", r, REF) + t[:, None] + noise * rng.normal(size=(t_len, 4, 3))
    return r, t, x


def test_kabsch_recovers_exact_poses_and_handles_occlusion():
    r, t, x = posed()
    w = np.ones((200, 4))
    w[::3, 0] = 0                                   # one marker hidden: 3 left, still solvable
    x[::3, 0] = 1e6                                 # garbage where hidden must not matter
    w[5, :2] = 0                                    # 2 visible: invalid
    rr, tt, res, ok = kabsch(REF, x, w)
    assert ok.sum() == 199 and not ok[5]
    good = ok
    assert geodesic_angle(rr[good], r[good]).max() < 1e-9
    np.testing.assert_allclose(tt[good], t[good], atol=1e-12)
    assert res[good].max() < 1e-8                  # the covariance form's floor: nanometres
    np.testing.assert_allclose(rr[5], np.eye(3))
    assert res[5] == 0


def test_kabsch_residual_is_rms_misfit():
    _, _, x = posed(noise=1e-3)
    _, _, res, ok = kabsch(REF, x, np.ones((200, 4)))
    assert ok.all()
    # 4 markers, 6 pose dof fitted from 12 coordinates: E[rms^2] = sigma^2 * 3 * (1 - 6/12)
    assert abs(np.sqrt(np.mean(res ** 2)) - 1e-3 * np.sqrt(1.5)) < 1.5e-4


def test_kabsch_never_returns_a_reflection():
    x = np.repeat(-REF[None], 3, 0)                 # a mirror image of the plate
    rr, _, _, _ = kabsch(REF, x, np.ones((3, 4)))
    assert np.allclose(np.linalg.det(rr), 1.0)


def test_estimated_reference_matches_geometry_up_to_pose():
    r, t, x = posed(noise=2e-4)
    valid = np.ones((200, 4), bool)
    valid[:20, 1] = False                           # first frames not fully visible
    ref = estimate_reference(x, valid)
    np.testing.assert_allclose(ref.mean(0), 0, atol=1e-12)
    d = lambda p: np.linalg.norm(p[:, None] - p[None], axis=-1)
    np.testing.assert_allclose(d(ref), d(REF), atol=5e-4)
    # axes are those of the first fully visible frame (frame 20)
    rr, _, _, _ = kabsch(ref, x[20:21], np.ones((1, 4)))
    assert geodesic_angle(rr[0], np.eye(3)) < 1e-2
    assert estimate_reference(x, np.zeros((200, 4), bool)) is None


def test_prefix_grouping():
    assert prefix_of("ArmL:Marker1") == "ArmL" and prefix_of("ScapulaL1") == "ScapulaL"
    assert prefix_of("l_forearm_2") == "l_forearm" and prefix_of("LF03") == "LF"
    labels = ["ArmL:Marker1", "ArmL:Marker2", "ArmL:Marker3", "LASI", "RASI", "Unlabeled 1", "Unlabeled 2",
              "Unlabeled 3", "Head1", "Head2", "Head3", "C7", "T10", "T8"]
    # "T10", "T8" share a prefix but are only 2: no cluster; unlabeled markers never group
    assert group_by_prefix(labels) == {"ArmL": labels[:3], "Head": ["Head1", "Head2", "Head3"]}


def markers_for(names, refs, t_len=100):
    labs, pos, rots = [], [], []
    for k, (n, ref) in enumerate(zip(names, refs)):
        r, t, x = posed(t_len, seed=k)
        labs += [f"{n}_{i + 1}" for i in range(len(ref))]
        pos.append(np.einsum("tij,mj->tmi", r, ref) + t[:, None])
        rots.append((r, t))
    p = np.concatenate(pos, 1)
    return MarkerTracks(labs, 60, p, np.ones(p.shape[:2], bool), {"source": "mem"}), rots


def test_solve_with_explicit_map_and_with_layout_geometry():
    from rbm_addon.layout import preset
    lay = preset("RBM-All")
    sites = [lay.site("l_forearm"), lay.site("head")]
    mk, truth = markers_for([s.name for s in sites], [s.markers for s in sites])
    out = solve_clusters(mk, "layout", lay)
    assert set(out.names) == {"l_forearm", "head"}
    for i, name in enumerate(out.names):
        r, t = truth[[s.name for s in sites].index(name)]
        assert geodesic_angle(matrix_to_quat(r), out.quaternions[:, i]).max() < 1e-9
        np.testing.assert_allclose(out.positions[:, i], t, atol=1e-12)       # layout origin
    mp = {"forearm": ["l_forearm_1", "l_forearm_2", "l_forearm_3"]}
    out2 = solve_clusters(mk, mp)
    assert out2.names == ["forearm"] and out2.valid.all() and out2.residuals.max() < 1e-8
    with pytest.raises(RbmInputError, match="nope"):
        solve_clusters(mk, {"x": ["l_forearm_1", "l_forearm_2", "nope"]})
    with pytest.raises(RbmInputError, match="at least 3"):
        solve_clusters(mk, {"x": ["l_forearm_1", "l_forearm_2"]})


def svd_reference(ref, x):
    """Textbook unweighted Kabsch by SVD (an independent implementation)."""
    a, b = ref - ref.mean(0), x - x.mean(0)
    u, _, vt = np.linalg.svd(a.T @ b)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    return vt.T @ np.diag([1, 1, d]) @ u.T


def test_horn_solution_equals_svd_kabsch_on_noisy_data():
    _, _, x = posed(t_len=50, seed=3, noise=5e-3)
    rr, tt, res, ok = kabsch(REF, x, np.ones((50, 4)))
    for k in range(50):
        r = svd_reference(REF, x[k])
        np.testing.assert_allclose(rr[k], r, atol=1e-9)
        fit = REF @ r.T + (x[k].mean(0) - r @ REF.mean(0))
        assert abs(res[k] - np.sqrt(((fit - x[k]) ** 2).sum(-1).mean())) < 1e-12


def test_collinear_markers_give_a_finite_fitting_rotation():
    ref = np.array([[0.0, 0, 0], [0.05, 0, 0], [0.1, 0, 0]])
    r = axis_angle_to_matrix(np.array([0.3, -0.5, 1.0]))
    x = (ref @ r.T + [1, 2, 3])[None]
    rr, tt, res, ok = kabsch(ref, x, np.ones((1, 3)))
    assert ok[0] and np.isfinite(rr).all() and np.isclose(np.linalg.det(rr[0]), 1)
    assert res[0] < 1e-9

"""Virtual RBM synthesis (paper Eq. 1-3): MWA normals, frames, rigid behaviour, topology transfer."""
import numpy as np
import pytest

from rbm_addon.body import JOINT_NAMES, BodyModel, load_body
from rbm_addon.errors import RbmLayoutError
from rbm_addon.layout import RbmLayout, RbmSite, preset
from rbm_addon.rotations import (axis_angle_to_matrix, matrix_to_axis_angle, matrix_to_quat,
                                 quat_multiply, quat_to_matrix)
from rbm_addon.synthesis import mwa_normals, site_frames, synthesize

RADIUS = 0.05
TIPS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1.0]])


def _octahedron_faces():
    faces = []
    for sx in (1, -1):
        for sy in (1, -1):
            for sz in (1, -1):
                f = [0 if sx > 0 else 1, 2 if sy > 0 else 3, 4 if sz > 0 else 5]
                a, b, c = TIPS[f]
                if np.dot(np.cross(b - a, c - a), [sx, sy, sz]) < 0:
                    f = [f[0], f[2], f[1]]
                faces.append(f)
    return np.array(faces)


def toy_body(with_blend_shapes=True, seed=3):
    """24 small octahedra, one around each joint, rigidly skinned to it (plus shape and pose
    blend shapes, so every step of the forward pass is exercised)."""
    rng = np.random.default_rng(seed)
    rest = rng.normal(size=(24, 3)) * 0.3
    verts = (rest[:, None] + RADIUS * TIPS[None]).reshape(-1, 3)
    faces = (_octahedron_faces()[None] + 6 * np.arange(24)[:, None, None]).reshape(-1, 3)
    weights = np.repeat(np.eye(24), 6, axis=0)
    regressor = np.repeat(np.eye(24), 6, axis=1) / 6
    shapedirs = rng.normal(size=(verts.shape[0], 3, 10)) * 0.004 if with_blend_shapes else \
        np.zeros((verts.shape[0], 3, 10))
    posedirs = rng.normal(size=(verts.shape[0], 3, 207)) * 0.002 if with_blend_shapes else None
    return BodyModel(verts, shapedirs, regressor, weights, faces, posedirs=posedirs, name="toy")


SEGMENT = {"head": "head", "chest": "spine3", "l_upper_arm": "left_shoulder",
           "l_forearm": "left_elbow", "l_hand": "left_wrist", "r_upper_arm": "right_shoulder",
           "r_forearm": "right_elbow", "r_hand": "right_wrist", "l_thigh": "left_hip",
           "l_shin": "left_knee", "l_foot": "left_ankle", "r_thigh": "right_hip",
           "r_shin": "right_knee", "r_foot": "right_ankle"}


def toy_layout(body):
    """Every RBM at the +Y tip of its segment's octahedron, reference towards +X (and a bit +Z)."""
    rest = body.rest_joints(np.zeros(10))[0]
    full = preset("rbm-all")
    sites = []
    for name, seg in SEGMENT.items():
        tip = rest[JOINT_NAMES.index(seg)] + [0, RADIUS, 0]
        sites.append(RbmSite(name=name, segment=seg, point=tip, ref_point=tip + [0.05, 0, 0.015],
                             markers=full.site(name).markers))
    return RbmLayout(sites, name="toy")


@pytest.fixture(scope="module")
def toy():
    body = toy_body()
    return body, toy_layout(body)


def _random_motion(rng, t):
    return rng.normal(size=10) * 0.5, rng.normal(size=(t, 24, 3)) * 0.6, rng.normal(size=(t, 3))


def test_mwa_normal_matches_hand_computation():
    # Fan around the origin: faces (v,a,b), (v,b,c), (v,c,a) with angles 90°, 90°, 45° at v and
    # unit normals +z, (1,0,-1)/√2, +y; a face not touching v must be ignored.
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 0, 1], [5, 5, 5.0]])[None]
    corners = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 1]])
    n = mwa_normals(verts, corners, np.zeros(3, dtype=int), 1)[0, 0]
    s = np.pi / 2 * np.array([0, 0, 1]) + np.pi / 2 * np.array([1, 0, -1]) / np.sqrt(2) \
        + np.pi / 4 * np.array([0, 1, 0])
    np.testing.assert_allclose(n, s / np.linalg.norm(s), atol=1e-12)
    # the unweighted mean differs, so the angle weighting is what is being checked
    plain = np.array([0, 0, 1]) + np.array([1, 0, -1]) / np.sqrt(2) + np.array([0, 1, 0])
    assert np.linalg.norm(n - plain / np.linalg.norm(plain)) > 0.05
    # two vertices at once: rows grouped by owner
    corners2 = np.vstack([corners, [[4, 0, 1]]])
    n2 = mwa_normals(verts, corners2, np.array([0, 0, 0, 1]), 2)[0]
    np.testing.assert_allclose(n2[0], n, atol=1e-12)
    np.testing.assert_allclose(n2[1], np.cross(verts[0, 0] - verts[0, 4], verts[0, 1] - verts[0, 4])
                               / np.linalg.norm(np.cross(verts[0, 0] - verts[0, 4],
                                                         verts[0, 1] - verts[0, 4])), atol=1e-12)


def test_rest_frame_matches_hand_computation():
    body = toy_body(with_blend_shapes=False)
    layout = toy_layout(body).subset(["chest"])
    tracks = synthesize(body, layout, np.zeros(10), np.zeros((1, 24, 3)), np.zeros((1, 3)))
    # +Y tip of a regular octahedron: normal +Y; the reference facet is the (+X,+Y,+Z) face,
    # r ∝ (1,-2,1); z = x × r ∝ (1,0,-1); y = z × x = (1,0,1)/√2.
    x = np.array([0, 1.0, 0])
    z = np.array([1, 0, -1.0]) / np.sqrt(2)
    y = np.array([1, 0, 1.0]) / np.sqrt(2)
    rot = quat_to_matrix(tracks.quaternions[0, 0])
    np.testing.assert_allclose(rot, np.stack([x, y, z], axis=1), atol=1e-12)
    tip = body.rest_joints(np.zeros(10))[0, JOINT_NAMES.index("spine3")] + [0, RADIUS, 0]
    np.testing.assert_allclose(tracks.positions[0, 0], tip + 0.0095 * z, atol=1e-12)
    assert tracks.names == ["chest"] and tracks.valid.all() and tracks.fps == 60.0


def test_frames_orthonormal_right_handed_on_the_open_body():
    body, layout = load_body("open"), preset("rbm-all")
    rng = np.random.default_rng(0)
    betas, pose, trans = _random_motion(rng, 50)
    binding = layout.bind(body)
    out = body.forward(betas, pose, trans, vertex_ids=binding.ring_ids)
    rot, p = site_frames(out.vertices, binding, lambda ids: np.searchsorted(binding.ring_ids, ids))
    np.testing.assert_allclose(np.einsum("tnai,tnaj->tnij", rot, rot),
                               np.broadcast_to(np.eye(3), rot.shape), atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-9)
    tracks = synthesize(body, layout, betas, pose, trans, binding=binding)
    np.testing.assert_allclose(quat_to_matrix(tracks.quaternions), rot, atol=1e-9)
    # the frame sits 9.5 mm from its vertex, along its own z axis
    np.testing.assert_allclose(tracks.positions - p, 0.0095 * rot[..., 2], atol=1e-12)


def _moved(body, betas, pose, trans, r, t):
    """The same motion with the whole world moved by x -> r x + t."""
    pelvis = body.rest_joints(betas)[0, 0]
    pose2 = pose.copy()
    pose2[:, 0] = matrix_to_axis_angle(r @ axis_angle_to_matrix(pose[:, 0]))
    trans2 = (pelvis + trans) @ r.T + t - pelvis
    return pose2, trans2


@pytest.mark.parametrize("which", ["toy", "open"])
def test_whole_body_rigid_motion_moves_every_rbm_exactly(toy, which):
    body, layout = toy if which == "toy" else (load_body("open"), preset("rbm-all"))
    rng = np.random.default_rng(1)
    betas, pose, trans = _random_motion(rng, 20)
    r = axis_angle_to_matrix(np.array([0.4, -1.1, 2.0]))
    t = np.array([0.3, -2.0, 1.5])
    a = synthesize(body, layout, betas, pose, trans)
    b = synthesize(body, layout, betas, *_moved(body, betas, pose, trans, r, t))
    # exact up to rounding on the toy; the open body stores float32 skin weights (rows sum to
    # 1 ± 5e-8), which moves vertices by ~1e-7 m, and the small facets turn that into ~1e-5 rad
    pos_tol, rot_tol = (1e-9, 1e-9) if which == "toy" else (1e-6, 3e-5)
    np.testing.assert_allclose(b.positions, a.positions @ r.T + t, atol=pos_tol)
    expect = quat_to_matrix(quat_multiply(matrix_to_quat(r), a.quaternions))
    np.testing.assert_allclose(quat_to_matrix(b.quaternions), expect, atol=rot_tol)


def test_rbm_moves_with_its_rigid_segment(toy):
    body, layout = toy
    betas = np.zeros(10)
    body = toy_body(with_blend_shapes=False)
    layout = toy_layout(body)
    zero = np.zeros((1, 24, 3))
    bent = zero.copy()
    elbow = JOINT_NAMES.index("left_elbow")
    bent[0, elbow] = [0.3, 0.9, -0.5]
    a = synthesize(body, layout, betas, zero, np.zeros((1, 3)))
    b = synthesize(body, layout, betas, bent, np.zeros((1, 3)))
    r = axis_angle_to_matrix(bent[0, elbow])
    centre = body.rest_joints(betas)[0, elbow]
    for name in layout.names:
        i = layout.names.index(name)
        if name in ("l_forearm", "l_hand"):  # the elbow and everything below it
            np.testing.assert_allclose(b.positions[0, i], centre + r @ (a.positions[0, i] - centre),
                                       atol=1e-12)
            np.testing.assert_allclose(quat_to_matrix(b.quaternions[0, i]),
                                       r @ quat_to_matrix(a.quaternions[0, i]), atol=1e-12)
        else:
            np.testing.assert_allclose(b.positions[0, i], a.positions[0, i], atol=1e-12)
            np.testing.assert_allclose(b.quaternions[0, i], a.quaternions[0, i], atol=1e-12)


def test_sites_transfer_to_a_renumbered_topology():
    body = load_body("open")
    rng = np.random.default_rng(2)
    perm = rng.permutation(body.num_vertices)  # new id k holds old vertex perm[k]
    inverse = np.argsort(perm)
    renumbered = BodyModel(body.v_template[perm], body.shapedirs[perm], body.J_regressor[:, perm],
                           body.weights[perm], inverse[body.faces][::-1], name="renumbered")
    layout = preset("D")
    np.testing.assert_array_equal(perm[layout.bind(renumbered).vertex_ids], layout.bind(body).vertex_ids)
    betas, pose, trans = _random_motion(rng, 5)
    a = synthesize(body, layout, betas, pose, trans)
    b = synthesize(renumbered, layout, betas, pose, trans)
    np.testing.assert_allclose(b.positions, a.positions, atol=1e-9)
    np.testing.assert_allclose(b.quaternions, a.quaternions, atol=1e-9)


def test_only_ring_vertices_are_posed_and_full_mesh_agrees(toy):
    body, layout = toy
    rng = np.random.default_rng(4)
    betas, pose, trans = _random_motion(rng, 3)
    binding = layout.bind(body)
    # one-ring of a +Y octahedron tip: the tip and the four equator vertices, per site
    assert len(binding.ring_ids) == 5 * len(layout)
    full = body.forward(betas, pose, trans)
    rot, p = site_frames(full.vertices, binding, lambda ids: ids)
    tracks = synthesize(body, layout, betas, pose, trans, binding=binding)
    np.testing.assert_allclose(quat_to_matrix(tracks.quaternions), rot, atol=1e-12)


def test_binding_of_another_layout_is_refused(toy):
    body, layout = toy
    with pytest.raises(RbmLayoutError, match="bind this layout"):
        synthesize(body, layout.subset(["chest", "head"]), np.zeros(10), np.zeros((1, 24, 3)),
                   np.zeros((1, 3)), binding=layout.bind(body))

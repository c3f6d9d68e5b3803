"""BodyModel: LBS against hand-computed cases, the built-in open body, SMPL npz/pkl loading."""
import os
import pickle
import struct
import sys
import types

import numpy as np
import pytest

from rbm_addon.body import JOINT_NAMES, SMPL_PARENTS, BodyModel, load_body, skin
from rbm_addon.errors import RbmError, RbmModelError
from rbm_addon.rotations import axis_angle_to_matrix

J = {name: i for i, name in enumerate(JOINT_NAMES)}
HALF_PI = np.pi / 2


# ------------------------------------------------------------------ hand-computed two-bone cases

def _two_bone_body():
    """Joint j = vertex j (identity regressor); pelvis (0,0,0), left hip (0.1,-0.1,0), left knee
    (0.1,-0.5,0); extra vertices: a on the hip bone, b on the knee bone, c half/half at b's place.
    One shape direction moves everything by +0.5 z; one pose blend shape moves a by -0.05 x per
    unit of the left hip's (R[0,0] - 1)."""
    joints = np.array([[0.0, 0.1 * k, 0.0] for k in range(24)])
    joints[0], joints[J["left_hip"]], joints[J["left_knee"]] = [0, 0, 0], [0.1, -0.1, 0], [0.1, -0.5, 0]
    extra = np.array([[0.1, -0.3, 0.0], [0.1, -0.7, 0.0], [0.1, -0.7, 0.0]])
    verts = np.vstack([joints, extra])
    v = len(verts)
    weights = np.zeros((v, 24))
    weights[np.arange(24), np.arange(24)] = 1.0
    weights[24, J["left_hip"]] = 1.0
    weights[25, J["left_knee"]] = 1.0
    weights[26, [J["left_hip"], J["left_knee"]]] = 0.5
    shapedirs = np.zeros((v, 3, 10))
    shapedirs[:, 2, 0] = 0.5
    posedirs = np.zeros((v, 3, 207))
    posedirs[24, 0, 9 * (J["left_hip"] - 1)] = 0.05      # feature = R_hip[0,0] - 1
    regressor = np.hstack([np.eye(24), np.zeros((24, 3))])
    return BodyModel(verts, shapedirs, regressor, weights, np.array([[24, 25, 26]]),
                     posedirs=posedirs, name="two-bone")


def test_lbs_two_bones_hand_computed():
    body = _two_bone_body()
    pose = np.zeros((2, 24, 3))
    pose[:, J["left_hip"]] = [0, 0, HALF_PI]              # hip 90 deg about +Z: (x,y) -> (-y,x)
    pose[1, J["left_knee"]] = [HALF_PI, 0, 0]             # frame 1: knee 90 deg about +X too
    out = body.forward(np.zeros(10), pose, [1.0, 2.0, 3.0])
    t = np.array([1.0, 2.0, 3.0])
    a = [0.1 + 0.2, -0.1 - 0.05, 0.0]                     # p_hip + Rz (a - p_hip - 0.05 x)
    b = [np.array([0.7, -0.1, 0.0]), np.array([0.5, -0.1, -0.2])]
    for f in range(2):
        c = 0.5 * (np.array([0.7, -0.1, 0.0]) + b[f])     # half hip-rigid, half knee-rigid
        np.testing.assert_allclose(out.vertices[f, 24:], np.array([a, b[f], c]) + t, atol=1e-12)
        np.testing.assert_allclose(out.joints[f, J["left_knee"]], [0.5 + 1, -0.1 + 2, 3.0], atol=1e-12)
        np.testing.assert_allclose(out.joints[f, 0], t, atol=1e-12)
    rz, rx = axis_angle_to_matrix(np.array([[0, 0, HALF_PI], [HALF_PI, 0, 0]]))
    np.testing.assert_allclose(out.rotations[1, J["left_knee"]], rz @ rx, atol=1e-12)
    np.testing.assert_allclose(out.rotations[1, J["left_ankle"]], rz @ rx, atol=1e-12)
    np.testing.assert_allclose(out.rotations[0, J["right_hip"]], np.eye(3), atol=1e-12)


def test_lbs_rest_pose_and_shape_blend():
    body = _two_bone_body()
    out = body.forward([1.0], np.zeros((1, 24, 3)), np.zeros(3))  # short betas are zero-padded
    np.testing.assert_allclose(out.vertices[0], body.v_template + [0, 0, 0.5], atol=1e-12)
    np.testing.assert_allclose(out.joints[0], body.v_template[:24] + [0, 0, 0.5], atol=1e-12)


# ------------------------------------------------------------------ the built-in open body

@pytest.fixture(scope="module")
def open_body():
    return load_body("open")


# Mean-shape joint heights above the floor (m), docs/body_model.md.
HEIGHTS = {"pelvis": 0.904, "left_hip": 0.888, "right_hip": 0.888, "left_knee": 0.510,
           "right_knee": 0.510, "left_ankle": 0.077, "right_ankle": 0.077, "left_foot": 0.027,
           "right_foot": 0.027, "spine1": 1.054, "spine2": 1.136, "spine3": 1.261,
           "left_collar": 1.369, "right_collar": 1.369, "neck": 1.445, "head": 1.542,
           **{f"{s}_{k}": 1.349 for s in ("left", "right") for k in ("shoulder", "elbow", "wrist", "hand")}}
ARM_X = {"shoulder": 0.175, "elbow": 0.433, "wrist": 0.664, "hand": 0.765}


def test_open_body_layout(open_body):
    b = open_body
    assert (b.num_vertices, len(b.faces), b.num_betas) == (13380, 26756, 10)
    assert np.array_equal(b.parents, SMPL_PARENTS) and b.posedirs is None
    assert b.weights.min() >= 0 and np.allclose(b.weights.sum(axis=1), 1.0, atol=1e-5)
    assert b.J_regressor.min() >= 0 and np.allclose(b.J_regressor.sum(axis=1), 1.0, atol=1e-5)
    assert len(np.unique(b.faces)) == b.num_vertices
    assert os.path.getsize(os.path.join(os.path.dirname(__file__), "..", "..", "rbm_addon", "data",
                                        "open_body.npz")) < 3e6


def test_open_body_rest_geometry(open_body):
    out = open_body.forward(np.zeros(10), np.zeros((1, 24, 3)), np.zeros(3))
    v, joints = out.vertices[0], out.joints[0]
    assert abs(v[:, 1].min()) < 0.005                       # feet on y = 0
    assert abs(np.ptp(v[:, 1]) - 1.695) < 0.03
    for name, h in HEIGHTS.items():
        assert abs(joints[J[name], 1] - h) < 0.03, name
    for k, x in ARM_X.items():
        assert abs(joints[J[f"left_{k}"], 0] - x) < 0.03 and abs(joints[J[f"right_{k}"], 0] + x) < 0.03
    assert np.ptp(v[:, 0]) > 1.4                            # arms out: a T-pose, not an A-pose
    betas = np.zeros((3, 10))
    betas[:, 0] = [-2, 0, 2]
    heights = [np.ptp(open_body.forward(bb, np.zeros((1, 24, 3)), np.zeros(3)).vertices[0, :, 1])
               for bb in betas]
    assert heights[0] < 1.6 < 1.8 < heights[2]


def test_open_body_left_elbow_bend(open_body):
    rest = open_body.forward(np.zeros(10), np.zeros((1, 24, 3)), np.zeros(3))
    pose = np.zeros((1, 24, 3))
    pose[0, J["left_elbow"]] = [0, -HALF_PI, 0]              # forearm from +X to +Z (forward)
    bent = open_body.forward(np.zeros(10), pose, np.zeros(3))
    el, wr = J["left_elbow"], J["left_wrist"]
    forearm = rest.joints[0, wr] - rest.joints[0, el]
    length = np.linalg.norm(forearm)
    assert 0.2 < length < 0.26
    np.testing.assert_allclose(bent.joints[0, wr], rest.joints[0, el] + [-forearm[2], forearm[1], forearm[0]],
                               atol=1e-9)
    assert bent.joints[0, wr, 2] - rest.joints[0, wr, 2] == pytest.approx(length, abs=0.002)
    right_arm = np.isin(open_body.weights.argmax(axis=1),
                        [J[f"right_{k}"] for k in ("collar", "shoulder", "elbow", "wrist", "hand")])
    assert right_arm.sum() > 1000
    np.testing.assert_allclose(bent.vertices[0, right_arm], rest.vertices[0, right_arm], atol=1e-9)
    np.testing.assert_allclose(bent.joints[0, J["right_wrist"]], rest.joints[0, J["right_wrist"]], atol=1e-12)
    below = open_body.weights[:, [el, wr, J["left_hand"]]].sum(axis=1) > 1 - 1e-6   # forearm, hand
    assert below.sum() > 1000
    rigid = rest.joints[0, el] + (rest.vertices[0, below] - rest.joints[0, el]) @ axis_angle_to_matrix(
        pose[0, el]).T
    np.testing.assert_allclose(bent.vertices[0, below], rigid, atol=1e-5)


def test_subset_path_equals_full_path(open_body):
    rng = np.random.default_rng(1)
    pose = rng.normal(scale=0.4, size=(5, 24, 3))
    betas, trans = rng.normal(size=10), rng.normal(size=(5, 3))
    ids = rng.choice(open_body.num_vertices, 100, replace=False)
    full = open_body.forward(betas, pose, trans)
    part = open_body.forward(betas, pose, trans, vertex_ids=ids)
    np.testing.assert_allclose(part.vertices, full.vertices[:, ids], atol=1e-12)
    np.testing.assert_allclose(part.joints, full.joints, atol=1e-12)


def test_per_frame_betas(open_body):
    rng = np.random.default_rng(2)
    betas, pose = rng.normal(size=(3, 10)), rng.normal(scale=0.3, size=(3, 24, 3))
    out = open_body.forward(betas, pose, np.zeros(3), vertex_ids=np.arange(0, 13380, 97))
    for f in range(3):
        one = open_body.forward(betas[f], pose[f:f + 1], np.zeros(3), vertex_ids=np.arange(0, 13380, 97))
        np.testing.assert_allclose(out.vertices[f], one.vertices[0], atol=1e-12)
        np.testing.assert_allclose(out.joints[f], one.joints[0], atol=1e-12)


def test_float32_skinning_matches_float64(open_body):
    rng = np.random.default_rng(5)
    pose, trans, betas = rng.normal(scale=0.4, size=(4, 24, 3)), rng.normal(size=(4, 3)), rng.normal(size=10)
    f64 = open_body.forward(betas, pose, trans)
    f32 = open_body.forward(betas, pose, trans, dtype=np.float32)
    assert f32.vertices.dtype == np.float32 and f32.joints.dtype == np.float64
    np.testing.assert_allclose(f32.vertices, f64.vertices, atol=1e-5)
    np.testing.assert_array_equal(f32.joints, f64.joints)


# ------------------------------------------------------------------ SMPL .pkl files

class _Py2Pickler(pickle._Pickler):
    """Writes byte and text strings as Python 2 ``str`` (BINSTRING), as SMPL's py2 pkl files do."""

    dispatch = dict(pickle._Pickler.dispatch)

    def _save_py2_str(self, obj):
        raw = obj.encode("latin1") if isinstance(obj, str) else obj
        if len(raw) < 256:
            self.write(pickle.SHORT_BINSTRING + bytes([len(raw)]) + raw)
        else:
            self.write(pickle.BINSTRING + struct.pack("<i", len(raw)) + raw)
        self.memoize(obj)

    dispatch[bytes] = _save_py2_str
    dispatch[str] = _save_py2_str


def _fake_smpl_classes(monkeypatch):
    """Classes pickled under chumpy's and scipy's real names, registered only while writing."""
    ch_mod, csc_mod = types.ModuleType("chumpy.ch"), types.ModuleType("scipy.sparse.csc")

    class Ch:
        def __init__(self, x):
            self.x = np.asarray(x, dtype=np.float64)       # state as chumpy's __getstate__ gives it
            self._dirty_vars, self._itr, self._depends_on_deps = set(), None, {}
            self._make_dense = self._make_sparse = False

    class csc_matrix:  # noqa: N801 (scipy's name)
        def __init__(self, dense):
            cols, rows = np.nonzero(dense.T)                 # column-major order
            self._shape, self.maxprint, self.format = dense.shape, 50, "csc"
            self.data, self.indices = dense[rows, cols], rows.astype(np.int32)
            self.indptr = np.concatenate([[0], np.cumsum(np.bincount(cols, minlength=dense.shape[1]))]
                                         ).astype(np.int32)

    for cls, mod in ((Ch, ch_mod), (csc_matrix, csc_mod)):
        cls.__module__, cls.__qualname__ = mod.__name__, cls.__name__
        setattr(mod, cls.__name__, cls)
    for name in ("chumpy", "scipy", "scipy.sparse"):
        if name not in sys.modules:
            monkeypatch.setitem(sys.modules, name, types.ModuleType(name))
    monkeypatch.setitem(sys.modules, "chumpy.ch", ch_mod)
    monkeypatch.setitem(sys.modules, "scipy.sparse.csc", csc_mod)
    return Ch, csc_matrix


def _random_smpl_arrays(v=60, seed=3):
    rng = np.random.default_rng(seed)
    weights = rng.random((v, 24)) ** 4
    reg = np.where(rng.random((24, v)) < 0.1, rng.random((24, v)), 0.0)
    reg[:, 0] += 1e-3
    kintree = np.stack([SMPL_PARENTS, np.arange(24)]).astype(np.int64)
    kintree[0, 0] = 4294967295
    return {"v_template": rng.normal(size=(v, 3)), "shapedirs": rng.normal(scale=0.01, size=(v, 3, 300)),
            "posedirs": rng.normal(scale=0.01, size=(v, 3, 207)),
            "J_regressor": reg / reg.sum(axis=1, keepdims=True),
            "weights": weights / weights.sum(axis=1, keepdims=True),
            "f": rng.integers(0, v, size=(40, 3)).astype(np.uint32), "kintree_table": kintree}


@pytest.mark.parametrize("flavour", ["py2-protocol2", "py3-protocol0", "py3-protocol5"])
def test_smpl_pkl_matches_npz_twin(tmp_path, monkeypatch, flavour):
    arrays = _random_smpl_arrays()
    np.savez(tmp_path / "twin.npz", **arrays)
    with monkeypatch.context() as m:
        Ch, csc_matrix = _fake_smpl_classes(m)
        content = {"v_template": Ch(arrays["v_template"]), "shapedirs": Ch(arrays["shapedirs"]),
                   "posedirs": arrays["posedirs"], "J_regressor": csc_matrix(arrays["J_regressor"]),
                   "J_regressor_prior": csc_matrix(arrays["J_regressor"]), "weights": Ch(arrays["weights"]),
                   "weights_prior": Ch(arrays["weights"]), "f": arrays["f"],
                   "kintree_table": arrays["kintree_table"], "J": Ch(arrays["J_regressor"] @ arrays["v_template"]),
                   "bs_style": "lbs", "bs_type": "lrotmin", "vert_sym_idxs": np.arange(60)}
        with open(tmp_path / "model.pkl", "wb") as fh:
            if flavour == "py2-protocol2":
                _Py2Pickler(fh, protocol=2).dump(content)
            else:
                pickle.dump(content, fh, protocol=int(flavour[-1]))
    raw = (tmp_path / "model.pkl").read_bytes()
    assert b"chumpy.ch" in raw and b"csc_matrix" in raw
    assert getattr(sys.modules.get("chumpy.ch"), "Ch", None) is not Ch   # the loader can't use our fakes
    pkl, npz = load_body(tmp_path / "model.pkl"), load_body(tmp_path / "twin.npz")
    assert pkl.num_betas == 300 and pkl.parents[0] == -1 and pkl.posedirs is not None
    for key in ("v_template", "shapedirs", "posedirs", "J_regressor", "weights", "faces", "parents"):
        np.testing.assert_array_equal(getattr(pkl, key), getattr(npz, key), err_msg=key)
    rng = np.random.default_rng(4)
    pose, betas = rng.normal(scale=0.5, size=(2, 24, 3)), rng.normal(size=10)
    np.testing.assert_allclose(pkl.forward(betas, pose, np.zeros(3)).vertices,
                               npz.forward(betas, pose, np.zeros(3)).vertices, atol=1e-12)


class _Evil:
    def __init__(self, func, *args):
        self.call = (func, args)

    def __reduce__(self):
        return self.call


@pytest.mark.parametrize("payload", ["os.system", "builtins.eval", "subprocess.call"])
def test_malicious_pkl_is_refused_and_not_run(tmp_path, payload):
    marker = tmp_path / "pwned"
    cmd = f"touch {marker}"
    evil = {"os.system": _Evil(os.system, cmd),
            "builtins.eval": _Evil(eval, f"__import__('os').system({cmd!r})"),
            "subprocess.call": _Evil(__import__("subprocess").call, ["touch", str(marker)])}[payload]
    path = tmp_path / "basicModel_neutral_lbs_10_207_0_v1.1.0.pkl"
    path.write_bytes(pickle.dumps({"v_template": evil, "f": np.zeros((1, 3))}, protocol=2))
    with pytest.raises(RbmError) as info:
        load_body(path)
    assert not marker.exists()
    assert str(path) in str(info.value) and payload.split(".")[1] in str(info.value)


def test_unreadable_and_unsupported_files(tmp_path):
    bad = tmp_path / "broken.pkl"
    bad.write_bytes(b"\x80\x02not a pickle at all")
    with pytest.raises(RbmModelError, match="broken.pkl"):
        load_body(bad)
    listy = tmp_path / "list.pkl"
    listy.write_bytes(pickle.dumps([1, 2, 3]))
    with pytest.raises(RbmModelError, match="dict"):
        load_body(listy)
    wrong = tmp_path / "wrong.pkl"
    wrong.write_bytes(pickle.dumps({k: "text" for k in ("v_template", "shapedirs", "J_regressor",
                                                        "weights", "f")}))
    with pytest.raises(RbmModelError, match="wrong.pkl.*wrong type"):
        load_body(wrong)
    other = tmp_path / "model.fbx"
    other.write_bytes(b"x")
    with pytest.raises(RbmModelError, match=r"supported: .*npz.*pkl"):
        load_body(other)
    with pytest.raises(RbmModelError, match="no such"):
        load_body(tmp_path / "missing.npz")



def test_pkl_sparse_matrix_claiming_1e5_by_1e5_is_a_model_error(tmp_path, monkeypatch):
    arrays = _random_smpl_arrays()
    with monkeypatch.context() as m:
        _, csc_matrix = _fake_smpl_classes(m)
        huge = csc_matrix(arrays["J_regressor"])
        huge._shape = (100000, 100000)
        with open(tmp_path / "huge.pkl", "wb") as fh:
            pickle.dump(dict(arrays, J_regressor=huge), fh, protocol=2)
    with pytest.raises(RbmModelError, match=r"huge.pkl \[J_regressor\].*shape \(100000, 100000\)"):
        load_body(tmp_path / "huge.pkl")


@pytest.mark.parametrize("vertex_frames, count", [(1, 7), (4, 7), (1, 0)])
def test_skin_matches_a_vertex_by_vertex_blend(vertex_frames, count):
    """v' = Σ_j w_j (G_j (v − J_j) + p_j), summed by hand per vertex and frame; shared or
    per-frame rest vertices, and no vertices at all."""
    rng = np.random.default_rng(3)
    t, n = 4, 5
    verts = rng.normal(size=(vertex_frames, count, 3))
    weights = rng.random((count, n))
    weights /= np.maximum(weights.sum(axis=1, keepdims=True), 1e-12)
    rot = axis_angle_to_matrix(rng.normal(size=(t, n, 3)))
    pos, rest = rng.normal(size=(t, n, 3)), rng.normal(size=(1, n, 3))
    want = np.zeros((t, count, 3))
    for f in range(t):
        for v in range(count):
            x = verts[min(f, vertex_frames - 1), v]
            want[f, v] = sum(weights[v, j] * (rot[f, j] @ (x - rest[0, j]) + pos[f, j]) for j in range(n))
    np.testing.assert_allclose(skin(verts, weights, rot, pos, rest), want, atol=1e-12)

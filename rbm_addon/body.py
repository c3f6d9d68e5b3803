"""SMPL-layout body model: loading and linear blend skinning (SMPL, Loper et al. 2015).

The forward pass is the usual short sequence of named steps: shape blend shapes, joint
regression, pose blend shapes, rigid joint transforms along the kinematic tree, skinning.
Coordinates are the model's own (Y up, metres); frames are vectorised. Sources: the built-in
open body (``rbm_addon/data/open_body.npz``), an SMPL .npz, or an SMPL v1.0/v1.1 .pkl read
through a restricted unpickler (no chumpy or scipy needed; nothing else is allowed to load).
"""
from __future__ import annotations

import os
import pickle
from dataclasses import dataclass

import numpy as np

from .errors import RbmModelError
from .rotations import axis_angle_to_matrix

JOINT_NAMES = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar",
    "right_collar", "head", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist", "left_hand", "right_hand",
)
SMPL_PARENTS = np.array([-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18,
                         19, 20, 21])
NUM_JOINTS = 24
OPEN_BODY_PATH = os.path.join(os.path.dirname(__file__), "data", "open_body.npz")

# Frames x vertices processed at once by the skinning step (bounds memory to ~100 MB).
_SKIN_CHUNK = 2_000_000


@dataclass
class BodyOutput:
    """Result of :meth:`BodyModel.forward`: ``vertices`` [T,V,3], ``joints`` [T,24,3],
    ``rotations`` [T,24,3,3] (global joint orientations)."""

    vertices: np.ndarray
    joints: np.ndarray
    rotations: np.ndarray


class BodyModel:
    """An SMPL-layout body: template, shape and pose blend shapes, joint regressor, skin weights.

    Arrays: ``v_template`` [V,3], ``shapedirs`` [V,3,B], ``posedirs`` [V,3,207] or None,
    ``J_regressor`` [24,V], ``weights`` [V,24], ``faces`` [F,3], ``parents`` [24] (root -1);
    treated as read-only once the body is made.
    """

    def __init__(self, v_template, shapedirs, J_regressor, weights, faces, parents=SMPL_PARENTS,
                 posedirs=None, name="body"):
        self.name = str(name)
        self.v_template = np.asarray(v_template, dtype=np.float64)
        self.shapedirs = np.asarray(shapedirs, dtype=np.float64)
        self.J_regressor = np.asarray(J_regressor, dtype=np.float64)
        self.weights = np.asarray(weights, dtype=np.float64)
        # LBS needs a partition of unity per vertex (a body stored in float32 is ~5e-8 off,
        # which breaks translation equivariance and bends the frames of tiny vertex rings).
        total = self.weights.sum(axis=1, keepdims=True) if self.weights.ndim == 2 else None
        if total is not None and np.all(total > 0):
            self.weights = self.weights / total
        self.faces = np.asarray(faces, dtype=np.int64)
        self.parents = np.asarray(parents, dtype=np.int64).copy()
        self.parents[0] = -1  # SMPL's pkl stores the root's parent as 4294967295
        self.posedirs = None
        if posedirs is not None:
            posedirs = np.asarray(posedirs, dtype=np.float64)
            if np.any(posedirs):
                self.posedirs = posedirs
        self._joint_basis = None  # rest_joints' regressed template and shape directions (lazy)
        self._check()

    def _check(self):
        v = self.v_template.shape[0]
        problems = []
        if self.v_template.shape != (v, 3):
            problems.append(f"v_template {self.v_template.shape} (want [V,3])")
        if self.shapedirs.ndim != 3 or self.shapedirs.shape[:2] != (v, 3):
            problems.append(f"shapedirs {self.shapedirs.shape} (want [V,3,B])")
        if self.J_regressor.shape != (NUM_JOINTS, v):
            problems.append(f"J_regressor {self.J_regressor.shape} (want [24,{v}])")
        if self.weights.shape != (v, NUM_JOINTS):
            problems.append(f"weights {self.weights.shape} (want [{v},24])")
        if self.posedirs is not None and self.posedirs.shape != (v, 3, 9 * (NUM_JOINTS - 1)):
            problems.append(f"posedirs {self.posedirs.shape} (want [{v},3,207])")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3 or (
                self.faces.size and (self.faces.min() < 0 or self.faces.max() >= v)):
            problems.append(f"faces {self.faces.shape} (want [F,3] indices below {v})")
        if self.parents.shape != (NUM_JOINTS,) or np.any(self.parents[1:] >= np.arange(1, 24)):
            problems.append("parents (want 24 entries, each parent before its child)")
        if problems:
            raise RbmModelError(f"{self.name}: not an SMPL-layout body: " + "; ".join(problems))

    @property
    def num_betas(self) -> int:
        return self.shapedirs.shape[2]

    @property
    def num_vertices(self) -> int:
        return self.v_template.shape[0]

    @property
    def joint_names(self) -> tuple:
        return JOINT_NAMES

    # -- the forward pass, step by step -------------------------------------------------------

    def _betas(self, betas, frames: int) -> np.ndarray:
        """Betas as [T,B], zero-padded or truncated to the model's B."""
        b = np.atleast_2d(np.asarray(betas, dtype=np.float64))
        out = np.zeros((b.shape[0], self.num_betas))
        k = min(b.shape[1], self.num_betas)
        out[:, :k] = b[:, :k]
        return np.broadcast_to(out, (frames, self.num_betas)) if out.shape[0] == 1 else out

    def shaped_vertices(self, betas, vertex_ids=None) -> np.ndarray:
        """Shape blend shapes: v_template + S·β -> [T,V,3] (or [T,len(ids),3])."""
        b = self._betas(betas, 1)
        tmpl, dirs = self.v_template, self.shapedirs
        if vertex_ids is not None:
            tmpl, dirs = tmpl[vertex_ids], dirs[vertex_ids]
        return tmpl[None] + np.einsum("vcb,tb->tvc", dirs, b)

    def rest_joints(self, betas) -> np.ndarray:
        """Joint regression on the shaped body: [T,24,3] for betas [T,B] ([1,24,3] for [B])."""
        b = self._betas(betas, 1)
        if self._joint_basis is None:  # J·v_template and J·S, computed once
            self._joint_basis = (self.J_regressor @ self.v_template,
                                 np.einsum("jv,vcb->jcb", self.J_regressor, self.shapedirs))
        j_tmpl, j_dirs = self._joint_basis
        return j_tmpl[None] + np.einsum("jcb,tb->tjc", j_dirs, b)

    def joint_transforms(self, rest_joints, local_rot):
        """Rigid transforms along this body's tree (see :func:`rigid_transforms`)."""
        return rigid_transforms(self.parents, rest_joints, local_rot)

    def forward(self, betas, pose, trans, vertex_ids=None, dtype=np.float64,
                displacement=None) -> BodyOutput:
        """Pose the body: betas [B] or [T,B], pose [T,24,3] axis-angle, trans [T,3].

        With ``vertex_ids`` only those vertices are shaped, posed and skinned (the cheap path
        for RBM sites); ``vertices`` is then [T,len(vertex_ids),3]. ``dtype=np.float32`` skins
        in single precision (about twice as fast for all vertices, ~1e-6 m from float64);
        joints and rotations stay float64. ``displacement`` [V,3] (all vertices): rest-pose
        offsets added to the shaped surface after the joint regression, so the skeleton does not
        follow them (a performer's surface that the model cannot express).
        """
        pose = np.asarray(pose, dtype=np.float64).reshape(-1, NUM_JOINTS, 3)
        t = pose.shape[0]
        trans = np.broadcast_to(np.asarray(trans, dtype=np.float64).reshape(-1, 3), (t, 3))
        b = self._betas(betas, t)
        per_frame_shape = np.asarray(betas).ndim == 2 and np.asarray(betas).shape[0] > 1
        b_shape = b if per_frame_shape else b[:1]

        ids = slice(None) if vertex_ids is None else np.asarray(vertex_ids, dtype=np.int64)
        v_shaped = self.shaped_vertices(b_shape, None if vertex_ids is None else ids)
        if displacement is not None:
            v_shaped = v_shaped + np.asarray(displacement, dtype=np.float64)[ids]
        rest = self.rest_joints(b_shape)
        local_rot = axis_angle_to_matrix(pose)
        rot, pos = self.joint_transforms(rest, local_rot)

        if self.posedirs is not None:
            pose_feature = (local_rot[:, 1:] - np.eye(3)).reshape(t, -1)
            v_shaped = v_shaped + np.einsum("vcp,tp->tvc", self.posedirs[ids], pose_feature)
        dt = np.dtype(dtype)
        verts = skin(v_shaped.astype(dt, copy=False), self.weights[ids].astype(dt, copy=False),
                     rot.astype(dt, copy=False), pos.astype(dt, copy=False), rest.astype(dt, copy=False))
        verts += trans[:, None].astype(dt, copy=False)
        return BodyOutput(vertices=verts, joints=pos + trans[:, None], rotations=rot)


def rigid_transforms(parents, rest_joints, local_rot):
    """Rigid transforms along a kinematic tree: global rotations [T,J,3,3], joint positions [T,J,3].

    ``rest_joints`` [T or 1,J,3]; ``local_rot`` [T,J,3,3] relative to each parent; parents
    listed before their children, the root's parent -1.
    """
    t, n = local_rot.shape[:2]
    rest = np.broadcast_to(rest_joints, (t, n, 3))
    rot = np.empty_like(local_rot)
    pos = np.empty((t, n, 3), dtype=local_rot.dtype)
    rot[:, 0], pos[:, 0] = local_rot[:, 0], rest[:, 0]
    for j in range(1, n):
        p = parents[j]
        rot[:, j] = rot[:, p] @ local_rot[:, j]
        pos[:, j] = pos[:, p] + np.einsum("tij,tj->ti", rot[:, p], rest[:, j] - rest[:, p])
    return rot, pos


def skin(vertices, weights, rot, pos, rest_joints):
    """Linear blend skinning (SMPL Eq. 2): v' = sum_j w_j G_j [I | -J_j^rest] v.

    ``vertices`` [T or 1,V,3] rest-pose (shaped) points, ``weights`` [V,J], ``rot`` [T,J,3,3]
    and ``pos`` [T,J,3] from :func:`rigid_transforms`, ``rest_joints`` [T or 1,J,3] -> [T,V,3].
    """
    t = rot.shape[0]
    n_v = weights.shape[0]
    used = np.nonzero(weights.any(axis=0))[0]           # the joints that skin these vertices
    k = len(used)
    rest = np.broadcast_to(rest_joints, (t,) + rest_joints.shape[1:])[:, used].transpose(1, 0, 2)
    out = np.empty((t, n_v, 3), dtype=np.result_type(vertices, rot))
    if vertices.shape[0] == 1:
        # The homogeneous rest point goes into the weights: v'_c = Σ_(j,d) (w_j x_d) A_j[c, d].
        x = np.concatenate([vertices[0], np.ones((n_v, 1), vertices.dtype)], axis=1)
        wx = (weights[:, used, None] * x[:, None, :]).reshape(n_v, 4 * k)
    step = max(1, _SKIN_CHUNK // max(n_v, 1))
    for s in range(0, t, step):
        e = min(t, s + step)
        # Per-joint 3x4 transforms A_j = [G_j | p_j - G_j J_j^rest], joint-major and column by
        # column ([J, d, T, c]), so that one matrix product blends them for every vertex and frame.
        a = np.empty((k, 4, e - s, 3), dtype=rot.dtype)
        g = rot[s:e].transpose(1, 3, 0, 2)[used]
        a[:, :3] = g
        j = rest[:, s:e, None, :]
        a[:, 3] = pos[s:e].transpose(1, 0, 2)[used] - (g[:, 0] * j[..., 0] + g[:, 1] * j[..., 1]
                                                       + g[:, 2] * j[..., 2])
        if vertices.shape[0] == 1:
            out[s:e] = (wx @ a.reshape(4 * k, 3 * (e - s))).reshape(n_v, e - s, 3).transpose(1, 0, 2)
        else:
            m = weights[:, used] @ a.reshape(k, 12 * (e - s))
            m = m.reshape(n_v, 4, e - s, 3)
            out[s:e] = (np.einsum("vdtc,tvd->tvc", m[:, :3], vertices[s:e]) + m[:, 3].transpose(1, 0, 2))
    return out


def _from_arrays(arrays, name) -> BodyModel:
    """Build a body from a mapping with SMPL's official key names."""
    required = ("v_template", "shapedirs", "J_regressor", "weights", "f")
    missing = [k for k in required if k not in arrays]
    if missing:
        raise RbmModelError(f"{name}: missing SMPL keys {missing}; an SMPL model file has "
                            f"{list(required) + ['posedirs', 'kintree_table']}")
    try:
        kintree = arrays.get("kintree_table")
        parents = SMPL_PARENTS if kintree is None else np.asarray(kintree)[0].astype(np.int64)
        return BodyModel(
            v_template=arrays["v_template"], shapedirs=arrays["shapedirs"],
            J_regressor=arrays["J_regressor"], weights=arrays["weights"], faces=arrays["f"],
            parents=parents, posedirs=arrays.get("posedirs"), name=name)
    except (TypeError, ValueError, IndexError) as exc:   # arrays of the wrong kind
        raise RbmModelError(f"{name}: SMPL arrays of the wrong type or shape ({exc})") from exc


def _load_npz(path) -> BodyModel:
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError) as exc:
        raise RbmModelError(f"{path}: cannot read as an npz body model ({exc})") from exc
    return _from_arrays(arrays, str(path))


class _ChumpyArray:
    """Stand-in for a chumpy ``Ch`` object in an SMPL pkl: keeps only its value ``x``."""

    def __setstate__(self, state):
        if isinstance(state, tuple):          # (dict state, slot state)
            state = state[0]
        self.x = state.get("x") if isinstance(state, dict) else None

    def value(self, where):
        if self.x is None:
            raise RbmModelError(f"{where}: a chumpy expression without a stored value; load the model "
                                "once with chumpy and save its arrays as an SMPL .npz")
        return np.asarray(self.x)


_MAX_DENSE = 1 << 26   # cells of a densified sparse matrix (512 MiB); SMPL's largest is 24 x 6890


class _SparseMatrix:
    """Stand-in for a scipy.sparse csc/csr matrix in an SMPL pkl: rebuilds the dense array."""

    def __setstate__(self, state):
        self.state = state[0] if isinstance(state, tuple) else state

    def value(self, where):
        st = self.state
        try:
            shape = tuple(int(n) for n in st.get("_shape", st.get("shape")))
            data, indices, indptr = (np.asarray(st[k]) for k in ("data", "indices", "indptr"))
            if len(shape) != 2 or min(shape) < 0 or shape[0] * shape[1] > _MAX_DENSE:
                raise RbmModelError(f"{where}: a sparse matrix of shape {shape} is not an SMPL array "
                                    f"(at most {_MAX_DENSE:,} cells, e.g. the 24 x 6890 joint "
                                    "regressor); the file is damaged or not an SMPL model")
            dense = np.zeros(shape)
            major = np.repeat(np.arange(len(indptr) - 1), np.diff(indptr))
            if self.column_major:
                np.add.at(dense, (indices, major), data)
            else:
                np.add.at(dense, (major, indices), data)
        except (AttributeError, KeyError, TypeError, ValueError, IndexError, MemoryError) as exc:
            raise RbmModelError(f"{where}: malformed sparse matrix ({exc})") from exc
        return dense


class _CscMatrix(_SparseMatrix):
    column_major = True


class _CsrMatrix(_SparseMatrix):
    column_major = False


def _reconstructor(cls, base, state):
    """copyreg._reconstructor, limited to the stand-ins (protocol 0/1 pickles)."""
    if base is not object or cls not in (_ChumpyArray, _CscMatrix, _CsrMatrix):
        raise pickle.UnpicklingError(f"copyreg._reconstructor({cls}, {base}) is not allowed")
    return cls.__new__(cls)


def _frombuffer(buf, dtype, shape, order):
    return np.frombuffer(buf, dtype=dtype).reshape(shape, order=order).copy()


def _codecs_encode(text, encoding="utf-8"):
    """_codecs.encode, which Python 3 uses for bytes in protocol 0-2 pickles (strings only)."""
    if not isinstance(text, str):
        raise pickle.UnpicklingError("_codecs.encode of a non-string is not allowed")
    return text.encode(encoding)


_RECONSTRUCT = np.ndarray.__reduce__(np.zeros(0))[0]   # numpy's own, wherever it lives
_SCALAR = np.float64(0).__reduce__()[0]
_PICKLE_GLOBALS = {
    ("numpy.core.multiarray", "_reconstruct"): _RECONSTRUCT,
    ("numpy._core.multiarray", "_reconstruct"): _RECONSTRUCT,
    ("numpy.core.multiarray", "scalar"): _SCALAR,
    ("numpy._core.multiarray", "scalar"): _SCALAR,
    ("numpy.core.numeric", "_frombuffer"): _frombuffer,
    ("numpy._core.numeric", "_frombuffer"): _frombuffer,
    ("numpy", "ndarray"): np.ndarray,
    ("numpy", "dtype"): np.dtype,
    ("scipy.sparse.csc", "csc_matrix"): _CscMatrix,
    ("scipy.sparse._csc", "csc_matrix"): _CscMatrix,
    ("scipy.sparse.csr", "csr_matrix"): _CsrMatrix,
    ("scipy.sparse._csr", "csr_matrix"): _CsrMatrix,
    ("copy_reg", "_reconstructor"): _reconstructor,
    ("copyreg", "_reconstructor"): _reconstructor,
    ("__builtin__", "object"): object,
    ("builtins", "object"): object,
    ("__builtin__", "set"): set,
    ("builtins", "set"): set,
    ("_codecs", "encode"): _codecs_encode,
}


class _SmplUnpickler(pickle.Unpickler):
    """Unpickler that resolves only the globals an SMPL v1.0/v1.1 pkl needs (numpy arrays, chumpy
    ``Ch`` objects, scipy.sparse csc/csr matrices) to numpy or to local stand-ins; any other
    global is refused, so no code named by the file can run."""

    def __init__(self, fh, path):
        super().__init__(fh, encoding="latin1")   # py2 pickles: byte strings as latin-1
        self.path = path

    def find_class(self, module, name):
        if (module, name) in _PICKLE_GLOBALS:
            return _PICKLE_GLOBALS[(module, name)]
        if module == "chumpy" or module.startswith("chumpy."):
            return _ChumpyArray
        raise RbmModelError(f"{self.path}: refused to load: the pickle asks for {module}.{name}, which "
                            "an SMPL model file never needs (only numpy, chumpy and scipy.sparse "
                            "classes are allowed); use the official SMPL .pkl or an .npz")


def _load_pkl(path) -> BodyModel:
    """An SMPL v1.0/v1.1 .pkl without chumpy or scipy (restricted unpickler, see docs/errors_and_safety.md)."""
    try:
        with open(path, "rb") as fh:
            data = _SmplUnpickler(fh, path).load()
    except RbmModelError:
        raise
    except Exception as exc:  # any malformed byte stream: pickle raises many kinds
        raise RbmModelError(f"{path}: cannot read as an SMPL .pkl ({type(exc).__name__}: {exc})") from exc
    if not isinstance(data, dict):
        raise RbmModelError(f"{path}: an SMPL .pkl holds a dict of arrays, this one a {type(data).__name__}")
    arrays = {k: v.value(f"{path} [{k}]") if isinstance(v, (_ChumpyArray, _SparseMatrix)) else v
              for k, v in data.items()}
    return _from_arrays(arrays, str(path))


def load_body(source="open") -> BodyModel:
    """Load ``"open"`` (the built-in open body) or an SMPL model file (.npz, or v1.0/v1.1 .pkl)."""
    if source == "open":
        if not os.path.exists(OPEN_BODY_PATH):
            raise RbmModelError(f"the built-in open body is missing at {OPEN_BODY_PATH}; "
                                "rebuild it with `python tools/build_open_body.py`")
        body = _load_npz(OPEN_BODY_PATH)
        body.name = "open"
        return body
    path = os.fspath(source)
    if not os.path.isfile(path):
        raise RbmModelError(f"{path}: no such body model file; give 'open' or an SMPL .npz/.pkl")
    if path.lower().endswith(".npz"):
        return _load_npz(path)
    if path.lower().endswith(".pkl"):
        return _load_pkl(path)
    raise RbmModelError(f"{path}: unsupported body model format; supported: 'open' (built in), "
                        "SMPL .npz (official key names) and SMPL v1.0/v1.1 .pkl")

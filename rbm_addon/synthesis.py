"""Virtual RBM poses from body parameters (paper Sec. 3.2, Eq. 1-3).

Only the site vertices and their one-ring are posed (``BodyModel.forward(vertex_ids=...)``);
everything else is vectorised over frames.
"""
from __future__ import annotations

import numpy as np

from .errors import RbmLayoutError
from .rotations import matrix_to_quat
from .tracks import RigidBodyTracks


def cross0(a, b):
    """a × b over axis 0 (component-major arrays [3,...], broadcast over the rest)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape), dtype=np.result_type(a, b))
    np.subtract(a[1] * b[2], a[2] * b[1], out=out[0])
    np.subtract(a[2] * b[0], a[0] * b[2], out=out[1])
    np.subtract(a[0] * b[1], a[1] * b[0], out=out[2])
    return out


def dot0(a, b):
    """a · b over axis 0 (component-major arrays)."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _unit0(v):
    """v / |v| over axis 0."""
    return v / np.maximum(np.sqrt(dot0(v, v)), 1e-12)


def _component_major(vertices, *index_arrays):
    """The vertices [T,K,3] that the index arrays name, as one contiguous [3,T,K'] array, and the
    index arrays renumbered into it (the few rows needed are copied, not the whole mesh)."""
    needed, inverse = np.unique(np.concatenate([np.ravel(i) for i in index_arrays]), return_inverse=True)
    if len(needed) == vertices.shape[1]:             # all of them (a ring): no gather
        return np.ascontiguousarray(np.moveaxis(vertices, -1, 0)), index_arrays
    sizes = np.cumsum([0] + [np.size(i) for i in index_arrays])
    renumbered = [inverse[a:b].reshape(np.shape(i)) for i, a, b in zip(index_arrays, sizes[:-1], sizes[1:])]
    return np.ascontiguousarray(np.moveaxis(vertices[:, needed], -1, 0)), renumbered


def _mwa_sum(V, corners, owner, count):
    """Σ_f α_f n̂_f [3,T,count] over each vertex's incident faces (V [3,T,K] component-major)."""
    v = V[..., corners[:, 0]]                                        # [3,T,P]
    ea = V[..., corners[:, 1]]
    ea -= v
    eb = V[..., corners[:, 2]]
    eb -= v
    normal = cross0(ea, eb)
    sin = np.sqrt(dot0(normal, normal))                              # |ea||eb| sin α
    angle = np.arctan2(sin, dot0(ea, eb))
    angle /= np.maximum(sin, 1e-30, out=sin)
    normal *= angle                                                  # α · unit face normal
    return np.add.reduceat(normal, np.searchsorted(owner, np.arange(count)), axis=-1)


def mwa_normals(vertices, corners, owner, count):
    """Mean-Weighted-by-Angle vertex normals (Jin et al. 2005; paper Sec. 3.2, step 1).

    ``vertices`` [T,K,3]; ``corners`` [P,3] rows of indices into K, each an incident face with
    the vertex of interest first (face orientation kept); ``owner`` [P] non-decreasing, the
    output row of each face; ``count`` the number of output normals. Returns [T,count,3]:
    normalise(Σ_f α_f n̂_f), α_f the face's interior angle at the vertex.
    """
    V, (corners,) = _component_major(vertices, corners)
    return np.moveaxis(_unit0(_mwa_sum(V, corners, owner, count)), 0, -1)


def _frame_axes(vertices, binding, local):
    """Axes x, y, z and vertex positions p [3,T,N] (component-major) of the frames of Eq. 1."""
    n = len(binding.vertex_ids)
    V, (corners, vid, facet) = _component_major(
        vertices, local(binding.incident_corners), local(binding.vertex_ids), local(binding.facet_corners))
    x = _unit0(_mwa_sum(V, corners, binding.incident_site, n))
    p = V[..., vid]
    centroid = V[..., facet].mean(axis=-1)
    z = _unit0(cross0(x, centroid - p))
    return x, cross0(z, x), z, p


def site_frames(vertices, binding, local):
    """Frames F_v of paper Eq. 1 from posed vertices [T,K,3] (K = ``binding.ring_ids``).

    ``local`` maps a global vertex id to its column in ``vertices``. Returns rotations
    [T,N,3,3] with columns x (MWA normal), y = z × x, z = normalise(x × r) (r from v to the
    reference facet's centroid), and the vertex positions p_v [T,N,3].
    """
    x, y, z, p = _frame_axes(vertices, binding, local)
    return np.moveaxis(np.stack([x, y, z], axis=-1), 0, -2), np.moveaxis(p, 0, -1)


def plate_poses(ring_vertices, binding, layout):
    """T_w^o = T_w^v T_v^o (paper Eq. 2) of every site from the posed ring vertices [T,K,3]
    (K = ``binding.ring_ids``): plate rotations [T,N,3,3] and positions [T,N,3]."""
    ring = binding.ring_ids
    x, y, z, p = _frame_axes(ring_vertices, binding, lambda ids: np.searchsorted(ring, ids))
    r_o = np.stack([s.offset_rotation for s in layout.sites])
    p_o = np.stack([s.offset_translation for s in layout.sites])
    t, n = x.shape[1:]
    rot, pos = np.empty((t, n, 3, 3)), np.empty((t, n, 3))
    for i in range(3):                      # row i of F_v R_o and of p_v + F_v p_o
        for j in range(3):
            rot[..., i, j] = x[i] * r_o[:, 0, j] + y[i] * r_o[:, 1, j] + z[i] * r_o[:, 2, j]
        pos[..., i] = p[i] + x[i] * p_o[:, 0] + y[i] * p_o[:, 1] + z[i] * p_o[:, 2]
    return rot, pos


def synthesize(body, layout, betas, pose, trans, fps=60.0, binding=None,
               displacement=None) -> RigidBodyTracks:
    """Virtual RBM tracks for body parameters (paper Eq. 1-3): T_w^o = T_w^v T_v^o.

    ``betas`` [B] or [T,B], ``pose`` [T,24,3] axis-angle, ``trans`` [T,3]; ``binding`` from
    ``layout.bind(body)`` (computed here when omitted; pass it to reuse it over many calls);
    ``displacement`` [V,3]: a rest-pose surface offset (``BodyModel.forward``).
    Returns tracks named ``layout.names``: positions and quaternions (w ≥ 0) of each RBM frame
    F_o in the world, all valid.
    """
    binding = layout.bind(body) if binding is None else binding
    if list(binding.names) != list(layout.names):
        raise RbmLayoutError(f"synthesis: the site binding is for {binding.names}, the layout "
                             f"{layout.name!r} has {layout.names}; bind this layout to the body")
    out = body.forward(betas, pose, trans, vertex_ids=binding.ring_ids, displacement=displacement)
    rot, pos = plate_poses(out.vertices, binding, layout)
    t, n = pos.shape[:2]
    return RigidBodyTracks(names=list(layout.names), fps=fps, positions=pos,
                           quaternions=matrix_to_quat(rot), valid=np.ones((t, n), dtype=bool),
                           metadata={"source": f"synthesis on body {body.name!r}",
                                     "layout": layout.name, "up_axis": "Y"})

"""Virtual RBM poses from body parameters (paper Sec. 3.2, Eq. 1-3).

Only the site vertices and their one-ring are posed (``BodyModel.forward(vertex_ids=...)``);
everything else is vectorised over frames.
"""
from __future__ import annotations

import numpy as np

from .errors import RbmLayoutError
from .rotations import matrix_to_quat
from .tracks import RigidBodyTracks


def _unit(v):
    n = np.sqrt(np.einsum("...c,...c->...", v, v))[..., None]
    return v / np.maximum(n, 1e-12)


def cross(a, b):
    """a × b over the last axis (both [...,3]); faster than ``np.cross`` on small stacks."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape), dtype=np.result_type(a, b))
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    np.subtract(a1 * b2, a2 * b1, out=out[..., 0])
    np.subtract(a2 * b0, a0 * b2, out=out[..., 1])
    np.subtract(a0 * b1, a1 * b0, out=out[..., 2])
    return out


def mwa_normals(vertices, corners, owner, count):
    """Mean-Weighted-by-Angle vertex normals (Jin et al. 2005; paper Sec. 3.2, step 1).

    ``vertices`` [T,K,3]; ``corners`` [P,3] rows of indices into K, each an incident face with
    the vertex of interest first (face orientation kept); ``owner`` [P] non-decreasing, the
    output row of each face; ``count`` the number of output normals. Returns [T,count,3]:
    normalise(Σ_f α_f n̂_f), α_f the face's interior angle at the vertex.
    """
    face = vertices[:, corners]                            # [T,P,3 corners,3]
    ea, eb = face[:, :, 1] - face[:, :, 0], face[:, :, 2] - face[:, :, 0]
    normal = cross(ea, eb)
    sin = np.sqrt(np.einsum("tpc,tpc->tp", normal, normal))  # |ea||eb| sin α
    angle = np.arctan2(sin, np.einsum("tpc,tpc->tp", ea, eb))
    weighted = normal * (angle / np.maximum(sin, 1e-30))[..., None]  # α · unit face normal
    starts = np.searchsorted(owner, np.arange(count))
    return _unit(np.add.reduceat(weighted, starts, axis=1))


def site_frames(vertices, binding, local):
    """Frames F_v of paper Eq. 1 from posed vertices [T,K,3] (K = ``binding.ring_ids``).

    ``local`` maps a global vertex id to its column in ``vertices``. Returns rotations
    [T,N,3,3] with columns x (MWA normal), y = z × x, z = normalise(x × r) (r from v to the
    reference facet's centroid), and the vertex positions p_v [T,N,3].
    """
    n = len(binding.vertex_ids)
    x = mwa_normals(vertices, local(binding.incident_corners), binding.incident_site, n)
    p = vertices[:, local(binding.vertex_ids)]
    centroid = vertices[:, local(binding.facet_corners)].mean(axis=2)
    z = _unit(cross(x, centroid - p))
    y = cross(z, x)
    return np.stack([x, y, z], axis=-1), p


def plate_poses(ring_vertices, binding, layout):
    """T_w^o = T_w^v T_v^o (paper Eq. 2) of every site from the posed ring vertices [T,K,3]
    (K = ``binding.ring_ids``): plate rotations [T,N,3,3], positions [T,N,3], and the site
    frames F_v [T,N,3,3] they were built from (Eq. 1)."""
    ring = binding.ring_ids
    rot_v, p_v = site_frames(ring_vertices, binding, lambda ids: np.searchsorted(ring, ids))
    r_o = np.stack([s.offset_rotation for s in layout.sites])
    p_o = np.stack([s.offset_translation for s in layout.sites])
    rot = rot_v @ r_o
    pos = p_v + (rot_v @ p_o[..., None])[..., 0]
    return rot, pos, rot_v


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
    rot, pos = plate_poses(out.vertices, binding, layout)[:2]
    t, n = pos.shape[:2]
    return RigidBodyTracks(names=list(layout.names), fps=fps, positions=pos,
                           quaternions=matrix_to_quat(rot), valid=np.ones((t, n), dtype=bool),
                           metadata={"source": f"synthesis on body {body.name!r}",
                                     "layout": layout.name, "up_axis": "Y"})

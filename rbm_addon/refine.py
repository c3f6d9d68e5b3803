"""Refinement: the network proposes, the plates decide (docs/refine.md).

A robust non-linear least-squares fit of the body to every valid calibrated plate, started
from the network's motion. The residuals compare each observed plate with the virtual RBM that
:mod:`synthesis` puts on the posed body (the same forward model: site binding, skinning, the
frame of paper Eq. 1 and the offset of Eq. 2): position (m) and geodesic rotation (the
rotation vector of R_obsᵀ R). Priors: closeness to the network's local joint rotations, a
hyperextension limit for knees and elbows, a temporal term on joint accelerations, and a ridge
on the take's shared shape β (in the loaded body's own shape space).

The solver is Gauss-Newton on the per-frame unknowns (the root translation and the local
rotations of the joints some plate depends on, as right-multiplied increments R ← R exp(δ)),
with analytic Jacobians through the kinematic tree: a plate rides rigidly with every joint
that is an ancestor of all the joints skinning its vertex one-ring (dφ = G_j δ, dp = G_j δ ×
(p − J_j)); only the joints that skin part of a ring go through the derivative of the Eq. 1
frame (MWA normal, reference direction). Runs of a few consecutive frames share one
linearisation (the Jacobian and normal matrix of their first frame; every frame its own
residuals and gradient), and all runs of a chunk are solved at once (``np.linalg.solve`` on
[runs, n, n] stacks); the temporal term is an acceleration-penalised smoother after each
iteration. Robustness: IRLS with a Cauchy (or
Huber) weight per plate and frame, on a scale that shrinks over the iterations. β is updated
between pose iterations by a Gauss-Newton step on a frame subsample (Jacobian by forward
differences of the same forward model). The frames still moving after the iterations (the
network had them far off) get one more, at most a third of the take's frames, its temporal step
smoothing only the correction it made; before it, short stretches where the fit rejected every
plate that sees a joint are re-seeded from the frames either side (:func:`_reseed`). A joint
that a plate gap leaves unseen is bridged from the frames either side after every iteration
(:mod:`gap_fill`); the toes, which no plate sees, rest (``RefineWeights.network_toes``).
Pose-corrective blend shapes (a user's SMPL) are in every residual but not in the Jacobian.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields

import numpy as np

from .body import JOINT_NAMES
from .errors import RbmInputError
from .gap_fill import fill_unseen, runs_that_gain, short_runs, unseen_mask
from .pose_prior import HINGES as _HINGES
from .pose_prior import add_prior_terms
from .rotations import (axis_angle_to_quat, matrix_to_axis_angle, quat_conjugate, quat_continuous,
                        quat_multiply, quat_normalize, quat_to_axis_angle, quat_to_matrix)
from .synthesis import cross0, dot0, plate_poses
from .tracks import SmplMotion

CHUNK_FRAMES = 256
SPAN_BLOCK = 64      # spans whose dense Jacobian is formed at once (memory traffic)
SHARE_HZ = 15.0     # linearisations per second of take (share_frames)
BETA_FRAMES = 64
MAX_STEP_RAD = 1.5   # per joint and iteration: a network 120° off is fixed in 3 iterations
MAX_STEP_M = 0.2
_NET_BETAS = 10
TOES = [JOINT_NAMES.index("left_foot"), JOINT_NAMES.index("right_foot")]   # SMPL's toe joints


# σ (mm, degrees, per component) of the plates on each segment, by how far soft tissue moves a
# skin-mounted cluster on it (largest on the thigh and upper arm, least on the bony head, hands
# and feet: docs/capture.md cites the literature; docs/refine.md).
SOFT_TISSUE_CLASSES = {
    "thigh_upper_arm": (("left_hip", "right_hip", "left_shoulder", "right_shoulder"), (6.0, 5.0)),
    "shin_forearm_chest": (("left_knee", "right_knee", "left_elbow", "right_elbow", "spine3"), (4.0, 3.0)),
    "head_hand_foot": (("head", "left_wrist", "right_wrist", "left_ankle", "right_ankle"), (3.0, 2.5)),
}


def _default_plate_sigma():
    return {seg: sigma for segments, sigma in SOFT_TISSUE_CLASSES.values() for seg in segments}


@dataclass
class RefineWeights:
    """Scales (σ) of every term; a residual enters the objective as (r / σ)².

    ``plate_sigma``: {segment joint name: (mm, degrees)} of the plates on that segment (default
    :data:`SOFT_TISSUE_CLASSES`); ``position_mm`` / ``rotation_deg``: those of a plate on any other
    segment; ``loss`` ``"cauchy"`` or ``"huber"``
    on each plate's normalised residual norm, knee ``loss_scale`` (σ units), started
    ``loss_anneal`` times wider and narrowed geometrically to it by the last iteration; ``prior_deg`` / ``prior_free_deg``: closeness
    to the network of a fitted joint that carries a plate's segment, and of one that does not
    (pelvis, spine split, neck, collars: the plates barely tell them apart); ``limit_deg``: hyperextension of knees and elbows beyond
    ``limit_margin_deg``; the anatomical prior learned from the training performers
    (:mod:`pose_prior`), each a factor on its learned σ (0: off): ``hinge``, off-axis turns of
    knees and elbows; ``anatomy``, each joint group's Gaussian; ``anatomy_within``, a frame's
    deviation from the take's mean; ``smooth_hz``: the temporal step after each iteration, an acceleration-penalised
    smoother (:func:`smooth`) of the fitted joints and the translation, gain ½ at this
    frequency (0: none); ``betas``: σ of the shape prior (0 keeps β); ``beta_iterations``: β updates;
    ``network_toes``: the share of the network's toe rotation kept (no plate rides on the toes;
    0, the default, rests them: the network's toes measured further from the truth, docs/refine.md).
    """

    position_mm: float = 4.0
    rotation_deg: float = 3.0
    plate_sigma: dict = field(default_factory=_default_plate_sigma)
    loss: str = "cauchy"
    loss_scale: float = 3.0
    loss_anneal: float = 8.0
    prior_deg: float = 30.0
    prior_free_deg: float = 30.0
    limit_deg: float = 1.0
    limit_margin_deg: float = 5.0
    hinge: float = 1.0
    anatomy: float = 2.0
    anatomy_within: float = 0.0
    smooth_hz: float = 12.0
    betas: float = 0.3
    beta_iterations: int = 2
    network_toes: float = 0.0

    @classmethod
    def parse(cls, text: str) -> "RefineWeights":
        """The defaults with ``text`` ("name=value,name=value", e.g. "smooth_hz=8,anatomy=4")
        applied; every scalar field may be given (``plate_sigma`` may not)."""
        kinds = {f.name: type(getattr(cls(), f.name)) for f in fields(cls) if f.name != "plate_sigma"}
        values = {}
        for item in filter(None, (part.strip() for part in text.split(","))):
            name, eq, value = item.partition("=")
            name = name.strip()
            if not eq or name not in kinds:
                raise RbmInputError(f"refine weights {item!r}: give name=value with a name among "
                                    f"{sorted(kinds)}")
            try:
                values[name] = kinds[name](value.strip())
            except ValueError:
                raise RbmInputError(f"refine weights {item!r}: {value.strip()!r} is not a valid "
                                    f"{kinds[name].__name__}") from None
        weights = cls(**values)
        weights.check()
        return weights

    def check(self):
        if self.loss not in ("cauchy", "huber"):
            raise RbmInputError(f"refine: loss {self.loss!r} must be 'cauchy' or 'huber'")
        may_be_zero = ("beta_iterations", "betas", "smooth_hz", "hinge", "anatomy", "anatomy_within",
                       "network_toes")
        bad = [k for k, v in asdict(self).items()
               if k not in ("loss", "plate_sigma") + may_be_zero
               and not (isinstance(v, (int, float)) and v > 0)]
        bad += [k for k in may_be_zero if not getattr(self, k) >= 0]
        bad += [f"plate_sigma[{k!r}]" for k, v in self.plate_sigma.items()
                if not (len(v) == 2 and all(isinstance(x, (int, float)) and x > 0 for x in v))]
        if bad:
            raise RbmInputError(f"refine: weights {bad} must be positive numbers ({', '.join(may_be_zero)} "
                                "may be 0; plate_sigma maps a segment to (mm, degrees))")


DEFAULT_ITERATIONS = 3
# After the iterations, frames whose largest joint step in the last one still exceeded
# POLISH_DEG get up to POLISH_ITERATIONS more, at the final robust scale; at most
# POLISH_FRACTION of the take's frames (those moving most), which bounds the cost (docs/refine.md).
POLISH_ITERATIONS = 1
POLISH_DEG = 5.0
POLISH_FRACTION = 1 / 3
# Before polishing, a joint every plate seeing it rejects (weight < DOWNWEIGHTED) for at most
# RESEED_MAX_S is re-seeded from the frames either side and polished (docs/refine.md).
RESEED_MAX_S = 1.0
DOWNWEIGHTED = 0.1   # a plate's IRLS weight below this counts as rejected in that frame


# ---------------------------------------------------------------------------------------------
# small rotation helpers


def right_jacobian_inverse(r):
    """J_r⁻¹(r) [...,3,3]: d log(R exp(δ)) / dδ at δ = 0 for R = exp(r) (r [...,3], |r| < π):
    I + ½[r]× + c(θ)[r]×², written out as (1 − cθ²) I + ½[r]× + c r rᵀ."""
    theta2 = np.einsum("...c,...c->...", r, r)
    theta = np.sqrt(theta2)
    th = np.clip(theta, 1e-12, math.pi - 1e-3)
    coef = np.where(theta < 1e-4, 1.0 / 12.0 + theta2 / 720.0,
                    1.0 / th ** 2 - (1.0 + np.cos(th)) / (2.0 * th * np.sin(th)))
    out = r[..., :, None] * r[..., None, :]
    out *= coef[..., None, None]
    diag = 1.0 - coef * theta2
    half = 0.5 * r
    for i in range(3):
        out[..., i, i] += diag
    out[..., 0, 1] -= half[..., 2]
    out[..., 0, 2] += half[..., 1]
    out[..., 1, 0] += half[..., 2]
    out[..., 1, 2] -= half[..., 0]
    out[..., 2, 0] -= half[..., 1]
    out[..., 2, 1] += half[..., 0]
    return out


# ---------------------------------------------------------------------------------------------
# the structure of the problem: which joints each plate depends on, and how


def _ancestors(parents):
    out = []
    for j in range(len(parents)):
        chain, k = [], j
        while k >= 0:
            chain.append(k)
            k = int(parents[k])
        out.append(set(chain))
    return out


def _depth_first(parents):
    """Joints in depth-first pre-order (children in index order)."""
    children = {j: [k for k in range(len(parents)) if parents[k] == j] for j in range(len(parents))}
    order, stack = [], [j for j in range(len(parents)) if parents[j] < 0][::-1]
    while stack:
        j = stack.pop()
        order.append(j)
        stack.extend(children[j][::-1])
    return order


class PlateProblem:
    """The layout's plates on one body: each site's vertex ring, the joints that move it, the
    unknown columns, and the tangent groups for the joints that deform its ring."""

    def __init__(self, body, layout, binding=None, used=None):
        self.body, self.layout = body, layout
        self.used = list(range(len(layout))) if used is None else [int(i) for i in used]
        self.binding = layout.bind(body) if binding is None else binding
        ring = self.binding.ring_ids
        self.local = lambda ids: np.searchsorted(ring, ids)
        weights = body.weights[ring]
        anc = _ancestors(body.parents)
        self.offset_pos = np.stack([s.offset_translation for s in layout.sites])
        b = self.binding
        site_ring, chains, rigid, general = [], [], [], []
        for i in range(len(layout)):
            rows = b.incident_corners[b.incident_site == i]
            ids = self.local(np.unique(np.concatenate([rows.ravel(), b.facet_corners[i]])))
            infl = sorted(set(np.nonzero(weights[ids].max(axis=0) > 0)[0].tolist()))
            chain = sorted(set().union(*(anc[m] for m in infl)))
            site_ring.append(ids)
            chains.append(chain)
            rigid.append([j for j in chain if all(j in anc[m] for m in infl)])
            general.append([j for j in chain if not all(j in anc[m] for m in infl)])
        for i in set(range(len(layout))) - set(self.used):   # plates never seen: no unknowns
            chains[i], rigid[i], general[i] = [], [], []
        self.chains, self.rigid, self.general = chains, rigid, general
        # Unknowns in depth-first order of the tree (a joint group of the prior is a run of columns).
        fitted = set().union(*map(set, chains))
        self.active = [j for j in _depth_first(body.parents) if j in fitted]
        n = self.num_unknowns = 3 + 3 * len(self.active)
        col = {j: 3 + 3 * k for k, j in enumerate(self.active)}
        # Where the Jacobian's entries go in the flat dense [U,6,n] block of one frame (U = the
        # used plates; rows: position, then rotation): translation ones, then the rigid pairs'
        # dφ = G_j and dp = (G_j e_d) × lever (component c, column d).
        row = {i: 6 * u for u, i in enumerate(self.used)}
        three = np.arange(3)
        self.put_trans = np.array([(row[i] + c) * n + c for i in self.used for c in three], dtype=np.int64)
        pairs = [(i, j) for i in range(len(layout)) for j in rigid[i]]
        self.rigid_pairs = tuple(np.array(c, dtype=np.int64).reshape(-1) for c in zip(*pairs)) \
            if pairs else (np.zeros(0, np.int64), np.zeros(0, np.int64))
        base = np.array([row[i] * n + col[j] for i, j in pairs], dtype=np.int64).reshape(-1, 1, 1)
        self.put_rigid_rot = (base + (3 + three[:, None]) * n + three[None, :]).ravel()
        self.put_rigid_pos = (base + three[:, None] * n + three[None, :]).ravel()
        # Skinning pairs (ring vertex k, joint m, weight w) for the deforming joints' tangents.
        pk, pm = np.nonzero(weights > 0)
        self.pairs = (pk, pm, weights[pk, pm])
        self.groups = self._tangent_groups(site_ring, general, anc, col)

    def _tangent_groups(self, site_ring, general, anc, col):
        """Sites grouped by how many ring-deforming joints they have (none: no group)."""
        b, n_unk = self.binding, self.num_unknowns
        pk, pm, pw = self.pairs
        groups = []
        for count in sorted({len(g) for g in general} - {0}):
            sites = [i for i, g in enumerate(general) if len(g) == count]
            ext = np.concatenate([site_ring[i] for i in sites])          # ring columns, per site
            start = np.cumsum([0] + [len(site_ring[i]) for i in sites])
            pos_of = [dict(zip(site_ring[i].tolist(), range(start[n], start[n + 1])))
                      for n, i in enumerate(sites)]
            corners, owner = [], []
            for n, i in enumerate(sites):
                rows = self.local(b.incident_corners[b.incident_site == i])
                corners.append(np.vectorize(pos_of[n].get)(rows))
                owner.append(np.full(len(rows), n))
            vid = np.array([pos_of[n][int(self.local(b.vertex_ids[i]))] for n, i in enumerate(sites)])
            facet = np.stack([np.vectorize(pos_of[n].get)(self.local(b.facet_corners[i]))
                              for n, i in enumerate(sites)])
            # Tangent terms: ext vertex e, slot s (joint g), pair p: coefficient w_p if g is an
            # ancestor-or-self of the pair's joint.
            te, ts, tp, tg = [], [], [], []
            for n, i in enumerate(sites):
                for e_local, k in enumerate(site_ring[i]):
                    e = start[n] + e_local
                    for s, g in enumerate(general[i]):
                        for p in np.nonzero(pk == k)[0]:
                            if g in anc[pm[p]]:
                                te.append(e), ts.append(s), tp.append(p), tg.append(g)
            key = np.array(te) * count + np.array(ts)            # sorted: built in (e, s) order
            starts = np.concatenate([[0], np.nonzero(np.diff(key))[0] + 1])
            # dφ, dp [3,D,n] of the group's plates go to rows (rotation, position) × joint columns.
            base = np.array([[6 * self.used.index(i) * n_unk + col[g] + d
                              for g in general[i] for d in range(3)] for i in sites], dtype=np.int64).T[None]
            put_rot = (base + (3 + np.arange(3))[:, None, None] * n_unk).ravel()
            put_pos = (base + np.arange(3)[:, None, None] * n_unk).ravel()
            groups.append(dict(slot_keys=key[starts], slot_starts=starts, sites=sites, ext=ext, corners=np.concatenate(corners),
                               put_rot=put_rot, put_pos=put_pos,
                               owner=np.concatenate(owner), vid=vid, facet=facet,
                               joints=np.array([general[i] for i in sites]), count=count,
                               ext_site=np.repeat(np.arange(len(sites)), np.diff(start)),
                               te=np.array(te), ts=np.array(ts), tp=np.array(tp), tg=np.array(tg)))
        return groups

    # -- the forward model and its Jacobian ------------------------------------------------------

    def forward(self, betas, pose, trans):
        """Posed ring, joints, global rotations and the plates (the synthesis forward model)."""
        out = self.body.forward(betas, pose, trans, vertex_ids=self.binding.ring_ids)
        rot, pos = plate_poses(out.vertices, self.binding, self.layout)
        return dict(vertices=out.vertices, joints=out.joints, rotations=out.rotations,
                    plate_rot=rot, plate_pos=pos)

    def jacobians(self, state, shaped, rest):
        """Dense Jacobian [T,U,6,n] of the U used plates (rows: position, then the world
        rotation as a left increment exp(φ)R) w.r.t. all unknowns (translation, δ of each fitted
        joint); zero outside each plate's chain."""
        g_rot, joints, pos = state["rotations"], state["joints"], state["plate_pos"]
        t = pos.shape[0]
        out = np.zeros((t, len(self.used) * 6 * self.num_unknowns))
        out[:, self.put_trans] = 1.0
        # Rigid chain joints of every site at once: dφ = G_j, dp = (G_j e_c) × (p − J_j).
        site, joint = self.rigid_pairs
        g = g_rot[:, joint]                                                 # [T,Q,3,3]
        lever = pos[:, site] - joints[:, joint]                             # [T,Q,3]
        out[:, self.put_rigid_rot] = g.reshape(t, -1)
        l0, l1, l2 = (lever[..., c, None] for c in range(3))
        g0, g1, g2 = g[..., 0, :], g[..., 1, :], g[..., 2, :]                # rows of G_j
        out[:, self.put_rigid_pos] = np.stack([l2 * g1 - l1 * g2, l0 * g2 - l2 * g0, l1 * g0 - l0 * g1],
                                              axis=2).reshape(t, -1)
        for grp in self.groups:
            dphi, dpos = self._group_tangents(grp, state, shaped, rest)
            out[:, grp["put_rot"]] = dphi.reshape(t, -1)
            out[:, grp["put_pos"]] = dpos.reshape(t, -1)
        return out.reshape(t, len(self.used), 6, self.num_unknowns)

    def _group_tangents(self, grp, state, shaped, rest):
        """dφ, dp [T,3,3·count,n] of a group's plates w.r.t. its ring-deforming joints, by
        forward-mode differentiation of Eq. 1 (MWA normal, reference facet) and Eq. 2."""
        g_rot, joints = state["rotations"], state["joints"]
        pk, pm, pw = self.pairs
        t = g_rot.shape[0]
        te, ts, tp, tg = grp["te"], grp["ts"], grp["tp"], grp["tg"]
        # a_{e,s} = Σ_p w_p (x_p − J_g): the part of vertex e carried by joint g's subtree.
        m, k = pm[tp], pk[tp]
        x = np.einsum("tpab,pb->tpa", g_rot[:, m], shaped[k] - rest[m]) + joints[:, m]
        contrib = pw[tp][None, :, None] * (x - joints[:, tg])
        count = grp["count"]
        n_ext = len(grp["ext"])
        a = np.zeros((t, n_ext * count, 3))
        a[:, grp["slot_keys"]] = np.add.reduceat(contrib, grp["slot_starts"], axis=1)
        a = np.moveaxis(a.reshape(t, n_ext, count, 3), (3, 2), (0, 1))   # [3,count,T,n_ext]
        # dV_e / dδ_{g,c} = (G_g e_c) × a_{e,g}; slot s of ext vertex e is its site's s-th joint;
        # direction 3s + c, component-major [3,D,T,n_ext].
        gsel = g_rot[:, grp["joints"][grp["ext_site"]]]                   # [T,n_ext,count,3,3]
        dv = cross0(np.ascontiguousarray(gsel.transpose(3, 2, 4, 0, 1)), a[:, :, None])
        verts = np.ascontiguousarray(np.moveaxis(state["vertices"][:, grp["ext"]], -1, 0))
        return self._frame_tangents(grp, verts, dv.reshape(3, 3 * count, t, n_ext))

    def _frame_tangents(self, grp, V, dV):
        """Forward-mode derivative of the plates' frames (Eq. 1) and positions (Eq. 2) along the
        ring-vertex directions ``dV`` [3,D,T,n_ext] at the vertices ``V`` [3,T,n_ext]; computed
        component-major (every operation runs over long contiguous rows). Returns dφ, dp [T,3,D,n]."""
        corners, owner, vid, facet = grp["corners"], grp["owner"], grp["vid"], grp["facet"]
        n = len(vid)
        v, a, b = (V[..., corners[:, k]] for k in range(3))             # [3,T,P]
        dvv, da, db = (dV[..., corners[:, k]] for k in range(3))        # [3,D,T,P]
        ea, eb = a - v, b - v
        dea, deb = da - dvv, db - dvv
        normal = cross0(ea, eb)
        dnormal = cross0(ea[:, None], deb) - cross0(eb[:, None], dea)
        sin = np.sqrt(dot0(normal, normal))
        inv_sin = 1.0 / np.maximum(sin, 1e-30)
        dsin = dot0(normal[:, None], dnormal) * inv_sin
        cos = dot0(ea, eb)
        dcos = dot0(dea, eb[:, None]) + dot0(ea[:, None], deb)
        ratio = np.arctan2(sin, cos) * inv_sin
        dangle = (cos * dsin - sin * dcos) / (sin ** 2 + cos ** 2)
        dratio = (dangle - ratio * dsin) * inv_sin
        starts = np.searchsorted(owner, np.arange(n))
        m = np.add.reduceat(normal * ratio, starts, axis=-1)            # [3,T,n]
        dm = np.add.reduceat(dnormal * ratio + normal[:, None] * dratio, starts, axis=-1)
        x, dx = _unit_tangent(m, dm)
        p, dp = V[..., vid], dV[..., vid]
        r = V[..., facet].mean(axis=-1) - p
        dr = dV[..., facet].mean(axis=-1) - dp
        z, dz = _unit_tangent(cross0(x, r), cross0(x[:, None], dr) - cross0(r[:, None], dx))
        y = cross0(z, x)
        dy = cross0(z[:, None], dx) - cross0(x[:, None], dz)
        # φ = ½ Σ_i f_i × df_i (a left increment of the frame); p_plate = p_v + F p_o.
        dphi = 0.5 * (cross0(x[:, None], dx) + cross0(y[:, None], dy) + cross0(z[:, None], dz))
        po = self.offset_pos[grp["sites"]].T                              # [3,n]
        dpos = dp + dx * po[0] + dy * po[1] + dz * po[2]
        return np.moveaxis(dphi, 2, 0), np.moveaxis(dpos, 2, 0)


def _unit_tangent(u, du):
    """u/|u| [3,...] and its derivative along du [3,D,...]."""
    norm = np.sqrt(dot0(u, u))
    x = u / norm
    return x, (du - x[:, None] * dot0(x[:, None], du)) / norm


# ---------------------------------------------------------------------------------------------
# the objective's terms


def _anneal(factor, it, iterations):
    """Widening of the robust scale at iteration ``it`` of ``iterations``: geometric from
    ``factor`` at the first to 1 at the last (√factor when there is only one)."""
    if iterations <= 1:
        return math.sqrt(factor)
    return factor ** max(0.0, 1.0 - it / (iterations - 1))


def _robust(norm, scale, loss):
    """IRLS weight of a plate with normalised residual norm ``norm`` (Cauchy or Huber)."""
    if loss == "cauchy":
        return 1.0 / (1.0 + (norm / scale) ** 2)
    return np.minimum(1.0, scale / np.maximum(norm, 1e-12))


def plate_residuals(state, obs_rot, obs_pos):
    """Position (m) and rotation (rotation vector of R_obsᵀ R, rad) residuals [T,N,3] each."""
    r_pos = state["plate_pos"] - obs_pos
    r_rot = matrix_to_axis_angle(np.swapaxes(obs_rot, -1, -2) @ state["plate_rot"])
    return r_pos, r_rot


def _robust_cost(norm, scale, loss):
    """ρ of a plate's normalised residual norm, whose IRLS weight ρ'(s)/s is :func:`_robust`."""
    if loss == "cauchy":
        return 0.5 * scale ** 2 * np.log1p((norm / scale) ** 2)
    return np.where(norm <= scale, 0.5 * norm ** 2, scale * norm - 0.5 * scale ** 2)


def _plate_norms(r_pos, r_rot, sig):
    """σ-normalised 6-vector norm [T,N] of each plate's residuals."""
    return np.sqrt(np.sum((r_pos / sig["pos"][:, None]) ** 2, -1)
                   + np.sum((r_rot / sig["rot"][:, None]) ** 2, -1))


def _plate_weights(r_pos, r_rot, valid, sig, scale, loss):
    """Robust weight [T,N] of each plate and frame from its residuals (σ-normalised 6-vector norm);
    0 where the plate is not seen."""
    return _robust(_plate_norms(r_pos, r_rot, sig), scale, loss) * valid


def _sigmas(w, layout):
    """σ of every term in SI units; ``pos`` / ``rot`` [N]: each plate's, in ``layout`` order."""
    per_plate = [w.plate_sigma.get(site.segment, (w.position_mm, w.rotation_deg)) for site in layout.sites]
    return dict(pos=np.array([mm for mm, _ in per_plate]) / 1000.0,
                rot=np.radians([deg for _, deg in per_plate]),
                prior_scales=dict(hinge=w.hinge, groups=w.anatomy, within=w.anatomy_within),
                prior=math.radians(w.prior_deg), prior_free=math.radians(w.prior_free_deg),
                limit=math.radians(w.limit_deg),
                margin=math.radians(w.limit_margin_deg),
                )


def smooth(x, fps, cutoff_hz):
    """Acceleration-penalised smoothing along axis 0: argmin_y ‖y − x‖² + λ‖Δ²y‖² (Whittaker),
    λ set so the gain is ½ at ``cutoff_hz``; solved in the Fourier domain on the signal padded
    at each end by its point reflection (so straight lines pass unchanged, ends included)."""
    x = np.asarray(x, dtype=np.float64)
    t = x.shape[0]
    if t < 3 or not 0 < cutoff_hz < fps / 2:
        return x.copy()
    lam = 1.0 / (2.0 - 2.0 * math.cos(2.0 * math.pi * cutoff_hz / fps)) ** 2
    pad = min(t - 1, int(math.ceil(6.0 * fps / cutoff_hz)))
    x = np.moveaxis(x, 0, -1)                    # time last: the transforms run over contiguous rows
    ext = np.concatenate([2 * x[..., :1] - x[..., pad:0:-1], x, 2 * x[..., -1:] - x[..., -2:-pad - 2:-1]],
                         axis=-1)
    n = ext.shape[-1]
    w = 2.0 * math.pi * np.fft.rfftfreq(n)
    gain = 1.0 / (1.0 + lam * (2.0 - 2.0 * np.cos(w)) ** 2)
    return np.moveaxis(np.fft.irfft(np.fft.rfft(ext, axis=-1) * gain, n=n, axis=-1)[..., pad:pad + t], -1, 0)


def smooth_motion(pose, trans, active, fps, cutoff_hz, free):
    """The temporal step: :func:`smooth` of the fitted joints' rotations (sign-continuous
    quaternions, renormalised) and of the translation; frames not ``free`` are kept."""
    if not cutoff_hz:
        return pose, trans
    q = quat_continuous(axis_angle_to_quat(pose[:, active]), axis=0)
    smoothed = quat_to_axis_angle(quat_normalize(smooth(q, fps, cutoff_hz)))
    pose, trans = pose.copy(), trans.copy()
    pose[np.ix_(np.nonzero(free)[0], active)] = smoothed[free]
    trans[free] = smooth(trans, fps, cutoff_hz)[free]
    return pose, trans


def smooth_correction(pose, trans, new_pose, new_trans, active, fps, cutoff_hz, free):
    """The temporal step of a polishing iteration: :func:`smooth` of the correction it made (the
    quaternion and translation differences from ``pose``, ``trans``), so the frames it did not
    solve keep their smoothed motion but for the spread of their neighbours' corrections."""
    if not cutoff_hz:
        return new_pose, new_trans
    q0 = quat_continuous(axis_angle_to_quat(pose[:, active]), axis=0)
    q1 = axis_angle_to_quat(new_pose[:, active])
    q1 = np.where(np.sum(q1 * q0, axis=-1, keepdims=True) < 0, -q1, q1)
    smoothed = quat_to_axis_angle(quat_normalize(q0 + smooth(q1 - q0, fps, cutoff_hz)))
    out_pose, out_trans = new_pose.copy(), new_trans.copy()
    out_pose[np.ix_(np.nonzero(free)[0], active)] = smoothed[free]
    out_trans[free] = (trans + smooth(new_trans - trans, fps, cutoff_hz))[free]
    return out_pose, out_trans


def _diagonal_blocks(H):
    """The 3×3 diagonal blocks of the joints in H [T,n,n] (after the translation's) as a
    writeable view [T,A,3,3]."""
    st = H.strides
    count = (H.shape[1] - 3) // 3
    return np.lib.stride_tricks.as_strided(H[:, 3:, 3:], shape=(H.shape[0], count, 3, 3),
                                           strides=(st[0], 3 * (st[1] + st[2]), st[1], st[2]))


def _hinge_excess(pose, active, sig):
    """Hyperextension beyond the margin (rad, > 0 when the limit acts) [T,len(_HINGES)]; −inf
    for a hinge joint that is not fitted."""
    out = np.full((len(pose), len(_HINGES)), -np.inf)
    for h, (joint, axis, sign) in enumerate(_HINGES):
        if joint in active:
            out[:, h] = sign * pose[:, joint, axis] - sig["margin"]
    return out


def _joint_terms(H, g, pose, net_quat, active, pinned, sig, at=None, take_mean=None):
    """Prior (closeness to the network; ``pinned`` [A]: the joint carries a plate's segment),
    the anatomical prior (:func:`pose_prior.add_prior_terms`; ``take_mean`` [24,3] the take's
    current mean pose) and hinge limits, on every fitted joint, in place: ``g`` [T,n] at every
    frame; ``H`` [len(at),n,n] at the frames ``at`` (default all), the first frames of spans
    running to the next, a limit's curvature wherever its span is over the limit. H or g may be None."""
    sel = slice(None) if at is None else at
    # (log(R_netᵀ R_j) / σ)² on every fitted joint; J_r⁻¹(r)ᵀ r = r: the gradient needs no Jacobian.
    r = quat_to_axis_angle(quat_multiply(quat_conjugate(net_quat[:, active]),
                                         axis_angle_to_quat(pose[:, active])))
    sigma = np.where(pinned, sig["prior"], sig["prior_free"])[None, :, None]
    if H is not None:
        jr = right_jacobian_inverse(r[sel]) / sigma[..., None]
        _diagonal_blocks(H)[...] += np.swapaxes(jr, -1, -2) @ jr
    if g is not None:
        g[:, 3:] -= (r / sigma ** 2).reshape(len(g), -1)
    jr = right_jacobian_inverse(pose[:, active])
    add_prior_terms(H, g, pose, active, jr, take_mean, at=at, **sig["prior_scales"])
    excess = _hinge_excess(pose, active, sig)
    limit_on = excess > 0 if at is None else np.maximum.reduceat(excess > 0, at, axis=0)
    for h, (joint, axis, sign) in enumerate(_HINGES):
        if joint not in active:
            continue
        a = active.index(joint)
        row = sign * jr[:, a, axis, :] / sig["limit"]                              # [T,3]
        sl = slice(3 + 3 * a, 6 + 3 * a)
        if H is not None:
            where = np.nonzero(limit_on[:, h])[0]
            lim = row[sel][where]
            H[where, sl, sl] += lim[:, :, None] * lim[:, None, :]
        if g is not None:
            where = np.nonzero(excess[:, h] > 0)[0]
            g[where, sl] -= row[where] * (excess[where, h] / sig["limit"])[:, None]


def _plate_rows(jac, dlog, sig_pos, sig_rot, root_weight, dtype=np.float64):
    """Weighted rows [T,6U,n] of the plates' Jacobian ``jac`` [T,U,6,n]: position rows / σ, rotation
    rows through the rotation-residual map ``dlog`` = J_r⁻¹Rᵀ [T,U,3,3] / σ, times √weight [T,U]."""
    t, u, _, n = jac.shape
    rows = np.empty((t, u, 6, n), dtype=dtype)
    np.multiply(jac[:, :, :3], (root_weight / sig_pos)[:, :, None, None], out=rows[:, :, :3])
    np.matmul(dlog * (root_weight / sig_rot)[:, :, None, None], jac[:, :, 3:], out=rows[:, :, 3:])
    return rows.reshape(t, 6 * u, n)


def _rotation_maps(r_rot, plate_rot):
    """J_r⁻¹(r) Rᵀ [...,3,3]: d r / dφ of the rotation residual r = log(R_obsᵀ R) for a left
    increment exp(φ)R."""
    return right_jacobian_inverse(r_rot) @ np.swapaxes(plate_rot, -1, -2)


def _plate_terms(problem, H, g, state, jac, obs, valid, sig, scale, loss):
    """Σ over fitted plates of w·AᵀA and −w·Aᵀr (IRLS), in place; returns the weights [T,N],
    the weighted Jacobian rows [T,6U,n] and residuals [T,6U] of the U fitted plates."""
    used = problem.used
    r_pos, r_rot = plate_residuals(state, *obs)
    weight = _plate_weights(r_pos, r_rot, valid, sig, scale, loss)
    sw = np.sqrt(weight[:, used])
    rows = _plate_rows(jac, _rotation_maps(r_rot[:, used], state["plate_rot"][:, used]),
                       sig["pos"][used], sig["rot"][used], sw)
    res = (np.concatenate([r_pos[:, used] / sig["pos"][used, None], r_rot[:, used] / sig["rot"][used, None]],
                          axis=-1) * sw[..., None]).reshape(len(weight), -1)
    # AᵀA in single precision (half the time of the biggest product; a Gauss-Newton step does not
    # need more: the gradient, the priors and the solve stay double).
    rows32 = rows.astype(np.float32)
    H += np.swapaxes(rows32, 1, 2) @ rows32
    g -= (np.swapaxes(rows, 1, 2) @ res[..., None])[..., 0]
    return weight, rows, res


def share_frames(fps):
    """Frames that share one linearisation (:func:`_pose_step`): 1/:data:`SHARE_HZ` s of take."""
    return max(1, int(round(fps / SHARE_HZ)))


def _pose_step(problem, state, shaped, rest, obs, valid, pose, net_quat, pinned, sig, scale,
               loss, share, take_mean=None, frames=None):
    """One Gauss-Newton step of every frame of a chunk, the Jacobian and the normal matrix shared
    by spans of ≤ ``share`` consecutive frames that see the same plates (docs/refine.md, "Shared
    linearisation"): each span's first frame (its anchor) gives the plates' Jacobians and H (the
    IRLS weights averaged over the span, the priors at the anchor, a hinge's curvature wherever
    the span hits it); every frame keeps its own residuals, weights, rotation-residual map
    J_r⁻¹Rᵀ and prior gradient, so the step of frame t is H_anchor⁻¹ g_t. With ``share`` 1 this
    is the exact step. ``frames``: the take frame of each row, where they are not consecutive."""
    m, n, used = len(pose), problem.num_unknowns, problem.used
    r_pos, r_rot = plate_residuals(state, *obs)
    weight = _plate_weights(r_pos, r_rot, valid, sig, scale, loss)              # [m,N]
    anchors, span, slot = _spans_of(valid, share, frames)
    w_span = np.add.reduceat(weight, anchors, axis=0) / np.bincount(span)[:, None]
    # g_t = −J_anchorᵀ W_t r_t, laid out [span, place in span, row] (the solve's right-hand sides):
    # the position rows as they are, the rotation rows through this frame's J_r⁻¹Rᵀ, whose
    # transpose takes r to R r (J_r⁻¹(r)ᵀ r = r).
    rot = state["plate_rot"][:, used]
    scaled = np.zeros((len(anchors), share, len(used), 6))
    scaled[span, slot, :, :3] = r_pos[:, used] * (weight[:, used, None] / sig["pos"][used, None] ** 2)
    scaled[span, slot, :, 3:] = (rot @ r_rot[:, used, :, None])[..., 0] \
        * (weight[:, used, None] / sig["rot"][used, None] ** 2)
    scaled = scaled.reshape(len(anchors), share, -1)
    dlog = _rotation_maps(r_rot[anchors][:, used], rot[anchors])
    root_weight = np.sqrt(w_span[:, used])
    H, rhs = np.empty((len(anchors), n, n)), np.empty((len(anchors), n, share))
    for b in range(0, len(anchors), SPAN_BLOCK):       # the dense Jacobian a block of spans at a time
        blk = slice(b, b + SPAN_BLOCK)
        jac = problem.jacobians({k: v[anchors[blk]] for k, v in state.items()}, shaped, rest)  # [span,U,6,n]
        rhs[blk] = -(np.swapaxes(jac.reshape(len(jac), -1, n), 1, 2) @ np.swapaxes(scaled[blk], 1, 2))
        rows = _plate_rows(jac, dlog[blk], sig["pos"][used], sig["rot"][used], root_weight[blk], np.float32)
        # AᵀA in single precision (a Gauss-Newton step needs no more; the gradient and solve are double)
        H[blk] = np.swapaxes(rows, 1, 2) @ rows
    prior = np.zeros((m, n))
    _joint_terms(H, prior, pose, net_quat, problem.active, pinned, sig, anchors, take_mean)
    rhs[span, :, slot] += prior
    return np.linalg.solve(H, rhs)[span, :, slot]


def _most_moving(moving, step, cap):
    """``moving`` [T] cut to the ``cap`` frames with the largest ``step`` when it holds more."""
    if moving.sum() <= cap:
        return moving
    out = np.zeros_like(moving)
    out[np.argsort(np.where(moving, -step, np.inf), kind="stable")[:cap]] = True
    return out


def _spans_of(valid, share, frames=None):
    """Spans of at most ``share`` consecutive frames that see the same plates (a plate appearing
    or vanishing starts a new span, so no span's H holds a plate some of its frames lack; so does
    a gap in ``frames``, the take frame of each row when not all are refined): the first row of
    each span, each row's span and its place in it."""
    m = len(valid)
    frame = np.arange(m)
    change = np.ones(m, dtype=bool)
    change[1:] = np.any(valid[1:] != valid[:-1], axis=1)
    if frames is not None:
        change[1:] |= np.diff(frames) != 1
    since = frame - np.maximum.accumulate(np.where(change, frame, 0))
    first = change | (since % share == 0)
    anchors = np.nonzero(first)[0]
    span = np.cumsum(first) - 1
    return anchors, span, frame - anchors[span]


def _apply_step(pose, trans, delta, active):
    """R_j ← R_j exp(δ_j) for the fitted joints, γ ← γ + δ_γ; steps clamped."""
    dt = delta[:, :3]
    n = np.linalg.norm(dt, axis=-1, keepdims=True)
    trans = trans + dt * np.minimum(1.0, MAX_STEP_M / np.maximum(n, 1e-12))
    d = delta[:, 3:].reshape(len(delta), len(active), 3)
    n = np.linalg.norm(d, axis=-1, keepdims=True)
    d = d * np.minimum(1.0, MAX_STEP_RAD / np.maximum(n, 1e-12))
    pose = pose.copy()
    pose[:, active] = quat_to_axis_angle(quat_multiply(axis_angle_to_quat(pose[:, active]),
                                                       axis_angle_to_quat(d)))
    return pose, trans


# ---------------------------------------------------------------------------------------------
# the solve


def _observations(tracks, layout, frames):
    """Observed plate rotations [T,N,3,3], positions [T,N,3] and validity [T,N] in ``layout``
    order; a plate the take does not have is invalid throughout (a partial capture)."""
    t, n = tracks.num_frames, len(layout)
    if t != frames:
        raise RbmInputError(f"refine: the motion has {frames} frames, the tracks {t}; refine the "
                            "motion against the tracks it was solved from")
    pos, quat = np.zeros((t, n, 3)), np.zeros((t, n, 4))
    quat[..., 0] = 1.0
    valid = np.zeros((t, n), dtype=bool)
    for i, name in enumerate(layout.names):
        if name in tracks.names:
            c = tracks.index(name)
            pos[:, i], quat[:, i], valid[:, i] = tracks.positions[:, c], tracks.quaternions[:, c], tracks.valid[:, c]
    valid &= np.isfinite(pos).all(-1) & np.isfinite(quat).all(-1)
    pos = np.where(valid[..., None], pos, 0.0)
    quat = np.where(valid[..., None], quat, np.array([1.0, 0, 0, 0]))
    return quat_to_matrix(quat_normalize(quat)), pos, valid


def _beta_step(problem, betas, pose, trans, obs, valid, net_quat, pinned, sig, scale, loss,
               sigma_beta):
    """One Gauss-Newton step on the shared β jointly with the poses of a frame subsample: the
    per-frame pose blocks are eliminated (Schur complement, as for the shared camera of bundle
    adjustment), so β does not absorb what the poses would fix. ∂r/∂β by forward differences
    of the same forward model."""
    seen = np.nonzero(valid.any(axis=1))[0]
    if len(seen) == 0:
        return betas
    pick = seen[np.linspace(0, len(seen) - 1, min(BETA_FRAMES, len(seen))).astype(int)]
    o_rot, o_pos, v = obs[0][pick], obs[1][pick], valid[pick]
    k = min(_NET_BETAS, problem.body.num_betas, len(betas))
    body, n, used = problem.body, problem.num_unknowns, problem.used
    st = problem.forward(betas, pose[pick], trans[pick])
    jac = problem.jacobians(st, body.shaped_vertices(betas, problem.binding.ring_ids)[0],
                            body.rest_joints(betas)[0])
    H = np.zeros((len(pick), n, n))
    g = np.zeros((len(pick), n))
    weight, rows, res = _plate_terms(problem, H, g, st, jac, (o_rot, o_pos), v, sig, scale, loss)
    _joint_terms(H, g, pose[pick], net_quat[pick], problem.active, pinned, sig,
                 take_mean=pose[seen].mean(axis=0))
    sw = np.sqrt(weight[:, used])[..., None]

    def weighted(b):
        r_pos, r_rot = plate_residuals(problem.forward(b, pose[pick], trans[pick]), o_rot, o_pos)
        r = np.concatenate([r_pos / sig["pos"][:, None], r_rot / sig["rot"][:, None]], axis=-1)[:, used] * sw
        return r.reshape(len(pick), -1)

    h = 1e-4
    steps = [betas + h * np.eye(len(betas))[b] for b in range(k)]
    jb = np.stack([(weighted(b) - res) / h for b in steps], axis=-1)             # [F,6U,k]
    cross = np.swapaxes(rows, 1, 2) @ jb                                          # [F,n,k]
    solved = np.linalg.solve(H, np.concatenate([cross, g[..., None]], axis=-1))
    lhs = np.einsum("fri,frj->ij", jb, jb) - np.einsum("fni,fnj->ij", cross, solved[..., :k])
    rhs = -np.einsum("fri,fr->i", jb, res) - np.einsum("fni,fn->i", cross, solved[..., k])
    lhs += np.eye(k) / sigma_beta ** 2
    rhs -= betas[:k] / sigma_beta ** 2
    out = betas.copy()
    out[:k] = np.clip(betas[:k] + np.linalg.solve(lhs, rhs), -5.0, 5.0)
    return out


def refine(motion, tracks, body, layout, *, weights=None, iterations=None, progress=None,
           binding=None, context=(0, 0), share=None, polish=None) -> SmplMotion:
    """Fit ``motion`` (the network's, on ``body``) to every valid plate of ``tracks`` (calibrated
    virtual-RBM tracks of ``layout``, at the motion's fps and frames); returns the refined
    SmplMotion (docs/refine.md). ``weights``: :class:`RefineWeights`; ``iterations``: pose
    Gauss-Newton iterations (default :data:`DEFAULT_ITERATIONS`); ``progress(fraction, text)``;
    ``binding``: ``layout.bind(body)`` to reuse; ``context`` (before, after): that many frames at
    each end are held fixed (already refined neighbours of a block; they still enter the
    temporal term); ``share``: frames per shared linearisation (default :func:`share_frames`
    of the fps; 1 = every frame its own); ``polish``: the most further iterations for the frames
    still moving by more than :data:`POLISH_DEG` (default :data:`POLISH_ITERATIONS`; 0 = none;
    at most :data:`POLISH_FRACTION` of the frames, those moving most).
    ``metadata["refine"]`` holds per-plate residuals (mm, degrees) and weights per frame,
    ``metadata["refine_polished"]`` the frames each further iteration refined,
    ``metadata["refine_reseeded"]`` the frames re-seeded before it (:func:`_reseed`), and
    ``metadata["warnings"]`` names plates the fit had to down-weight.
    """
    w = weights or RefineWeights()
    w.check()
    iterations = DEFAULT_ITERATIONS if iterations is None else int(iterations)
    polish = POLISH_ITERATIONS if polish is None else int(polish)
    if iterations < 0 or polish < 0:
        raise RbmInputError(f"refine: iterations and polish must be 0 or more, got {iterations} and {polish}")
    if abs(tracks.fps - motion.fps) > 1e-6 * motion.fps:
        raise RbmInputError(f"refine: the tracks are at {tracks.fps:g} fps, the motion at "
                            f"{motion.fps:g}; resample the tracks to the motion's rate first")
    say = progress or (lambda fraction, text: None)
    frames = motion.num_frames
    obs_rot, obs_pos, valid = _observations(tracks, layout, frames)
    before, after = (int(c) for c in context)
    free = np.ones(frames, dtype=bool)
    free[:max(before, 0)] = False
    if after > 0:
        free[frames - after:] = False
    used = [i for i in range(len(layout)) if valid[free, i].any()]
    problem = PlateProblem(body, layout, binding, used=used)
    sig = _sigmas(w, layout)
    active = problem.active
    segments = {JOINT_NAMES.index(layout.sites[i].segment) for i in used}
    pinned = np.array([j in segments for j in active])
    pose, trans = motion.poses.copy(), motion.trans.copy()
    betas = np.zeros(max(len(motion.betas), _NET_BETAS))
    betas[:len(motion.betas)] = motion.betas
    net_quat = axis_angle_to_quat(motion.poses)
    beta_after = set(range(min(w.beta_iterations, iterations))) if w.betas > 0 else set()
    share = share_frames(motion.fps) if share is None else int(share)
    total = iterations + polish if iterations else 0
    moving, polished, reseeded = free, [], 0
    unseen = unseen_mask(valid, layout) & free[:, None]
    for it in range(total if active else 0):
        todo = free if it < iterations else moving
        if it >= iterations:                      # polishing: only the frames still moving
            if not todo.any():
                break
            polished.append(int(todo.sum()))
        scale = w.loss_scale * _anneal(w.loss_anneal, min(it, iterations - 1), iterations)
        shaped = body.shaped_vertices(betas, problem.binding.ring_ids)[0]
        rest = body.rest_joints(betas)[0]
        new_pose, new_trans = pose.copy(), trans.copy()
        take_mean = pose[free].mean(axis=0)
        step = np.zeros(frames)
        for s in range(0, frames, CHUNK_FRAMES):
            e = min(frames, s + CHUNK_FRAMES)
            sel = np.nonzero(todo[s:e])[0] + s
            if len(sel) == 0:
                continue
            if len(sel) == e - s:
                sel = slice(s, e)                 # views, not copies
            st = problem.forward(betas, pose[sel], trans[sel])
            delta = _pose_step(problem, st, shaped, rest, (obs_rot[sel], obs_pos[sel]), valid[sel],
                               pose[sel], net_quat[sel], pinned, sig, scale, w.loss, share, take_mean,
                               None if isinstance(sel, slice) else sel)
            step[sel] = np.linalg.norm(delta[:, 3:].reshape(len(delta), -1, 3), axis=-1).max(axis=1)
            new_pose[sel], new_trans[sel] = _apply_step(pose[sel], trans[sel], delta, active)
            say((it + e / frames) / (total + 1), f"refine: iteration {it + 1}/{total}, "
                f"frame {e}/{frames}")
        if it + 1 >= iterations:                  # the frames the next (polishing) iteration takes
            moving = _most_moving(todo & (step > math.radians(POLISH_DEG)), step,
                                  int(POLISH_FRACTION * free.sum()))
        if it < iterations:
            pose, trans = smooth_motion(new_pose, new_trans, active, motion.fps, w.smooth_hz, free)
        else:
            pose, trans = smooth_correction(pose, trans, new_pose, new_trans, active, motion.fps,
                                            w.smooth_hz, free)
        if unseen.any():                          # gaps: interpolated, and the prior holds them
            pose = fill_unseen(pose, unseen)
            net_quat[unseen] = axis_angle_to_quat(pose[unseen])
        if it == iterations - 1 and polish:
            pose, net_quat, again = _reseed(problem, betas, pose, trans, (obs_rot, obs_pos), valid, sig,
                                            w, net_quat, unseen, free, int(RESEED_MAX_S * motion.fps))
            reseeded = int(again.sum())
            moving = _most_moving(moving | again, np.where(again, np.inf, step),
                                  int(POLISH_FRACTION * free.sum()))
        if it in beta_after:
            betas = _beta_step(problem, betas, pose, trans, (obs_rot, obs_pos), valid & free[:, None],
                               net_quat, pinned, sig,
                               w.loss_scale * _anneal(w.loss_anneal, it + 1, iterations), w.loss, w.betas)
    pose[np.ix_(free, TOES)] *= w.network_toes      # the geodesic share of each toe's rotation
    report = _report(problem, betas, pose, trans, (obs_rot, obs_pos), valid, sig, w)
    say(1.0, "refine: done")
    meta = dict(motion.metadata, refine=report["arrays"], refine_iterations=iterations,
                refine_polished=polished, refine_reseeded=reseeded)
    meta["warnings"] = list(motion.metadata.get("warnings", [])) + report["warnings"]
    return SmplMotion(betas=betas[:len(motion.betas)] if len(motion.betas) >= _NET_BETAS
                      else betas, poses=pose, trans=trans, fps=motion.fps, gender=motion.gender,
                      metadata=meta)


WARN_FRACTION = 0.05


def _take_residuals(problem, betas, pose, trans, obs, valid, sig, w):
    """Each plate's residual (mm, degrees; NaN where not seen), robust weight and robust cost ρ at
    the final scale (0 where not seen), [T,N] each, over the take chunk by chunk."""
    frames, plates = pose.shape[0], len(problem.layout)
    mm = np.full((frames, plates), np.nan)
    deg = np.full((frames, plates), np.nan)
    weight, cost = np.zeros((frames, plates)), np.zeros((frames, plates))
    for s in range(0, frames, CHUNK_FRAMES):
        e = min(frames, s + CHUNK_FRAMES)
        st = problem.forward(betas, pose[s:e], trans[s:e])
        r_pos, r_rot = plate_residuals(st, obs[0][s:e], obs[1][s:e])
        dist, ang = np.linalg.norm(r_pos, axis=-1), np.linalg.norm(r_rot, axis=-1)
        v = valid[s:e]
        mm[s:e] = np.where(v, 1000.0 * dist, np.nan)
        deg[s:e] = np.where(v, np.degrees(ang), np.nan)
        norm = _plate_norms(r_pos, r_rot, sig)
        weight[s:e] = _robust(norm, w.loss_scale, w.loss) * v
        cost[s:e] = _robust_cost(norm, w.loss_scale, w.loss) * v
    return mm, deg, weight, cost


def _reseed(problem, betas, pose, trans, obs, valid, sig, w, net_quat, unseen, free, max_frames):
    """Re-seed the joint-frames that no accepted plate sees (every valid plate that would see the
    joint weighted below :data:`DOWNWEIGHTED`), in stretches of at most ``max_frames``, like a gap
    (``gap_fill.fill_unseen``), each stretch only where that seed fits the plates better (a lower
    robust cost summed over the stretch's frames and their plates); the network prior moves onto
    them. Returns (pose, net_quat, the frames [T] re-seeded). Where the network was far off, the
    fit can settle with the plates that would correct it rejected; from the neighbours' pose the
    polishing accepts them again. A limb that swings fast (arm circles) is no slerp: there the
    seed fits worse and is not taken."""
    _, _, weight, cost = _take_residuals(problem, betas, pose, trans, obs, valid, sig, w)
    accepted = valid & (weight >= DOWNWEIGHTED)
    stretch = short_runs(unseen_mask(accepted, problem.layout) & free[:, None] & ~unseen, max_frames)
    rows = np.nonzero(stretch.any(axis=1))[0]
    if len(rows):
        seed = fill_unseen(pose, stretch | unseen)
        seed_cost = _take_residuals(problem, betas, seed[rows], trans[rows], (obs[0][rows], obs[1][rows]),
                                    valid[rows], sig, w)[3]
        gain = np.zeros(len(pose))
        gain[rows] = cost[rows].sum(axis=1) - seed_cost.sum(axis=1)
        stretch = runs_that_gain(stretch, gain)
        pose = np.where(stretch[..., None], seed, pose)
        net_quat = net_quat.copy()
        net_quat[stretch] = axis_angle_to_quat(pose[stretch])
    return pose, net_quat, stretch.any(axis=1)


def _report(problem, betas, pose, trans, obs, valid, sig, w):
    """Per-plate residuals (mm, degrees) and final weights per frame; warnings for plates the
    robust loss rejected in more than :data:`WARN_FRACTION` of their valid frames."""
    layout = problem.layout
    mm, deg, weight, _ = _take_residuals(problem, betas, pose, trans, obs, valid, sig, w)
    warnings = []
    for i, name in enumerate(layout.names):
        v = valid[:, i]
        if not v.any():
            continue
        rejected = np.mean(weight[v, i] < DOWNWEIGHTED)
        if rejected > WARN_FRACTION:
            warnings.append(
                f"refine: plate {name!r} disagrees with the body in {100 * rejected:.0f}% of its "
                f"frames (median {np.nanmedian(mm[v, i]):.0f} mm, {np.nanmedian(deg[v, i]):.0f}°) and "
                "was down-weighted there; check its labelling (swapped with its mirror?) and its "
                "calibration")
    return dict(arrays=dict(plates=list(layout.names), residual_mm=mm, residual_deg=deg,
                            weight=weight), warnings=warnings)


def refine_solution(motion, tracks, layout, body=None, *, progress=None, weights=None,
                    iterations=None, polish=None) -> SmplMotion:
    """:func:`refine` as the solver runs it: on ``body`` (None = the built-in open body), with
    the tracks' plates that ``layout`` names (the others are ignored)."""
    if body is None:
        from .body import load_body
        body = load_body("open")
    return refine(motion, tracks, body, layout, weights=weights, iterations=iterations,
                  progress=progress, polish=polish)


def plate_residual_arrays(motion) -> dict:
    """The per-plate report of a refined ``motion`` as npz arrays (empty when not refined):
    ``plate_names`` [N], ``plate_residual_mm`` / ``plate_residual_deg`` / ``plate_weight``
    [T,N] (NaN where a plate was not seen) at ``plate_residual_fps``."""
    report = motion.metadata.get("refine")
    if not report:
        return {}
    return {"plate_names": np.array(report["plates"]), "plate_residual_mm": report["residual_mm"],
            "plate_residual_deg": report["residual_deg"], "plate_weight": report["weight"],
            "plate_residual_fps": np.float64(motion.fps)}

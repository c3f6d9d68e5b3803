"""Marker clusters -> 6-DoF rigid-body tracks by a weighted Kabsch fit, vectorised over frames.

A cluster is a set of >= 3 markers on one rigid plate. Its reference geometry ``ref`` [M,3]
(marker positions in the body frame) comes from the layout's plate constellation, or is
estimated from the frames where every marker is visible (generalised Procrustes mean; the body
frame then has its origin at the markers' centroid and its axes along the world axes at the
first fully visible frame). Per frame the pose (R, t) minimises sum_m w_m |R ref_m + t - x_m|^2
with w_m = 1 for a visible marker and 0 otherwise (Kabsch 1976, Umeyama 1991); a frame with
fewer than 3 visible markers is invalid. The residual is the RMS marker misfit in metres.
"""
from __future__ import annotations

import re

import numpy as np

from ..errors import RbmInputError, RbmLayoutError
from ..rotations import matrix_to_quat
from ..tracks import MarkerTracks, RigidBodyTracks

_GPA_FRAMES = 400
_SKIP = re.compile(r"^(unlabeled|unlabelled|\*)", re.IGNORECASE)


def kabsch(ref, x, w):
    """Weighted rigid fit of ``ref`` [M,3] onto ``x`` [T,M,3] with weights ``w`` [T,M].

    Returns (R [T,3,3], t [T,3], residual [T] RMS misfit, ok [T] = at least 3 weighted markers).
    Frames that are not ``ok`` get R = I, t = 0, residual 0.
    """
    ref = np.asarray(ref, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    w = np.where(np.asarray(w, dtype=np.float64) > 0, np.asarray(w, dtype=np.float64), 0.0)
    x = np.where(w[..., None] > 0, x, 0.0)
    wsum = w.sum(-1)
    ok = (w > 0).sum(-1) >= 3
    ws = np.where(ok, wsum, 1.0)
    ca = (w @ ref) / ws[:, None]                                   # [T,3]
    cb = np.einsum("tm,tmk->tk", w, x) / ws[:, None]
    a = ref[None] - ca[:, None]                                    # [T,M,3]
    b = x - cb[:, None]
    h = np.einsum("tm,tmi,tmj->tij", w, a, b)                      # sum w a b^T
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.transpose(0, 2, 1) @ u.transpose(0, 2, 1)))
    d = np.where(d == 0, 1.0, d)
    vt[:, 2, :] *= d[:, None]
    r = vt.transpose(0, 2, 1) @ u.transpose(0, 2, 1)
    t = cb - np.einsum("tij,tj->ti", r, ca)
    fit = np.einsum("tij,mj->tmi", r, ref) + t[:, None]
    res = np.sqrt(np.einsum("tm,tm->t", w, ((fit - x) ** 2).sum(-1)) / ws)
    r = np.where(ok[:, None, None], r, np.eye(3))
    t = np.where(ok[:, None], t, 0.0)
    return r, t, np.where(ok, res, 0.0), ok


def estimate_reference(x, valid):
    """Reference geometry [M,3] of a cluster from its fully visible frames (Procrustes mean),
    centred on the centroid, axes of the first fully visible frame; None when no frame has every
    marker visible."""
    full = np.flatnonzero(valid.all(-1))
    if full.size == 0:
        return None
    pick = full[np.linspace(0, full.size - 1, min(full.size, _GPA_FRAMES)).astype(int)]
    shapes = x[pick] - x[pick].mean(1, keepdims=True)
    mean = shapes[0]
    ones = np.ones(shapes.shape[:2])
    for _ in range(3):
        r, t, _, _ = kabsch(mean, shapes, ones)                    # mean -> each frame
        aligned = np.einsum("tji,tmj->tmi", r, shapes - t[:, None])  # each frame -> mean
        mean = aligned.mean(0)
        mean -= mean.mean(0)
    r, t, _, _ = kabsch(mean, shapes[:1], ones[:1])                # pin to the first frame's axes
    return mean @ r[0].T


def prefix_of(label: str) -> str:
    """Cluster key of a marker label: what precedes the last ':' separator, else the label
    without its trailing digits ("ArmL:Marker1" -> "ArmL", "ScapulaL1" -> "ScapulaL")."""
    lab = label.strip()
    if ":" in lab:
        return lab.rsplit(":", 1)[0].strip()
    return re.sub(r"[\s_\-.]*\d+$", "", lab)


def group_by_prefix(labels) -> dict:
    """Clusters of >= 3 markers sharing a prefix (see :func:`prefix_of`), in first-seen order.

    Unlabeled markers ("Unlabeled 1036", "*12") and labels without a prefix are not grouped.
    """
    groups = {}
    for lab in labels:
        key = prefix_of(lab)
        if key and key != lab.strip() and not _SKIP.match(lab.strip()) and not _SKIP.match(key):
            groups.setdefault(key, []).append(lab)
    return {k: v for k, v in groups.items() if len(v) >= 3}


def _match(labels: list, wanted, where: str, body: str) -> list:
    """Column of each wanted label: exact match first, else a unique match of the part after ':'."""
    short = {}
    for i, lab in enumerate(labels):
        short.setdefault(lab.rsplit(":", 1)[-1].strip(), []).append(i)
    cols = []
    for name in wanted:
        if name in labels:
            cols.append(labels.index(name))
        elif len(short.get(name, [])) == 1:
            cols.append(short[name][0])
        else:
            raise RbmInputError(
                f"{where}: cluster {body!r} names marker {name!r}, which the file does not have "
                f"(its labels: {labels[:12]}{' ...' if len(labels) > 12 else ''}); fix the cluster map")
    return cols


def layout_clusters(layout, labels: list, where: str) -> dict:
    """{RBM name: (labels, reference [M,3])} for the layout's sites whose plate markers are in the
    file (labels matched as in :func:`_match`)."""
    if isinstance(layout, str):
        from ..layout import preset
        layout = preset(layout)
    out = {}
    for site in layout.sites:
        present = [m for m in site.marker_labels
                   if m in labels or any(lab.rsplit(":", 1)[-1].strip() == m for lab in labels)]
        if present:
            keep = [site.marker_labels.index(m) for m in present]
            out[site.name] = (present, np.asarray(site.markers, dtype=np.float64)[keep])
    if not out:
        raise RbmLayoutError(f"{where}: none of the layout's plate markers (e.g. "
                             f"{layout.sites[0].marker_labels[:3]}) are labelled in the file; "
                             f"label the markers as the layout does or pass clusters= a dict")
    return out


def solve_clusters(markers: MarkerTracks, clusters="prefix", layout=None) -> RigidBodyTracks:
    """6-DoF tracks of marker clusters. ``clusters``: "prefix" (group labels by prefix),
    "layout" (the plates of ``layout``, an RbmLayout or a preset name, with their geometry), or
    a dict {RBM name: [marker labels]} (geometry estimated from the data; if ``layout`` is also
    given and has a site of that name, its plate geometry is used)."""
    where = markers.metadata.get("source", "markers")
    if isinstance(clusters, str) and clusters == "layout":
        if layout is None:
            raise RbmInputError(f"{where}: clusters='layout' needs layout= (an RbmLayout or a preset name)")
        spec = layout_clusters(layout, markers.labels, where)
    elif isinstance(clusters, str) and clusters == "prefix":
        spec = {k: (v, None) for k, v in group_by_prefix(markers.labels).items()}
        if not spec:
            raise RbmInputError(
                f"{where}: no rigid bodies and no marker clusters (>= 3 markers sharing a label "
                f"prefix such as 'ArmL:Marker1' or 'ScapulaL1') among {len(markers.labels)} markers "
                f"{markers.labels[:8]}{' ...' if len(markers.labels) > 8 else ''}; pass "
                f"clusters={{'name': [labels]}} to group them")
    elif isinstance(clusters, dict):
        spec = {str(k): (list(v), None) for k, v in clusters.items()}
    else:
        raise RbmInputError(f"{where}: clusters must be 'prefix', 'layout' or a dict name -> "
                            f"labels, got {clusters!r}")
    names, pos, quat, valid, res, used, warn = [], [], [], [], [], {}, []
    for name, (labs, ref) in spec.items():
        if len(labs) < 3:
            raise RbmInputError(f"{where}: cluster {name!r} has {len(labs)} markers; a rigid fit "
                                f"needs at least 3")
        cols = _match(markers.labels, labs, where, name)
        x, v = markers.positions[:, cols], markers.valid[:, cols]
        if ref is None:
            ref = estimate_reference(x, v)
            if ref is None:
                warn.append(f"cluster {name!r}: its {len(cols)} markers are never all visible "
                            f"together, so its geometry cannot be estimated; left out")
                continue
        r, t, e, ok = kabsch(ref, x, v)
        names.append(name)
        pos.append(t)
        quat.append(matrix_to_quat(r))
        valid.append(ok)
        res.append(e)
        used[name] = {"labels": [markers.labels[c] for c in cols], "reference": ref.tolist()}
    if not names:
        raise RbmInputError(f"{where}: no marker cluster could be solved ({'; '.join(warn)})")
    meta = dict(markers.metadata, content="marker clusters (weighted Kabsch)", clusters=used,
                warnings=list(markers.metadata.get("warnings", [])) + warn)
    return RigidBodyTracks(names, markers.fps, np.stack(pos, 1), np.stack(quat, 1),
                           np.stack(valid, 1), np.stack(res, 1), meta)

"""Draw ``docs/rbm_sites.png``: the open body (β = 0, T-pose) with the 14 RBM frames F_o.

Front and left views, orthographic, flat-shaded triangles in depth order; each RBM frame as
small axes x (red, the surface normal), y (green), z (blue), as synthesised by paper Eq. 1-3.

    .venv/bin/python tools/draw_sites.py [--out docs/rbm_sites.png]
"""
from __future__ import annotations

import argparse
import os
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import PolyCollection  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
from rbm_addon.body import load_body  # noqa: E402
from rbm_addon.layout import preset  # noqa: E402
from rbm_addon.rotations import quat_to_matrix  # noqa: E402
from rbm_addon.synthesis import synthesize  # noqa: E402

AXIS_LENGTH = 0.07
COLOURS = ("#d62728", "#2ca02c", "#1f77b4")
# view name -> (screen-right axis, screen-up axis, towards-viewer axis), as world unit vectors
VIEWS = {"front (from +Z)": ((1, 0, 0), (0, 1, 0), (0, 0, 1)),
         "left side (from +X)": ((0, 0, -1), (0, 1, 0), (1, 0, 0))}


def draw_view(ax, verts, faces, tracks, rot, basis, title):
    right, up, toward = (np.asarray(b, float) for b in basis)
    tri = verts[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    facing = normal @ toward
    keep = facing > 0
    order = np.argsort((tri[keep].mean(axis=1) @ toward))
    tri2d = np.stack([tri[keep] @ right, tri[keep] @ up], axis=-1)[order]
    shade = 0.35 + 0.6 * facing[keep][order]
    ax.add_collection(PolyCollection(tri2d, facecolors=np.stack([shade] * 3, 1) * [0.93, 0.9, 0.87],
                                     edgecolors="none"))
    for i, name in enumerate(tracks.names):
        p = tracks.positions[0, i]
        for k in range(3):
            e = p + AXIS_LENGTH * rot[i, :, k]
            ax.plot([p @ right, e @ right], [p @ up, e @ up], color=COLOURS[k], lw=1.6,
                    solid_capstyle="round", zorder=3)
        ax.plot(p @ right, p @ up, "ko", ms=2.5, zorder=4)
        if name.startswith("r_") and toward[0] > 0:  # the right side is behind in the left view
            continue
        ax.annotate(name, (p @ right, p @ up), xytext=(4, -9), textcoords="offset points",
                    fontsize=6, zorder=5)
    ax.set_title(title, fontsize=9)
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.axis("off")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=os.path.join(ROOT, "docs", "rbm_sites.png"))
    args = ap.parse_args()
    body, layout = load_body("open"), preset("rbm-all")
    betas, pose, trans = np.zeros(10), np.zeros((1, 24, 3)), np.zeros((1, 3))
    tracks = synthesize(body, layout, betas, pose, trans)
    rot = quat_to_matrix(tracks.quaternions[0])
    verts = body.forward(betas, pose, trans).vertices[0]
    fig, axes = plt.subplots(1, 2, figsize=(11, 6.2), gridspec_kw={"width_ratios": [3.2, 1]})
    for ax, (title, basis) in zip(axes, VIEWS.items()):
        draw_view(ax, verts, body.faces, tracks, rot, basis, title)
    fig.suptitle("RBM-All sites on the open body (β = 0, T-pose); frame axes x = normal (red), "
                 "y (green), z (blue), 7 cm", fontsize=10)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    fig.savefig(args.out, dpi=150)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

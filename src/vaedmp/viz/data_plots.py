"""Figures of a data set for ``vaedmp data show``: joint trajectories and a strip of poses.

matplotlib (Agg backend) is imported inside the functions.

Shapes: N demonstrations, T steps, D dimensions, J points.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vaedmp.data.demos import Demonstrations, most_moving_joints
from vaedmp.viz.style import label_colors


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def main_dims(demos: Demonstrations, max_dims: int) -> list[int]:
    """Indices of the ``max_dims`` dimensions that move most, in index order.

    The rule is :func:`vaedmp.data.demos.most_moving_joints` (largest variance).
    """
    return sorted(most_moving_joints(demos.values, max_dims))


def plot_trajectories(
    demos: Demonstrations, path: str | Path, max_dims: int = 16, dpi: int = 110
) -> Path:
    """A grid of subplots, one a dimension (the ``max_dims`` that move most), lines by label.

    Args:
        demos: the data set, values (N, T, D) in original units.
        path: the PNG to write (folders are created).
        max_dims: at most this many subplots.
        dpi: the PNG's resolution.

    Returns:
        The written path.
    """
    plt = _pyplot()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    dims = main_dims(demos, max_dims)
    ncols = min(4, len(dims))
    nrows = int(np.ceil(len(dims) / ncols))
    fig, axes = plt.subplots(
        nrows, ncols, figsize=(3.6 * ncols, 2.5 * nrows + 0.8), squeeze=False, sharex=True
    )
    colours = label_colors(demos.labels)
    t = demos.times  # (T,)
    for ax, j in zip(axes.flat, dims):
        for i in range(demos.n_demos):
            ax.plot(t, demos.values[i, :, j], color=colours[demos.labels[i]], lw=1.2, alpha=0.85)
        lo, hi = demos.values[:, :, j].min(), demos.values[:, :, j].max()
        if hi - lo < 1e-3:  # a joint that does not move: show it flat, not its solver noise
            ax.set_ylim((lo + hi) / 2 - 0.05, (lo + hi) / 2 + 0.05)
        ax.set_title(demos.joint_names[j], fontsize=9)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    for ax in axes.flat[len(dims) :]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]", fontsize=8)
    for ax in axes[:, 0]:
        ax.set_ylabel("value [rad]", fontsize=8)
    handles = [plt.Line2D([], [], color=c, lw=2) for c in colours.values()]
    fig.legend(handles, list(colours), loc="upper right", fontsize=8, ncol=min(6, len(colours)))
    shown = (
        "" if len(dims) == demos.n_dims else f" ({len(dims)} of {demos.n_dims} dims: most moving)"
    )
    fig.suptitle(
        f"{demos.name}: N={demos.n_demos}, T={demos.n_steps}, D={demos.n_dims}{shown}",
        x=0.01,
        ha="left",
        fontsize=10,
    )
    fig.tight_layout(rect=(0, 0, 1, 0.94))
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def _up_axes(pose: dict) -> tuple[int, int, int]:
    """Data axes to plot as (horizontal 1, horizontal 2, vertical): right-handed, up vertical."""
    up = pose.get("up", "z" if pose.get("kind") == "kr5" else "y")
    return {"z": (0, 1, 2), "y": (2, 0, 1), "x": (1, 2, 0)}[up]


def plot_poses(
    demos: Demonstrations,
    path: str | Path,
    demo: int = 0,
    n_frames: int = 6,
    dpi: int = 110,
    elev: float = 22.0,
    azim: float | None = None,
) -> Path:
    """A strip of 3D poses (skeleton or robot arm) of one demonstration at ``n_frames`` steps.

    Args:
        demos: the data set; needs a pose spec (``demos.pose``).
        path: the PNG to write.
        demo: which demonstration.
        n_frames: how many evenly spaced time steps to draw.
        dpi: the PNG's resolution.
        elev: the 3D view's elevation in degrees.
        azim: the 3D view's azimuth in degrees (None: a view chosen for the kind).

    Returns:
        The written path.
    """
    from vaedmp.data.pose import bones, joint_positions

    plt = _pyplot()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    pts = joint_positions(demos.pose, demos.values[demo])  # (T, J, 3)
    links = bones(demos.pose)
    ax_idx = list(_up_axes(demos.pose))
    pts = pts[..., ax_idx]  # (T, J, 3) in plot axes, up last
    trail = None
    if demos.pose.get("kind") == "kr5":
        trail = pts[:, -1]  # (T, 3) the tool's path
    view_azim = azim if azim is not None else (-120.0 if trail is not None else -60.0)
    steps = np.unique(np.linspace(0, demos.n_steps - 1, n_frames).round().astype(int))
    lo, hi = pts.reshape(-1, 3).min(0), pts.reshape(-1, 3).max(0)
    centre, half = (lo + hi) / 2, max(float((hi - lo).max()) / 2, 1e-6) * 1.05
    fig = plt.figure(figsize=(2.9 * len(steps), 3.4))
    colour = label_colors(demos.labels)[demos.labels[demo]]
    for k, s in enumerate(steps):
        ax = fig.add_subplot(1, len(steps), k + 1, projection="3d")
        p = pts[s]  # (J, 3)
        for a, b in links:
            ax.plot(*zip(p[a], p[b]), color=colour, lw=2.2)
        ax.scatter(p[:, 0], p[:, 1], p[:, 2], s=8, color="k", depthshade=False)
        if trail is not None:
            ax.plot(trail[:, 0], trail[:, 1], trail[:, 2], color="0.6", lw=1, ls="--")
            ax.scatter(*trail[s], s=20, color="tab:red", depthshade=False)
        for setter, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre):
            setter(c - half, c + half)
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(elev=elev, azim=view_azim)
        ax.tick_params(labelsize=6, pad=0)
        ax.set_title(f"t = {s * demos.dt:.2f} s (step {s})", fontsize=9)
    fig.suptitle(
        f"{demos.name}: demonstration {demo} ({demos.labels[demo]}, {demos.sources[demo]})",
        fontsize=10,
    )
    fig.subplots_adjust(left=0.0, right=1.0, bottom=0.02, top=0.86, wspace=0.0)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path

"""Matplotlib figures of the paper's experiments (Agg backend; import this module lazily).

Every function takes plain numpy arrays in original units (radians, metres, seconds), draws one
figure, writes it to ``path`` (PNG) and returns the path. Nothing here trains or evaluates.

Shapes: N demonstrations, T steps, D joints, Z latent dims, J skeleton points, G grid size.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np

from vaedmp.viz.style import label_colors

DPI = 110
matplotlib.rcParams.update({"axes.titlesize": 9, "figure.titlesize": 10})


def _save(fig, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def _plot_by_class(ax, z: np.ndarray, labels: Sequence[str], fmt: str, dims=(0, 1), **style):
    """Each trajectory ``z[n, :, dims]`` in its class colour, each class named once in the legend.

    Returns:
        The class colours (label -> RGB).
    """
    colours = label_colors(labels)
    seen = set()
    for n in range(z.shape[0]):
        c = labels[n]
        coords = [z[n, :, d] for d in dims]
        ax.plot(*coords, fmt, color=colours[c], label=None if c in seen else c, **style)
        seen.add(c)
    return colours


def error_bars(
    path: str | Path,
    movements: Sequence[str],
    methods: Sequence[str],
    mean: np.ndarray,
    sd: np.ndarray,
    *,
    reference: Mapping[str, np.ndarray] | None = None,
    title: str = "",
    ylabel: str = "MSE (rad$^2$)",
) -> Path:
    """Grouped bars (Fig. 4): one group per movement, one bar per method, error bars = SD.

    Args:
        path: the PNG to write.
        movements: the movement types, one group each.
        methods: the methods, one bar in each group.
        mean: (len(methods), len(movements)) bar heights.
        sd: (len(methods), len(movements)) standard deviations (the error bars).
        reference: {name: (len(movements),)} drawn as horizontal ticks over each group (e.g. PCA).
        title: the figure title.
        ylabel: the y axis label (log scale).

    Returns:
        The written path.
    """
    mean, sd = np.asarray(mean, float), np.asarray(sd, float)
    n_m, n_c = len(methods), len(movements)
    fig, ax = plt.subplots(figsize=(max(7.0, 1.6 * n_c + 4), 4.5))
    width = 0.8 / max(n_m, 1)
    xs = np.arange(n_c)
    cmap = plt.get_cmap("viridis")
    for i, m in enumerate(methods):
        pos = xs - 0.4 + width * (i + 0.5)
        ax.bar(
            pos,
            mean[i],
            width,
            yerr=sd[i],
            capsize=2,
            label=m,
            color=cmap(i / max(n_m - 1, 1)),
            edgecolor="black",
            linewidth=0.4,
        )
    styles = ["--", ":", "-.", (0, (6, 2, 1, 2, 1, 2))]
    refs = list((reference or {}).items())
    reds = plt.get_cmap("autumn")
    for k, (name, vals) in enumerate(refs):
        vals = np.asarray(vals, float)
        for c in range(n_c):
            ax.hlines(
                vals[c],
                xs[c] - 0.45,
                xs[c] + 0.45,
                colors=[reds(0.75 * k / max(len(refs) - 1, 1))],
                linestyles=[styles[k % len(styles)]],
                linewidth=1.2,
                label=name if c == 0 else None,
            )
    ax.set_xticks(xs, list(movements), rotation=20)
    ax.set_ylabel(ylabel)
    ax.set_yscale("log")
    ax.set_title(title, fontsize=10)
    ax.grid(axis="y", which="major", alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    return _save(fig, path)


def latent_trajectories(
    path: str | Path,
    panels: Mapping[str, np.ndarray],
    labels: Sequence[str],
    *,
    title: str = "",
) -> Path:
    """2D latent trajectories coloured by movement, one panel per model (Fig. 5, 6).

    Args:
        path: the PNG to write.
        panels: {model name: (N, T, Z >= 2) latent trajectories} (the first two dims are drawn).
        labels: N movement types.
        title: the figure title.

    Returns:
        The written path.
    """
    fig, axes = plt.subplots(1, len(panels), figsize=(4.6 * len(panels), 4.2), squeeze=False)
    for ax, (name, z) in zip(axes[0], panels.items()):
        z = np.asarray(z)
        colours = _plot_by_class(ax, z, labels, "-", lw=1.0, alpha=0.8)
        for n in range(z.shape[0]):
            c = colours[labels[n]]
            ax.plot(z[n, :, 0], z[n, :, 1], ".", color=c, ms=3)
            ax.plot(z[n, 0, 0], z[n, 0, 1], "o", color=c, mfc="white", ms=5)
        ax.set(xlabel="$z_1$", ylabel="$z_2$", title=name)
        ax.legend(fontsize=7)
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def latent_3d(path: str | Path, z: np.ndarray, labels: Sequence[str], *, title: str = "") -> Path:
    """3D latent trajectories coloured by movement (Fig. 7).

    Args:
        path: the PNG to write.
        z: (N, T, Z >= 3) latent trajectories (the first three dims are drawn).
        labels: N movement types.
        title: the axes title.

    Returns:
        The written path.
    """
    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    _plot_by_class(ax, z, labels, "-", dims=(0, 1, 2), lw=1.0)
    ax.set(xlabel="$z_1$", ylabel="$z_2$", zlabel="$z_3$", title=title)
    ax.legend(fontsize=7)
    return _save(fig, path)


def heat_map(
    path: str | Path,
    extent: tuple[float, float, float, float],
    values: np.ndarray,
    *,
    z_demos: np.ndarray | None = None,
    labels: Sequence[str] | None = None,
    title: str = "",
    cbar_label: str = "",
) -> Path:
    """A scalar field over a 2D latent grid with demonstrations on top (Fig. 8).

    Args:
        path: the PNG to write.
        extent: (z1_min, z1_max, z2_min, z2_max).
        values: (G2, G1) field, rows along z2.
        z_demos: (N, T, 2) latent demonstrations to draw on top (with ``labels``).
        labels: N movement types of ``z_demos`` (their colours).
        title: the axes title.
        cbar_label: the colour bar's label.

    Returns:
        The written path.
    """
    fig, ax = plt.subplots(figsize=(5.6, 4.6))
    im = ax.imshow(values, origin="lower", extent=extent, cmap="gray", aspect="auto")
    fig.colorbar(im, ax=ax, label=cbar_label)
    if z_demos is not None and labels is not None:
        _plot_by_class(ax, z_demos, labels, ".", ms=3)
        ax.legend(fontsize=7, loc="upper right")
    ax.set(xlim=extent[:2], ylim=extent[2:], xlabel="$z_1$", ylabel="$z_2$", title=title)
    return _save(fig, path)


def postures(
    path: str | Path,
    grid: np.ndarray,
    points: np.ndarray,
    bone_pairs: Sequence[tuple[int, int]],
    density: np.ndarray,
    *,
    view: tuple[int, int] = (0, 1),
    title: str = "",
) -> Path:
    """Decoded skeletons on a latent grid, shaded by prior density (Fig. 9).

    Args:
        path: the PNG to write.
        grid: (G, G, 2) latent coordinates of the grid points.
        points: (G, G, J, 3) joint positions (metres) of the decoded pose at each grid point.
        bone_pairs: (parent, child) index pairs into J.
        density: (G, G) prior density N(z; 0, I) at each grid point.
        view: the two position axes drawn (default x forward, y up: a side view).
        title: the axes title.

    Returns:
        The written path.
    """
    g1, g2 = grid.shape[:2]
    fig, ax = plt.subplots(figsize=(1.1 * g1 + 1.5, 1.1 * g2 + 0.8))
    a, b = view
    span = np.ptp(points[..., [a, b]].reshape(-1, 2), axis=0).max() or 1.0
    step = np.min(np.abs(np.diff(grid[:, 0, 0]))) if g1 > 1 else 1.0
    s = 0.8 * step / span
    dmax = float(density.max()) or 1.0
    for i in range(g1):
        for j in range(g2):
            p = points[i, j]
            c = p[:, [a, b]].mean(0)
            q = (p[:, [a, b]] - c) * s + grid[i, j]
            shade = 0.25 + 0.75 * float(density[i, j]) / dmax
            for u, v in bone_pairs:
                ax.plot(
                    [q[u, 0], q[v, 0]],
                    [q[u, 1], q[v, 1]],
                    "-",
                    lw=1.2,
                    color=(0.1, 0.2, 0.6, shade),
                )
            ax.text(
                grid[i, j, 0],
                grid[i, j, 1] - 0.45 * step,
                f"{density[i, j]:.3f}",
                ha="center",
                fontsize=8,
                color="0.35",
            )
    ax.set(xlabel="$z_1$", ylabel="$z_2$", aspect="equal")
    ax.set_title(title, fontsize=11)
    return _save(fig, path)


def switching(
    path: str | Path,
    times: np.ndarray,
    start: int,
    end: int,
    latent: Mapping[str, np.ndarray],
    joint: Mapping[str, np.ndarray],
    *,
    joint_name: str = "",
    title: str = "",
    plane: tuple[str, str, str] = ("$z_1$", "$z_2$", "latent space"),
) -> Path:
    """Movement switching in latent space and in one joint over time (Fig. 10).

    Args:
        path: the PNG to write.
        times: (T,) seconds.
        start: the first step of the switch window (marked).
        end: the last step of the switch window.
        latent: {name: (T, Z >= 2)} latent trajectories (demo A, demo B, switched, goal only).
        joint: {name: (T,)} one joint's angle (radians) for the same curves.
        plane: x label, y label and title of the left panel (a joint-space DMP has no latent
            space: pass two joints' angles in ``latent`` and name them here).
        joint_name: the joint of ``joint`` (the right panel's y label).
        title: the figure title.

    Returns:
        The written path.
    """
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    styles = {
        0: ("tab:blue", "--"),
        1: ("tab:orange", "--"),
        2: ("black", "-"),
        3: ("tab:red", ":"),
    }
    for k, (name, z) in enumerate(latent.items()):
        col, ls = styles.get(k, (None, "-"))
        axes[0].plot(z[:, 0], z[:, 1], ls, color=col, label=name, lw=1.3)
        if k >= 2:
            axes[0].plot(z[start : end + 1, 0], z[start : end + 1, 1], "o", color=col, ms=3)
    axes[0].set(xlabel=plane[0], ylabel=plane[1], title=plane[2])
    axes[0].legend(fontsize=7)
    for k, (name, q) in enumerate(joint.items()):
        col, ls = styles.get(k, (None, "-"))
        axes[1].plot(times, q, ls, color=col, label=name, lw=1.3)
    axes[1].axvspan(times[start], times[end], color="gray", alpha=0.15, label="switch window")
    axes[1].set(xlabel="time (s)", ylabel=f"{joint_name} (rad)", title="joint space")
    axes[1].legend(fontsize=7)
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def end_effector_paths(
    path: str | Path,
    demos: np.ndarray,
    paths: Mapping[str, np.ndarray],
    *,
    optimal: Mapping[str, np.ndarray] | None = None,
    title: str = "",
) -> Path:
    """End-effector paths in the x-y plane (Fig. 11, 12).

    Args:
        path: the PNG to write.
        demos: (N, T, 3) demonstrated paths (grey).
        paths: {name: (T, 3)} generated paths.
        optimal: {name: (T, 3)} straight-line optimal paths (dashed).
        title: the axes title.

    Returns:
        The written path.
    """
    fig, ax = plt.subplots(figsize=(5.6, 5.2))
    for n in range(demos.shape[0]):
        ax.plot(
            demos[n, :, 0],
            demos[n, :, 1],
            "-",
            color="0.7",
            lw=1,
            label="demonstrations" if n == 0 else None,
        )
    for n in range(demos.shape[0]):
        ax.annotate(
            f"p{n + 1}",
            demos[n, -1, :2],
            fontsize=8,
            color="0.4",
            xytext=(3, 3),
            textcoords="offset points",
        )
    ostyles = ["--", ":", "-."]
    for k, (name, p) in enumerate((optimal or {}).items()):
        ax.plot(p[:, 0], p[:, 1], color="black", ls=ostyles[k % 3], lw=1.3, label=name)
        ax.plot(p[-1, 0], p[-1, 1], "o", color="black", ms=4)
    for name, p in paths.items():
        ax.plot(p[:, 0], p[:, 1], "-", lw=1.6, label=name)
        ax.plot(p[-1, 0], p[-1, 1], "x", color="black")
    ax.set(xlabel="x (m)", ylabel="y (m)", aspect="equal", title=title)
    ax.legend(fontsize=7)
    return _save(fig, path)


def joint_trajectories(
    path: str | Path,
    times: np.ndarray,
    curves: Mapping[str, np.ndarray],
    joint_names: Sequence[str],
    *,
    limits: np.ndarray | None = None,
    title: str = "",
) -> Path:
    """One panel per joint with every curve and the joint limits (Fig. 12).

    Args:
        path: the PNG to write.
        times: (T,) seconds.
        curves: {name: (T, D)} joint trajectories in radians.
        joint_names: the D joint names (panel titles).
        limits: (D, 2) lower/upper bounds, drawn as red lines.
        title: the figure title.

    Returns:
        The written path.
    """
    d = len(joint_names)
    cols = 3 if d > 4 else d
    rows = int(np.ceil(d / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.0 * cols, 2.8 * rows), squeeze=False)
    for j in range(d):
        ax = axes[j // cols][j % cols]
        for name, q in curves.items():
            ax.plot(times, q[:, j], lw=1.3, label=name, ls="--" if "optimal" in name else "-")
        if limits is not None:
            ax.axhline(limits[j, 0], color="red", lw=0.8)
            ax.axhline(limits[j, 1], color="red", lw=0.8)
            lo = min(limits[j, 0], min(q[:, j].min() for q in curves.values()))
            hi = max(limits[j, 1], max(q[:, j].max() for q in curves.values()))
            pad = 0.05 * (hi - lo)
            ax.set_ylim(lo - pad, hi + pad)
        ax.set_title(joint_names[j], fontsize=9)
        ax.set_xlabel("time (s)", fontsize=8)
        ax.set_ylabel("rad", fontsize=8)
    for k in range(d, rows * cols):
        axes[k // cols][k % cols].axis("off")
    axes[0][0].legend(fontsize=7)
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def reconstruction_figure(
    path: str | Path,
    model,
    demos,
    indices: Sequence[int],
    n_joints: int = 4,
) -> Path:
    """Ground truth, reconstruction and generation of a few demonstrations, in radians.

    Rows are the demonstrations ``indices`` (one per class in ``train()``), columns the most
    moving joints; generation is drawn where the model has dynamics.

    Args:
        path: the PNG to write.
        model: a trained :class:`~vaedmp.models.base.MovementModel`.
        demos: the :class:`~vaedmp.data.demos.Demonstrations` the indices point into.
        indices: which demonstrations to draw.
        n_joints: how many joints (columns), at most D.

    Returns:
        ``path``.
    """
    from vaedmp.data.demos import most_moving_joints
    from vaedmp.models.base import predict

    sub = demos.subset(list(indices))
    pred = predict(model, sub)
    joints = most_moving_joints(sub.values, n_joints)
    rows, cols = len(indices), len(joints)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.2 * rows), squeeze=False)
    t = sub.times
    for r in range(rows):
        for c, j in enumerate(joints):
            ax = axes[r][c]
            ax.plot(t, sub.values[r, :, j], "k-", lw=1.5, label="ground truth")
            ax.plot(t, pred.recon[r, :, j], "C0--", lw=1.2, label="reconstruction")
            if pred.gen is not None:
                ax.plot(t, pred.gen[r, :, j], "C1:", lw=1.2, label="generation")
            ax.set_title(f"{sub.labels[r]}: {sub.joint_names[j]}", fontsize=8)
            ax.tick_params(labelsize=7)
    axes[0][0].legend(fontsize=6)
    fig.supxlabel("time (s)", fontsize=8)
    fig.supylabel("rad", fontsize=8)
    return _save(fig, path)

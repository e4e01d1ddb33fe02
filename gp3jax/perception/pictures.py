"""Pictures for people: depth views, instance ids and the merged cloud, as PNG files (matplotlib, no display)."""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Polygon, Rectangle  # noqa: E402

from gp3jax.types import Cloud, Observation, SceneSpec  # noqa: E402
from gp3jax.world.geometry import footprint, viewpoint_xy  # noqa: E402


def _object_colours(n: int) -> np.ndarray:
    cmap = plt.get_cmap("tab20")
    return np.array([cmap(i % 20) for i in range(n)])


def save_views(obs: Observation, out_dir: str) -> list[str]:
    """Write depth.png and ids.png: one panel per viewpoint. Returns the paths."""
    k = obs.depth.shape[0]
    paths = []
    for name, images, kw in (
        ("depth.png", obs.depth, {"cmap": "viridis"}),
        ("ids.png", np.where(obs.ids < 0, np.nan, obs.ids.astype(float)), {"cmap": "tab20", "vmin": 0, "vmax": 19}),
    ):
        fig, axes = plt.subplots(1, k, figsize=(2.2 * k, 2.4), squeeze=False)
        for ax, img, a in zip(axes[0], images, obs.angles):
            ax.imshow(img, **kw)
            ax.set_title(f"{a:+.0f}°", fontsize=9)
            ax.axis("off")
        fig.suptitle("depth (m)" if name == "depth.png" else "instance ids", fontsize=10)
        fig.tight_layout()
        path = os.path.join(out_dir, name)
        fig.savefig(path, dpi=100)
        plt.close(fig)
        paths.append(path)
    return paths


def save_cloud(cloud: Cloud, scene: SceneSpec, out_dir: str, name: str = "cloud.png") -> str:
    """Top-down (x-z of the front view) and front (x-y) scatter of a merged cloud, coloured by object; the target
    is drawn larger and outlined. Returns the path."""
    xyz = np.asarray(cloud.xyz)[np.asarray(cloud.valid)]
    obj = np.asarray(cloud.obj)[np.asarray(cloud.valid)]
    colours = _object_colours(scene.num_objects)
    c = np.where(obj[:, None] >= 0, colours[np.clip(obj, 0, None)], np.array([[0.75, 0.75, 0.75, 0.4]]))
    big = obj == scene.target
    fig, (top, front) = plt.subplots(1, 2, figsize=(11, 4.5))
    for ax, (a, b), title in ((top, (0, 2), "top-down (x right, depth up)"), (front, (0, 1), "front view")):
        ax.scatter(xyz[~big, a], xyz[~big, b], s=2, c=c[~big])
        ax.scatter(xyz[big, a], xyz[big, b], s=10, c=c[big], edgecolors="k", linewidths=0.3, label="target")
        ax.set_title(title, fontsize=10)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
    top.set_ylabel("z, along the front camera's axis (m)")
    front.set_ylabel("y, down (m)")
    front.invert_yaxis()
    top.legend(loc="upper right", fontsize=8)
    fig.suptitle(f"merged cloud: scenario {scene.scenario}, seed {scene.seed}, {int(len(xyz))} points", fontsize=10)
    fig.tight_layout()
    path = os.path.join(out_dir, name)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def save_move(path: str, truth: SceneSpec, present: np.ndarray, obj: int, view: int, angles: "list[float]",
              obs: Observation, cloud: Cloud | None = None, title: str = "") -> str:
    """One move of an episode in one picture: the depth view from every viewpoint (the chosen one framed), the
    shelf from above with every object still on it, the moved object and the straight approach line from the
    chosen viewpoint to its centre, and the merged cloud the planner saw when there was one (target red, moved
    object orange, the others blue). Returns the path.

    truth: the scene as it stood (metres, world frame); present: [N] bool objects on the shelf; angles: degrees."""
    k = len(angles)
    fig = plt.figure(figsize=(max(2.0 * k, 10), 7.5))
    grid = fig.add_gridspec(2, k, height_ratios=[1, 2.2])
    for i in range(k):
        ax = fig.add_subplot(grid[0, i])
        ax.imshow(obs.depth[i], cmap="viridis")
        ax.set_title(f"{angles[i]:+.0f}°", fontsize=9, color="r" if i == view else "k")
        ax.set_xticks([])
        ax.set_yticks([])
        if i == view:
            for spine in ax.spines.values():
                spine.set_edgecolor("r")
                spine.set_linewidth(2.5)
    half = k // 2 if cloud is not None else k
    top = fig.add_subplot(grid[1, :half])
    shelf = truth.shelf
    top.add_patch(Rectangle((-shelf.width / 2, 0), shelf.width, shelf.depth, fill=False, lw=1.5))
    for j, o in enumerate(truth.objects):
        if not present[j]:
            continue
        face = "tab:red" if j == truth.target else ("tab:orange" if j == obj else "lightsteelblue")
        top.add_patch(Polygon(footprint(o, truth.sides), closed=True, fc=face, ec="k", lw=0.8 if j == obj else 0.3))
        top.text(o.x, o.y, str(j), ha="center", va="center", fontsize=7)
    views = viewpoint_xy(shelf, angles)
    top.plot(views[:, 0], views[:, 1], "k.", ms=6)
    end = np.array([truth.objects[obj].x, truth.objects[obj].y])
    top.annotate("", xy=end, xytext=views[view], arrowprops={"arrowstyle": "->", "color": "r", "lw": 1.5})
    top.set_aspect("equal")
    top.set_xlim(min(views[:, 0].min(), -shelf.width / 2) - 0.05, max(views[:, 0].max(), shelf.width / 2) + 0.05)
    top.set_ylim(views[:, 1].min() - 0.05, shelf.depth + 0.05)
    top.set_xlabel("x (m)")
    top.set_ylabel("y, into the shelf (m)")
    top.set_title(f"relocate {'the target' if obj == truth.target else f'object {obj}'} from {angles[view]:+.0f}°",
                  fontsize=10)
    if cloud is not None:
        ax = fig.add_subplot(grid[1, half:])
        xyz = np.asarray(cloud.xyz)[np.asarray(cloud.valid)]
        ids = np.asarray(cloud.obj)[np.asarray(cloud.valid)]
        c = np.where(ids[:, None] >= 0, np.array([matplotlib.colors.to_rgba("steelblue")]),
                     np.array([[0.75, 0.75, 0.75, 0.4]]))
        c[ids == obj] = matplotlib.colors.to_rgba("tab:orange")
        c[ids == truth.target] = matplotlib.colors.to_rgba("tab:red")
        ax.scatter(xyz[:, 0], xyz[:, 2], s=2, c=c)
        ax.set_aspect("equal")
        ax.set_title("merged cloud the planner saw (top-down)", fontsize=10)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("z, along the front camera's axis (m)")
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path

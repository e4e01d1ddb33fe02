"""Pictures for people: depth views, instance ids and the merged cloud, as PNG files (matplotlib, no display)."""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from gp3jax.types import Cloud, Observation, SceneSpec  # noqa: E402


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

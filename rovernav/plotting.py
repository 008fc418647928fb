"""Figures (matplotlib, headless Agg backend). Presentation only: never imported by the core."""

from __future__ import annotations

from pathlib import Path
from typing import Iterable

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from rovernav.maps.grid import OccupancyGrid  # noqa: E402


def draw_grid(ax, grid: OccupancyGrid, inflated: OccupancyGrid | None = None) -> None:
    """Occupancy grid in the map frame: obstacles grey, inflation light grey, free white."""
    img = np.zeros(grid.shape)
    if inflated is not None:
        img[inflated.occupied] = 0.35
    img[grid.occupied] = 0.7
    ax.imshow(img, origin="lower", extent=grid.extent, cmap="Greys", vmin=0, vmax=1,
              interpolation="nearest")
    if max(grid.shape) <= 60:   # paper-style cell lines on small maps
        x0, x1, y0, y1 = grid.extent
        r = grid.resolution
        ax.set_xticks(np.arange(x0, x1 + r / 2, r), minor=True)
        ax.set_yticks(np.arange(y0, y1 + r / 2, r), minor=True)
        ax.grid(which="minor", color="0.8", linewidth=0.4)
    ax.set_xlabel("x (m, east)")
    ax.set_ylabel("y (m, north)")
    ax.set_aspect("equal")


def plot_paths(out: str | Path, grid: OccupancyGrid, paths: Iterable[tuple[str, np.ndarray, str]],
               start: tuple[float, float], goal: tuple[float, float], title: str = "",
               inflated: OccupancyGrid | None = None) -> Path:
    """Grid, path(s) as (label, (N, 2) xy, style), start triangle, goal circle (Figures 2-5)."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6.4, 6.4 * grid.height / max(grid.width, 1) + 0.6))
    draw_grid(ax, grid, inflated)
    for label, xy, style in paths:
        xy = np.asarray(xy)
        ax.plot(xy[:, 0], xy[:, 1], style, label=label, linewidth=1.8, markersize=3)
    ax.plot(*start, marker="^", color="tab:green", markersize=11, linestyle="none", label="start")
    ax.plot(*goal, marker="o", color="tab:red", markersize=10, linestyle="none", label="goal")
    ax.legend(loc="upper left", fontsize=8, framealpha=0.85)
    if title:
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def plot_sim(res, grid: OccupancyGrid, out_dir: Path, scn=None) -> list[Path]:
    """The paper's Figures 6-8 for one closed-loop run: trajectories of the rover and the moving
    obstacles on the grid; linear and angular velocity over time; heading over time."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    tr = res.trace
    t = tr["t"]
    name = res.scenario
    files = []
    fig, ax = plt.subplots(figsize=(7, 7))
    draw_grid(ax, grid)
    for i, p in enumerate(res.paths):
        ax.plot(p[:, 0], p[:, 1], "--", color="tab:orange" if i == 0 else "tab:olive", lw=1.2,
                label="global path" if i == 0 else ("replanned path" if i == 1 else None))
    ax.plot(tr["x"], tr["y"], "-", color="tab:blue", lw=2, label="rover")
    obs = tr["obstacles"]
    if obs and obs[0]:
        arr = np.array(obs)            # (T, K, 2)
        d = np.hypot(arr[..., 0] - tr["x"][:, None], arr[..., 1] - tr["y"][:, None])
        for k in range(arr.shape[1]):
            ax.plot(arr[:, k, 0], arr[:, k, 1], "-", color="tab:red", lw=1, alpha=0.8,
                    label="moving obstacles" if k == 0 else None)
            i = int(np.argmin(d[:, k]))
            ax.plot([tr["x"][i], arr[i, k, 0]], [tr["y"][i], arr[i, k, 1]], ":", color="k", lw=1)
            ax.add_patch(plt.Circle((arr[i, k, 0], arr[i, k, 1]), 0.35, color="tab:red", alpha=0.4))
            ax.add_patch(plt.Circle((tr["x"][i], tr["y"][i]), 0.3, color="tab:blue", alpha=0.4))
    if scn is not None:
        for h in scn.hidden:
            if h.kind == "box":
                x0, y0, x1, y1 = h.shape
                ax.add_patch(plt.Rectangle((x0, y0), x1 - x0, y1 - y0, color="tab:purple", alpha=0.5))
            else:
                ax.add_patch(plt.Circle(h.shape[:2], h.shape[2], color="tab:purple", alpha=0.5))
    ax.plot(tr["x"][0], tr["y"][0], "g^", ms=10, label="start")
    ax.plot(*res.paths[0][-1], "o", color="tab:red", ms=9, label="goal")
    ax.set_xlabel("x (m, east)")
    ax.set_ylabel("y (m, north)")
    ax.set_title(f"{name}: {res.planner} A* + {res.dwa} DWA, {'success' if res.success else 'failure'}, "
                 f"{res.time_s:.1f} s, {res.path_length_m:.1f} m")
    ax.legend(loc="upper left", fontsize=8)
    files.append(out_dir / f"{name}_fig6_trajectories.png")
    fig.savefig(files[-1], dpi=110, bbox_inches="tight")
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.plot(t, tr["v"], color="tab:blue", label="linear velocity v (m/s)")
    ax.plot(t, tr["w"], color="tab:red", label="angular velocity w (rad/s)")
    ax.set_xlabel("time (s)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    ax.set_title(f"{name}: linear and angular velocity")
    files.append(out_dir / f"{name}_fig7_velocity.png")
    fig.savefig(files[-1], dpi=110, bbox_inches="tight")
    plt.close(fig)

    if getattr(res, "snapshots", None):
        files.append(_plot_perception(res, grid, out_dir, scn))

    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.plot(t, np.unwrap(tr["yaw"]), color="tab:green")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("heading (rad, ENU)")
    ax.grid(alpha=0.3)
    ax.set_title(f"{name}: heading (attitude angle)")
    files.append(out_dir / f"{name}_fig8_heading.png")
    fig.savefig(files[-1], dpi=110, bbox_inches="tight")
    plt.close(fig)
    return files


def _plot_perception(res, grid: OccupancyGrid, out_dir: Path, scn=None) -> Path:
    """One scan as the perception saw it (the snapshot with the most tracks): the returns the
    map explains and the rest, the clusters (structure, standing, handed to the tracker), the
    confirmed tracks with their velocities, the sensed map cells, and the true obstacles."""
    snap = max(res.snapshots, key=lambda s: (len(s["tracks"]) + min(len(s["sensed"]), 20) / 10, -s["t"]))
    fig, ax = plt.subplots(figsize=(7, 7))
    draw_grid(ax, grid)
    if scn is not None:
        for h in scn.hidden:
            if h.kind == "box":
                x0, y0, x1, y1 = h.shape
                ax.add_patch(plt.Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ec="tab:purple", lw=1))
            else:
                ax.add_patch(plt.Circle(h.shape[:2], h.shape[2], fill=False, ec="tab:purple", lw=1))
    sensed = snap["sensed"]
    if len(sensed):
        ax.scatter(sensed[:, 0], sensed[:, 1], marker="s", s=14, color="tab:brown", alpha=0.6, label="sensed map cells")
    for i, (x, y, r) in enumerate(snap["truth"]):
        ax.add_patch(plt.Circle((x, y), r, fill=False, ec="k", ls=":", lw=1, label="true obstacles" if i == 0 else None))
    P, ex = snap["points"], snap["explained"]
    ax.scatter(P[ex, 0], P[ex, 1], s=2, color="0.6", label="returns the map explains")
    ax.scatter(P[~ex, 0], P[~ex, 1], s=4, color="tab:blue", label="other returns")
    labels = set()
    for x, y, r, structure, standing in snap["clusters"]:
        kind = "structure" if structure else ("standing" if standing else "to the tracker")
        col = {"structure": "tab:brown", "standing": "tab:olive", "to the tracker": "tab:green"}[kind]
        ax.add_patch(plt.Circle((x, y), r, fill=False, ec=col, lw=1.5,
                                label=f"cluster: {kind}" if kind not in labels else None))
        labels.add(kind)
    for i, (x, y, vx, vy, r) in enumerate(snap["tracks"]):
        ax.add_patch(plt.Circle((x, y), r, color="tab:red", alpha=0.3, label="tracks" if i == 0 else None))
        ax.arrow(x, y, vx, vy, color="tab:red", width=0.03, length_includes_head=True)
    ox, oy = snap["origin"]
    ax.plot(ox, oy, "b^", ms=9, label="sensor")
    ax.set_xlabel("x (m, east)")
    ax.set_ylabel("y (m, north)")
    ax.set_title(f"{res.scenario}: perception at t = {snap['t']:.1f} s ({len(snap['tracks'])} tracks, "
                 f"arrows: velocity over 1 s)")
    ax.legend(loc="upper left", fontsize=7)
    path = out_dir / f"{res.scenario}_perception.png"
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path

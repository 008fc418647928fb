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

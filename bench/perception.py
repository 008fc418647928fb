"""Perception benchmark: one 720-beam scan with 20 movers in view, from the scan to the tracker's
output and the map update (``NavCore.observe_scan``).

    python -m bench.perception [--scans 300] [--beams 720] [--movers 20]

A rover stands in the middle of a 30 m yard of the suite (seed 0, 0.25 m cells) with movers
walking around it within 2-7 m; the SITL's ray caster makes each scan (0.03 m range noise, not
timed). After 30 warm-up scans, prints the median and p99 wall time per scan of the whole
pipeline and of its steps, and, as the peer measured in the same run on the same returns,
scipy's single-linkage clustering (``scipy.cluster.hierarchy.fclusterdata``, the textbook
Euclidean clustering) against the pipeline's beam-order clustering.
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time

import numpy as np
from scipy.cluster.hierarchy import fclusterdata

from rovernav.control import RobotLimits
from rovernav.core import CoreConfig, NavCore
from rovernav.maps import load_map
from rovernav.perception import PerceptionConfig, Scan, cluster_returns, to_map
from sitl.lidar import cast
from sitl.random_scenario import random_scenario


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.perception")
    ap.add_argument("--scans", type=int, default=300)
    ap.add_argument("--beams", type=int, default=720)
    ap.add_argument("--movers", type=int, default=20)
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        grid = load_map(random_scenario(0, tmp, family="yard").map_file)
    lim = RobotLimits(v_min=-0.3, v_max=1.0, w_max=1.5, acc_v=1.0, dec_v=1.5, acc_w=3.0, dec_w=3.0, radius=0.3)
    core = NavCore(grid, CoreConfig(limits=lim, perception=PerceptionConfig(point_std_m=0.03)))
    rng = np.random.default_rng(0)
    x0, y0 = 15.0, 15.0
    # movers on circles around the rover (radius 2-7 m), each at its own speed and phase
    ring = rng.uniform(2.0, 7.0, a.movers)
    phase = rng.uniform(0, 2 * math.pi, a.movers)
    speed = rng.uniform(0.3, 1.2, a.movers) * rng.choice([-1, 1], a.movers)
    rad = rng.uniform(0.25, 0.4, a.movers)
    body = -math.pi + 2 * math.pi / a.beams * np.arange(a.beams)
    total, steps_cluster, peer = [], [], []
    tracks = seen = 0
    for k in range(a.scans + 30):
        t = 0.1 * k
        ang = phase + speed * t / ring
        discs = np.column_stack([x0 + ring * np.cos(ang), y0 + ring * np.sin(ang), rad])
        r = cast(grid.occupied, grid.origin[0], grid.origin[1], grid.resolution, x0, y0, body, 8.0,
                 discs, np.zeros((0, 4)))
        hit = np.isfinite(r)
        r[hit] += rng.normal(0, 0.03, int(hit.sum()))
        scan = Scan(t, body, r, 0.05, 8.0)
        core.note_pose(t, x0, y0, 0.0)
        s = time.perf_counter()
        core.observe_scan(scan, t)
        e = time.perf_counter()
        # the clustering step alone, and the peer on the same unexplained returns
        frame = core.last_scan
        (ox, oy), angs, rr = to_map(scan, (x0, y0, 0.0))
        ok = np.isfinite(rr)
        px = np.where(ok, ox + np.where(ok, rr, 0) * np.cos(angs), 0.0)
        py = np.where(ok, oy + np.where(ok, rr, 0) * np.sin(angs), 0.0)
        valid = ok.copy()
        valid[ok] = ~frame.explained
        cfg = core.cfg.perception
        s2 = time.perf_counter()
        cl = cluster_returns((ox, oy), px, py, rr, valid, 2 * math.pi / a.beams, cfg, True)
        e2 = time.perf_counter()
        pts = np.column_stack([px[valid], py[valid]])
        s3 = time.perf_counter()
        if len(pts) > 1:
            fclusterdata(pts, cfg.cluster_gap_m, criterion="distance", method="single")
        e3 = time.perf_counter()
        if k >= 30:
            total.append(e - s)
            steps_cluster.append(e2 - s2)
            peer.append(e3 - s3)
            tracks = len(core.tracker.predict(t))
            seen = len(cl)
    q = lambda v, p: float(np.percentile(v, p)) * 1e3  # noqa: E731
    print(f"scan: {a.beams} beams, {a.movers} movers in view; last scan: {seen} clusters, {tracks} confirmed tracks")
    print(f"NavCore.observe_scan (to map frame, explained, clusters, tracker, clearing, map): "
          f"median {q(total, 50):.3f} ms, p99 {q(total, 99):.3f} ms")
    print(f"  clustering step (beam order, O(N)):        median {q(steps_cluster, 50):.3f} ms")
    print(f"  peer: scipy fclusterdata single linkage:   median {q(peer, 50):.3f} ms "
          f"-> ours / peer {np.median(steps_cluster) / np.median(peer):.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

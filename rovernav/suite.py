"""The seeded random suite and the ablation (``rovernav suite``)."""

from __future__ import annotations

import os
import tempfile
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

from rovernav.sim import SimConfig, run

# (label, planner, DWA mode): the paper's comparison plus the horizon-wide dynamic critic
ABLATION = (
    ("classic A* + classic DWA", "classic", "classic"),
    ("improved A* + classic DWA", "improved", "classic"),
    ("improved A* + paper DWA", "improved", "paper"),
    ("improved A* + full DWA", "improved", "full"),
)


@dataclass(frozen=True)
class Job:
    seed: int
    planner: str
    dwa: str
    tmp: str
    steering: str = "skid"


def _one(job: Job) -> dict:
    from sitl.random_scenario import random_scenario
    from sitl.scenario import with_steering
    scn = with_steering(random_scenario(job.seed, job.tmp), job.steering)
    r = run(scn, SimConfig(planner=job.planner, dwa_mode=job.dwa, record=False))
    s = r.summary()
    s["seed"] = job.seed
    s["steering"] = job.steering
    return s


def aggregate(label: str, planner: str, dwa: str, runs: list[dict], steering: str = "skid") -> dict:
    n = len(runs)
    ok = [r for r in runs if r["success"]]
    mean = lambda xs: round(sum(xs) / len(xs), 3) if xs else None  # noqa: E731
    return {
        "config": label, "planner": planner, "dwa": dwa, "steering": steering, "runs": n,
        "success_rate": round(len(ok) / n, 4) if n else None,
        "collisions_moving": sum(r["collisions_moving"] for r in runs),
        "collisions_stopped": sum(r["collisions_stopped"] for r in runs),
        "collisions_static": sum(r["collisions_static"] for r in runs),
        "runs_with_moving_collision": sum(1 for r in runs if r["collisions_moving"] > 0),
        "mean_time_s": mean([r["time_s"] for r in ok]),
        "mean_path_length_m": mean([r["path_length_m"] for r in ok]),
        "min_clearance_dynamic": min((r["min_clearance_dynamic"] for r in runs
                                      if r["min_clearance_dynamic"] is not None), default=None),
        "failed_seeds": [r["seed"] for r in runs if not r["success"]][:50],
    }


def run_suite(seeds: list[int], configs=ABLATION, jobs: int | None = None, progress: bool = True,
              steering=("skid",)) -> list[dict]:
    """Every configuration on the same seeds, once per vehicle kind in ``steering`` (the same
    yards and obstacles for a car and a skid-steer rover)."""
    jobs = jobs or max(1, min(os.cpu_count() or 1, 4))
    with tempfile.TemporaryDirectory(prefix="rovernav-suite-") as tmp:
        work = [Job(s, p, d, tmp, k) for k in steering for _, p, d in configs for s in seeds]
        results: list[dict] = []
        bar = None
        if progress:
            from tqdm import tqdm
            bar = tqdm(total=len(work), unit="run", desc="suite", leave=False)
        if jobs == 1:
            for j in work:
                results.append(_one(j))
                bar and bar.update()
        else:
            with ProcessPoolExecutor(jobs) as ex:
                for res in ex.map(_one, work, chunksize=4):
                    results.append(res)
                    bar and bar.update()
        if bar:
            bar.close()
    out = []
    for k in steering:
        for label, p, d in configs:
            runs = [r for r in results if r["planner"] == p and r["dwa"] == d and r["steering"] == k]
            out.append(aggregate(label, p, d, runs, k))
    return out


def format_table(rows: list[dict]) -> str:
    hdr = f"{'configuration':28s} {'vehicle':>7s} {'runs':>5s} {'success':>8s} {'coll. moving':>12s} {'coll. stopped':>13s} " \
          f"{'coll. static':>12s} {'mean time s':>11s} {'mean path m':>11s}"
    lines = [hdr, "-" * len(hdr)]
    for r in rows:
        f = lambda v, fmt: (fmt % v) if v is not None else "-"  # noqa: E731
        lines.append(f"{r['config']:28s} {r.get('steering', 'skid'):>7s} {r['runs']:5d} {f(100 * r['success_rate'], '%7.1f%%'):>8s} "
                     f"{r['collisions_moving']:12d} {r['collisions_stopped']:13d} {r['collisions_static']:12d} "
                     f"{f(r['mean_time_s'], '%.1f'):>11s} {f(r['mean_path_length_m'], '%.2f'):>11s}")
    return "\n".join(lines)



"""The seeded random suite and the ablation (``rovernav suite``), per generator family.

Every run of a world is paired with a run of the same world without its movers (the same
configuration): the free-space time, to which the run's time is compared (``t/t_free``).
"""

from __future__ import annotations

import os
import tempfile
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

from rovernav.sim import SimConfig, run

# (label, planner, DWA mode, recovery overrides): the paper's comparison plus the horizon-wide
# dynamic critic; "freeze" is the full DWA without evasion (the controller before it: it stands
# still where a track is predicted to walk into it)
ABLATION = (
    ("classic A* + classic DWA", "classic", "classic", ()),
    ("improved A* + classic DWA", "improved", "classic", ()),
    ("improved A* + paper DWA", "improved", "paper", ()),
    ("improved A* + full DWA", "improved", "full", ()),
)
FREEZE = ("improved A* + full DWA, freeze", "improved", "full", (("evade", False),))
CONFIGS = ABLATION + (FREEZE,)


@dataclass(frozen=True)
class Job:
    seed: int
    planner: str
    dwa: str
    tmp: str
    steering: str = "skid"
    family: str = "yard"
    overrides: tuple = ()
    label: str = ""
    sensor: str = "detections"
    dynamics: str = "scenario"
    dwa_overrides: tuple = ()


def _one(job: Job) -> dict:
    from sitl.random_scenario import free_space, random_scenario
    from sitl.scenario import with_dynamics, with_sensor, with_steering
    scn = with_sensor(with_steering(random_scenario(job.seed, job.tmp, family=job.family), job.steering), job.sensor)
    scn = with_dynamics(scn, job.dynamics)
    cfg = SimConfig(planner=job.planner, dwa_mode=job.dwa, record=False, recovery_overrides=job.overrides,
                    dwa_overrides=job.dwa_overrides)
    s = run(scn, cfg).summary()
    free = run(free_space(scn), cfg).summary()
    s.update(seed=job.seed, steering=job.steering, family=job.family, config=job.label, sensor=job.sensor,
             dynamics=job.dynamics,
             time_free_s=free["time_s"] if free["success"] else None)
    return s


def aggregate(label: str, planner: str, dwa: str, runs: list[dict], steering: str = "skid",
              family: str = "yard", sensor: str = "detections", dynamics: str = "scenario") -> dict:
    n = len(runs)
    ok = [r for r in runs if r["success"]]
    mean = lambda xs: round(sum(xs) / len(xs), 3) if xs else None  # noqa: E731
    ratios = [r["time_s"] / r["time_free_s"] for r in ok if r.get("time_free_s")]
    return {
        "config": label, "planner": planner, "dwa": dwa, "steering": steering, "family": family, "sensor": sensor,
        "dynamics": dynamics, "runs": n,
        "success_rate": round(len(ok) / n, 4) if n else None,
        "collisions_moving": sum(r["collisions_moving"] for r in runs),
        "collisions_stopped": sum(r["collisions_stopped"] for r in runs),
        "collisions_static": sum(r["collisions_static"] for r in runs),
        "collisions_in_motion": sum(r["collisions_in_motion"] for r in runs),
        "stopped_per_run": round(sum(r["collisions_stopped"] for r in runs) / n, 3) if n else None,
        "runs_with_moving_collision": sum(1 for r in runs if r["collisions_moving"] > 0),
        "plan_failures": sum(1 for r in runs if r["reason"].startswith("no initial plan")),
        "mean_time_s": mean([r["time_s"] for r in ok]),
        "mean_time_ratio": mean(ratios),
        "mean_path_length_m": mean([r["path_length_m"] for r in ok]),
        "min_clearance_dynamic": min((r["min_clearance_dynamic"] for r in runs
                                      if r["min_clearance_dynamic"] is not None), default=None),
        "ghost_cells": sum(r.get("ghost_cells", 0) for r in runs),
        "runs_with_ghosts": sum(1 for r in runs if r.get("ghost_cells", 0) > 0),
        "failed_seeds": [r["seed"] for r in runs if not r["success"]][:50],
        "failures": [(r["seed"], r["final_state"], r["reason"][:100]) for r in runs if not r["success"]][:20],
    }


def run_suite(seeds: list[int], configs=ABLATION, jobs: int | None = None, progress: bool = True,
              steering=("skid",), families=("yard",), sensors=("detections",),
              dynamics: str = "scenario", dwa_overrides: tuple = ()) -> list[dict]:
    """Every configuration on the same seeds, per family and per vehicle kind in ``steering``
    (the same worlds and obstacles for a car and a skid-steer rover); ``dynamics`` "firmware"
    gives every rover the response fitted on the firmware (``sitl.scenario.with_dynamics``);
    ``dwa_overrides`` ((field, value), ...) are set on every run's ``DWAConfig`` (and reported
    in each row)."""
    jobs = jobs or max(1, min(os.cpu_count() or 1, 4))
    with tempfile.TemporaryDirectory(prefix="rovernav-suite-") as tmp:
        work = [Job(s, c[1], c[2], tmp, k, f, c[3], c[0], sn, dynamics, tuple(dwa_overrides)) for f in families for sn in sensors for k in steering
                for c in configs for s in seeds]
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
                for res in ex.map(_one, work, chunksize=2):
                    results.append(res)
                    bar and bar.update()
        if bar:
            bar.close()
    out = []
    for f in families:
        for sn in sensors:
            for k in steering:
                for label, p, d, _ in configs:
                    runs = [r for r in results if r["config"] == label and r["steering"] == k and r["family"] == f
                            and r["sensor"] == sn]
                    out.append(aggregate(label, p, d, runs, k, f, sn, dynamics))
                    if dwa_overrides:
                        out[-1]["dwa_overrides"] = dict(dwa_overrides)
    return out


def _vehicle(r: dict) -> str:
    """The vehicle column: the steering, "+fw" with the firmware's fitted response ("+fw0": and
    the navigator not told its stop lag)."""
    return r.get("steering", "skid") + {"firmware": "+fw", "firmware-unset": "+fw0"}.get(r.get("dynamics"), "")


def format_table(rows: list[dict]) -> str:
    hdr = f"{'family':9s} {'configuration':31s} {'vehicle':>7s} {'runs':>5s} {'success':>8s} {'moving':>6s} " \
          f"{'stopped':>7s} {'static':>6s} {'in motion':>9s} {'no plan':>7s} {'mean time s':>11s} {'t/t_free':>8s} " \
          f"{'mean path m':>11s} {'sensor':>10s} {'ghosts':>6s}"
    lines = [hdr, "-" * len(hdr)]
    for r in rows:
        f = lambda v, fmt: (fmt % v) if v is not None else "-"  # noqa: E731
        lines.append(f"{r.get('family', 'yard'):9s} {r['config']:31s} {_vehicle(r):>7s} {r['runs']:5d} "
                     f"{f(100 * r['success_rate'], '%7.1f%%'):>8s} {r['collisions_moving']:6d} "
                     f"{r['collisions_stopped']:7d} {r['collisions_static']:6d} {r['collisions_in_motion']:9d} "
                     f"{r['plan_failures']:7d} {f(r['mean_time_s'], '%.1f'):>11s} {f(r['mean_time_ratio'], '%.2f'):>8s} "
                     f"{f(r['mean_path_length_m'], '%.2f'):>11s} {r.get('sensor', 'detections'):>10s} "
                     f"{r.get('ghost_cells', 0):6d}")
    return "\n".join(lines)

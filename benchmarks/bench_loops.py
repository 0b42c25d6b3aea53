"""Loop closure + pose graph figures (issue 16), printed and written as JSON; not run by the tests.

    python benchmarks/bench_loops.py radish                       # the real Intel / MIT CSAIL logs
    python benchmarks/bench_loops.py radish --relations intel.clf.bz2=intel.relations
    python benchmarks/bench_loops.py sim --site site1             # two laps, nominal and 3x odometry noise

- radish: every log in ``../shared/data/radish`` localised with loop closure: map sharpness
  (occupied 5 cm cells) before (kiss-icp alone) and after, closures found / accepted / rejected
  and how many the Cauchy kernel down-weighted, median ms per scan (odometry + graph upkeep,
  wall and CPU), loop-search and solve times, the real-time factor (log duration over CPU
  time), maps before/after with the closures drawn, and with ``--relations LOG=FILE`` the
  Kümmerle relation metric with and without the graph.
- sim: the site's route driven forwards and back (every place visited twice) in the simulator
  with the nominal odometry noise and with 3x its standard deviations, localiser only (no
  rendering): ATE of kiss-icp alone, of the online corrected pose (what the robot knows at each
  step) and of the final smoothed trajectory.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Annotated

import typer

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

app = typer.Typer(add_completion=False, no_args_is_help=True, help=__doc__, rich_markup_mode=None)
RADISH = ROOT.parent / "shared" / "data" / "radish"
OUT = typer.Option("--out", help="directory for the JSON summary (maps go to --figures)")
FIGS = typer.Option("--figures", help="directory for the map PNGs")


def _print(title: str, d: dict) -> None:
    typer.echo(f"== {title}")
    for k, v in d.items():
        typer.echo(f"  {k}: {v}")


def run_log(log: Path, figures: Path, relations: Path | None = None) -> dict:
    import numpy as np

    from robot_agent.carmen import read_scans
    from robot_agent.offline import (
        CARMEN_LOOPS_CONFIG,
        before_loops,
        closure_segments,
        localize_scans,
        log_summary,
        render_map,
    )
    from robot_agent.relations import read_relations, score_relations

    scans = read_scans(log)
    c0 = time.process_time()
    res = localize_scans(scans, CARMEN_LOOPS_CONFIG)
    cpu = time.process_time() - c0
    name = log.name.split(".")[0]
    out = {"log": log.name, **log_summary(res), "cpu_seconds": round(cpu, 1)}
    duration = scans[-1].ipc_timestamp - scans[0].ipc_timestamp
    out["log_duration_s"] = round(duration, 1)
    out["real_time_factor_cpu"] = round(duration / max(cpu, 1e-9), 1)
    out["real_time_factor_wall"] = round(duration / max(res.seconds, 1e-9), 1)
    lc = res.loops
    upkeep = np.array(res.step_seconds) * 1000
    out["p95_ms_per_scan"] = round(float(np.percentile(upkeep, 95)), 2)
    out["loop_update_ms_median_per_keyframe"] = round(1000 * float(np.median(lc.update_seconds)), 2)
    before = before_loops(res)
    segs = closure_segments(res)
    s = out["loops"]
    render_map(before, figures / f"{name}_before_loops.png",
               title=f"{log.name}: kiss-icp only\n{out['occupied_5cm_cells_before_loops']} occupied 5 cm cells")
    render_map(res, figures / f"{name}_loops.png", closures=segs,
               title=f"{log.name}: + loop closure\n{s['accepted']} of {s['candidates']} candidates accepted (blue), "
                     f"{out['occupied_5cm_cells']} occupied 5 cm cells")
    out["maps"] = [str(figures / f"{name}_before_loops.png"), str(figures / f"{name}_loops.png")]
    if relations is not None:
        rel = read_relations(relations)
        st = [sc.ipc_timestamp for sc in scans]
        out["relations_loops"] = score_relations(st, res.poses, rel).as_dict()
        out["relations_kiss_icp_only"] = score_relations(st, before.poses, rel).as_dict()
    return out


@app.command()
def radish(out: Annotated[Path, OUT] = Path("out/bench_loops"),
           figures: Annotated[Path, FIGS] = ROOT / "docs" / "figures",
           relations: Annotated[list[str] | None, typer.Option(help="LOG=FILE: score LOG (file name) with a relations file")] = None,
           log: Annotated[list[str] | None, typer.Option(help="only these logs (file names)")] = None) -> None:
    """The real logs: sharpness, closures, cost, maps before/after (and the relation metric)."""
    if not RADISH.is_dir():
        typer.echo(f"no logs: {RADISH} is missing", err=True)
        raise typer.Exit(1)
    rel = dict(r.split("=", 1) for r in relations or [])
    res = []
    for p in sorted(RADISH.glob("*.clf.bz2")):
        if log and p.name not in log:
            continue
        r = run_log(p, figures, Path(rel[p.name]) if p.name in rel else None)
        _print(p.name, r)
        res.append(r)
    out.mkdir(parents=True, exist_ok=True)
    (out / "radish.json").write_text(json.dumps(res, indent=1))


def two_lap_site(site_name: str, waypoints: int | None = None):
    """The site with its route driven twice: with ``waypoints`` N, the first N waypoints (a loop when the
    N-th returns to the first) twice round; else the whole route there and back."""
    from shared.site import load_site, site_path

    site = load_site(site_path(site_name))
    wps = list(site.route.waypoints)
    if waypoints:
        lap = wps[:waypoints]
        site.route.waypoints = lap + lap[1:] if lap[-1] == lap[0] else lap + lap[-2::-1]
    else:
        site.route.waypoints = wps + wps[-2::-1]  # there and back: every place twice
    return site


def run_sim(site_name: str, noise: float, seed: int = 0, duration: float | None = None,
            waypoints: int | None = None, chain_xy: float | None = None) -> dict:
    import numpy as np

    from robot_agent.localization import SIM_LOOPS_CONFIG, PlanarLocalizer
    from simulator.driver import DriveConfig, RouteDriver
    from simulator.odometry import OdometryConfig, WheelOdometry
    from simulator.world import SimWorld

    site = two_lap_site(site_name, waypoints)
    world = SimWorld.from_site(site)
    oc = OdometryConfig()
    s2 = noise**2  # the k_* are variances per unit: 3x the standard deviation is 9x the variance
    oc = OdometryConfig(k_dd=oc.k_dd * s2, k_dtheta=oc.k_dtheta * s2, k_thetatheta=oc.k_thetatheta * s2,
                        k_thetad=oc.k_thetad * s2, k_slip=oc.k_slip * s2, scale_std=oc.scale_std * noise,
                        yaw_bias_std=oc.yaw_bias_std * noise)
    driver = RouteDriver(world, odometry=WheelOdometry(seed, oc), config=DriveConfig(seed=seed, camera_every=10**9))
    n = len(driver) if duration is None else min(len(driver), int(duration * driver.config.rate_hz) + 1)
    cfg = SIM_LOOPS_CONFIG
    if chain_xy is not None:
        cfg = cfg.model_copy(update={"loops": cfg.loops.model_copy(update={
            "odom_sigma_xy": chain_xy, "odom_sigma_xy_per_m": chain_xy, "odom_sigma_yaw_deg": 25 * chain_xy,
            "odom_sigma_yaw_per_m_deg": 50 * chain_xy})})
    loc = PlanarLocalizer(cfg, site.start)
    truth, raw, online, odo, times = [], [], [], [], []
    first = None
    c0 = time.process_time()
    for k, step in enumerate(driver):
        if k >= n:
            break
        t0 = time.thread_time()  # CPU time of the localiser alone (the machine is shared)
        st = loc.update(step.scan.ranges, step.scan.angle_min, step.scan.angle_increment, step.odom)
        times.append(time.thread_time() - t0)
        truth.append(step.pose)
        raw.append(st.odometry_pose)
        online.append(st.pose)
        first = step.odom if first is None else first
        odo.append(site.start.compose(first.between(step.odom)))
    cpu_drive = time.process_time() - c0  # includes the simulator's ray casting
    t0 = time.process_time()
    loc.loops.finish()
    smooth = loc.loops.trajectory(list(enumerate(raw)))
    finish_s = time.process_time() - t0
    g = np.array([[p.x, p.y] for p in truth])

    def ate(ps):
        e = np.array([[p.x, p.y] for p in ps]) - g
        return round(float(np.sqrt(np.mean(np.sum(e**2, 1)))), 4)

    dist = float(np.sum(np.linalg.norm(np.diff(g, axis=0), axis=1)))
    return {"site": site_name, "waypoints": len(site.route.waypoints), "odometry_noise": f"{noise}x", "scans": len(truth), "path_m": round(dist, 1),
            "ate_odometry_m": ate(odo), "ate_kiss_icp_m": ate(raw), "ate_online_loops_m": ate(online),
            "ate_smoothed_loops_m": ate(smooth), "median_ms_per_scan": round(1000 * float(np.median(times)), 2),
            "p95_ms_per_scan": round(1000 * float(np.percentile(times, 95)), 2),
            "final_pass_s": round(finish_s, 2), "cpu_s_with_simulator": round(cpu_drive, 1),
            "real_time_factor_localiser": round(len(truth) / driver.config.rate_hz / max(sum(times), 1e-9), 1),
            **{k: v for k, v in loc.loops.summary().items()}}


@app.command()
def sim(site: Annotated[str, typer.Option(help="site name or file")] = "site1",
        noise: Annotated[list[float] | None, typer.Option(help="odometry noise multipliers (standard deviations; default 1 and 3)")] = None,
        duration: Annotated[float | None, typer.Option(help="simulated seconds (default: both laps)")] = None,
        waypoints: Annotated[int | None, typer.Option(help="lap = the route's first N waypoints (site1: 7 is its "
                                                      "first loop, 30 m; default: the whole route, there and back)")] = None,
        chain: Annotated[float | None, typer.Option(help="odometry-chain noise of the graph: σ (m) + σ per m, heading "
                                                "25σ deg + 50σ deg/m (default: LoopConfig's 0.02)")] = None,
        out: Annotated[Path, OUT] = Path("out/bench_loops")) -> None:
    """Two laps (there and back) in the simulator: ATE with and without the graph."""
    res = []
    for k in noise or [1.0, 3.0]:
        r = run_sim(site, k, duration=duration, waypoints=waypoints, chain_xy=chain)
        _print(f"{site} two laps, {k}x odometry noise", r)
        res.append(r)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"sim_{site}.json").write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    app()

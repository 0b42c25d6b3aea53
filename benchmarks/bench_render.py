"""Benchmark of the simulator's sensors on one core: RGB-D frames/s (colour + depth + ground
truth, 640x480 by default) and planar LIDAR scans/s, at poses along a site's route.

    .venv/bin/python benchmarks/bench_render.py                       # site1, 640x480, one thread
    .venv/bin/python benchmarks/bench_render.py --site site2 --frames 40 --scans 2000
    .venv/bin/python benchmarks/bench_render.py --scale 0.5 --json out/bench_render.json

Single thread: the BLAS/OpenMP/OpenCV thread pools are pinned to one thread before numpy
loads, and the ray casts run with ``nthreads=1``. Every figure is a median over the frames
(scans). Two clocks are reported: wall time, and the process's CPU time (what one core
spends; on a machine shared with other jobs wall time also counts waiting for the core).
Targets (issue 2): >= 20 RGB-D frames/s and >= 1000 scans/s on one core.
"""
from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_v] = "1"
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import typer  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from simulator.driver import route_trajectory  # noqa: E402
from simulator.lidar import Lidar  # noqa: E402
from simulator.rays import camera_rays  # noqa: E402
from simulator.rgbd import RGBDCamera  # noqa: E402
from simulator.shading import shade, shade_image, to_uint8  # noqa: E402
from simulator.world import SimWorld  # noqa: E402
from shared.camera import D435  # noqa: E402
from shared.site import load_site, site_path  # noqa: E402

cv2.setNumThreads(1)
app = typer.Typer(add_completion=False)
console = Console(width=None if sys.stdout.isatty() else 120)


def _timed(fn, items) -> tuple[np.ndarray, np.ndarray]:
    """Wall and CPU seconds of ``fn(item)`` for each item."""
    wall, cpu = [], []
    for it in items:
        w0, c0 = time.perf_counter(), time.process_time()
        fn(it)
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - w0)
    return np.asarray(wall), np.asarray(cpu)


def reference_render(cam: RGBDCamera, world: SimWorld, pose, rng) -> None:
    """The numpy reference of ``RGBDCamera.render``: every pixel cast, numpy shading and depth model."""
    h, w = cam.intrinsics.height, cam.intrinsics.width
    rays = camera_rays(cam.intrinsics, cam.world_from_camera(pose))
    hits = world.scene.cast(rays, nthreads=1)
    to_uint8(shade(world.scene, hits, rays[:, :3], rays[:, 3:], cam.lighting, rng), h, w)
    cam._depth_reference(hits.t.reshape(h, w), world, hits, rng)
    world.scene.object_ids(hits)


def bench_camera(world: SimWorld, poses, scale: float, seed: int = 0) -> dict:
    cam = RGBDCamera(D435.scaled(scale))
    h, w = cam.intrinsics.height, cam.intrinsics.width
    rng = np.random.default_rng(seed)
    cam.render(world, poses[0], rng)  # warm caches (ray directions, templates, compiled kernels)
    reference_render(cam, world, poses[0], rng)
    wall, cpu = _timed(lambda p: cam.render(world, p, rng), poses)
    ref_wall, ref_cpu = _timed(lambda p: reference_render(cam, world, p, rng), poses)
    # where the time goes (CPU medians): ray cast (coarse to fine / every pixel), shading (kernel / numpy)
    rays = [camera_rays(cam.intrinsics, cam.world_from_camera(p)) for p in poses[:10]]
    _, c_cast = _timed(lambda r: world.scene.cast_image(r, h, w, nthreads=1), rays)
    _, c_cast_all = _timed(lambda r: world.scene.cast(r, nthreads=1), rays)
    hits = [world.scene.cast_image(r, h, w, nthreads=1) for r in rays]
    _, c_shade = _timed(lambda k: shade_image(world.scene, hits[k], rays[k][:, :3], rays[k][:, 3:], cam.lighting, rng,
                                              h, w), range(len(rays)))
    _, c_shade_np = _timed(lambda k: shade(world.scene, hits[k], rays[k][:, :3], rays[k][:, 3:], cam.lighting, rng),
                           range(len(rays)))
    _, c_depth = _timed(lambda p: cam.render(world, p, rng, color=False), poses[:10])
    ms = lambda x: float(np.median(x) * 1e3)  # noqa: E731
    return {"resolution": f"{w}x{h}", "frames": len(poses),
            "wall_ms": ms(wall), "cpu_ms": ms(cpu), "fps_wall": float(1 / np.median(wall)),
            "fps_cpu": float(1 / np.median(cpu)),
            "reference_wall_ms": ms(ref_wall), "reference_cpu_ms": ms(ref_cpu),
            "reference_fps_cpu": float(1 / np.median(ref_cpu)), "speedup_cpu": float(np.median(ref_cpu) / np.median(cpu)),
            "cast_cpu_ms": ms(c_cast), "cast_every_pixel_cpu_ms": ms(c_cast_all),
            "shade_cpu_ms": ms(c_shade), "shade_numpy_cpu_ms": ms(c_shade_np),
            "depth_ids_only_cpu_ms": ms(c_depth)}


def bench_lidar(world: SimWorld, poses, seed: int = 0) -> dict:
    lidar = Lidar()
    rng = np.random.default_rng(seed)
    wall, cpu = _timed(lambda p: lidar.scan(world, p, rng), poses)
    return {"beams": lidar.config.beams, "scans": len(poses), "wall_ms": float(np.median(wall) * 1e3),
            "cpu_ms": float(np.median(cpu) * 1e3), "scans_per_s_wall": float(1 / np.median(wall)),
            "scans_per_s_cpu": float(1 / np.median(cpu))}


@app.command()
def main(site: str = typer.Option("site1", help="site name or file"),
         frames: int = typer.Option(30, min=3, help="RGB-D frames to time"),
         scans: int = typer.Option(1000, min=10, help="LIDAR scans to time"),
         scale: list[float] = typer.Option([1.0], help="camera resolution as a fraction of 640x480 (repeatable)"),
         json_out: Path = typer.Option(None, "--json", help="write the figures here")):
    """Time RGB-D rendering and LIDAR scans on one core; medians over poses along the site's route."""
    s = load_site(site_path(site))
    world = SimWorld.from_site(s)
    route = route_trajectory(s, 5.0)
    pick = lambda n: [route[i] for i in np.linspace(0, len(route) - 1, n).astype(int)]  # noqa: E731
    cams = [bench_camera(world, pick(frames), sc) for sc in scale]
    lid = bench_lidar(world, pick(scans))
    t = Table(title=f"simulator sensors on one core ({s.name}, {len(s.objects)} objects, "
                    f"{len(world.scene.albedo)} triangles)")
    for col in ("sensor", "wall ms", "CPU ms", "/s wall", "/s CPU", "target", "cast", "shade", "no colour"):
        t.add_column(col, justify="left" if col == "sensor" else "right")
    for c in cams:
        t.add_row(f"RGB-D {c['resolution']}", f"{c['wall_ms']:.1f}", f"{c['cpu_ms']:.1f}", f"{c['fps_wall']:.1f}",
                  f"{c['fps_cpu']:.1f}", ">= 20" if c["resolution"] == "640x480" else "",
                  f"{c['cast_cpu_ms']:.1f}", f"{c['shade_cpu_ms']:.1f}", f"{c['depth_ids_only_cpu_ms']:.1f}")
        t.add_row(f"  numpy reference", f"{c['reference_wall_ms']:.1f}", f"{c['reference_cpu_ms']:.1f}", "",
                  f"{c['reference_fps_cpu']:.1f}", f"x{c['speedup_cpu']:.2f}", f"{c['cast_every_pixel_cpu_ms']:.1f}",
                  f"{c['shade_numpy_cpu_ms']:.1f}", "")
    t.add_row(f"LIDAR {lid['beams']} beams", f"{lid['wall_ms']:.3f}", f"{lid['cpu_ms']:.3f}",
              f"{lid['scans_per_s_wall']:.0f}", f"{lid['scans_per_s_cpu']:.0f}", ">= 1000", "", "", "")
    t.caption = (f"medians; wall and CPU (process) time; breakdown in CPU ms: ray cast (coarse to fine; reference "
                 f"row: every pixel), shading (compiled kernel; reference row: numpy), a frame without colour "
                 f"(rays + cast + depth + ids); reference row: the numpy reference renderer in the same run, x = its "
                 f"CPU time / the renderer's; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores while "
                 f"measuring")
    console.print(t)
    if json_out:
        json_out.parent.mkdir(parents=True, exist_ok=True)
        json_out.write_text(json.dumps({"site": s.name, "camera": cams, "lidar": lid,
                                        "loadavg": os.getloadavg()[0], "cpus": os.cpu_count()}, indent=1))
        console.print(f"wrote {json_out}")


if __name__ == "__main__":
    app()

"""`ohsn bench-map`: how long a big map takes to load and how much memory it adds.

A synthetic building (default 200 m x 200 m at 5 cm: 16 M cells; rooms, doors, pillars,
tables) is written as map_server YAML + PGM into a temporary folder, then loaded in a
fresh process (so that nothing the generator allocated counts): YAML + image -> free
cells -> distance field -> contours -> Walls. Reported: each stage's time, the resident
memory the loaded map adds (and the peak while loading), and the speed of the queries
the simulator makes. Targets (issue 21): <= 5 s and <= 300 MB.
"""

from __future__ import annotations

import multiprocessing
import os
import resource
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

TARGET_S = 5.0
TARGET_MB = 300.0


def _rss_mb() -> float:
    """Resident memory now (Linux /proc; elsewhere the peak, the best a portable call gives)."""
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6
    except OSError:
        return _peak_mb()


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3  # KiB on Linux


def measure_load(yaml: str) -> dict[str, Any]:
    """In a fresh process: load the map, time it, and what it added to the process."""
    t = time.perf_counter()
    import cv2  # noqa: F401  (the libraries' one-off import cost, reported apart)
    import PIL.Image  # noqa: F401
    import ruamel.yaml  # noqa: F401

    from ohsn_common.maps.load import build_map, walls_from
    from ohsn_common.maps.window import cut_window

    import_s = time.perf_counter() - t
    rss0 = _rss_mb()
    stages: dict[str, float] = {}
    t, cpu = time.perf_counter(), time.process_time()
    grid, polys = build_map(Path(yaml), stages)
    t1 = time.perf_counter()
    walls = walls_from(np.empty((0, 4)), list(polys))
    stages["walls_s"] = time.perf_counter() - t1
    load_s, load_cpu_s = time.perf_counter() - t, time.process_time() - cpu
    added, peak = _rss_mb() - rss0, _peak_mb() - rss0
    h, w = grid.free.shape
    x0, y0, _ = grid.origin
    rng = np.random.default_rng(0)
    pts = rng.uniform((x0, y0), (x0 + w * grid.resolution, y0 + h * grid.resolution), (100_000, 2))
    grid.distance(pts[:10])  # compile / load the kernel
    t = time.perf_counter()
    grid.distance(pts)
    query_ns = (time.perf_counter() - t) / len(pts) * 1e9
    cut_window(walls, pts[1])  # load the kernel
    t = time.perf_counter()
    win = cut_window(walls, pts[0])
    window_ms = (time.perf_counter() - t) * 1e3
    return {
        "cells": h * w, "segments": int(walls.segments.shape[0]), "polygons": len(walls.polygons),
        "import_s": import_s, "load_s": load_s, "load_cpu_s": load_cpu_s, "stages": stages, "added_mb": added,
        "peak_added_mb": peak, "distance_query_ns": query_ns, "window_ms": window_ms,
        "window_segments": int(win.segments.shape[0]),
    }  # fmt: skip


def bench_map(size_m: float, resolution: float, seed: int = 0) -> dict[str, Any]:
    from ohsn_common.maps.synthetic import building_image, write_map

    with tempfile.TemporaryDirectory(prefix="ohsn-map-") as tmp:
        t = time.perf_counter()
        img = building_image(size_m, resolution, seed=seed)
        yaml = write_map(Path(tmp), img, resolution, (-size_m / 2, -size_m / 2, 0.0))
        write_s = time.perf_counter() - t
        image_mb = (Path(tmp) / "map.pgm").stat().st_size / 1e6
        del img
        # spawn: a clean interpreter, so the generator's memory is not in the figures
        with multiprocessing.get_context("spawn").Pool(1) as pool:
            res = pool.apply(measure_load, (str(yaml),))
    res |= {"size_m": size_m, "resolution": resolution, "seed": seed, "write_s": write_s,
            "image_mb": image_mb, "target_s": TARGET_S, "target_mb": TARGET_MB}  # fmt: skip
    res["ok"] = res["load_s"] <= TARGET_S and res["added_mb"] <= TARGET_MB
    res["text"] = format_bench(res)
    return res


def format_bench(r: dict[str, Any]) -> str:
    stages = ", ".join(f"{k.removesuffix('_s')} {v:.2f}" for k, v in r["stages"].items())
    return "\n".join([
        f"map {r['size_m']:g} m x {r['size_m']:g} m at {r['resolution']:g} m: {r['cells'] / 1e6:.1f} M "
        f"cells, PGM {r['image_mb']:.1f} MB (written in {r['write_s']:.2f} s)",
        f"load {r['load_s']:.2f} s (target <= {r['target_s']:g} s; {r['load_cpu_s']:.2f} s of CPU): "
        f"{stages} s; libraries' import {r['import_s']:.2f} s apart",
        f"memory added {r['added_mb']:.0f} MB resident (target <= {r['target_mb']:g} MB), "
        f"peak while loading +{r['peak_added_mb']:.0f} MB",
        f"walls: {r['segments']} segments in {r['polygons']} polygons; distance query "
        f"{r['distance_query_ns']:.0f} ns/point; a 20 m Map window {r['window_ms']:.2f} ms "
        f"({r['window_segments']} segments)",
        "targets met" if r["ok"] else "TARGETS MISSED",
    ])  # fmt: skip

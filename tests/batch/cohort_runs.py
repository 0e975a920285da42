"""Simulated runs for the batch tests: good ones in several formats, seeds and mountings,
and broken ones (a missing file, a truncated bag, a circles run with half a turn)."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

from imunav import sim

CIRCLES_S = 60.0
DRIVING_S = 100.0
RATE_HZ = 20.0

GOOD = (
    # name, seed, format, mounting yaw deg, lever arm m, magnetometer units in the bag
    ("mcap-s1", 1, "mcap", 1.5, 1.2, "tesla"),
    ("ros1-s2", 2, "ros1", -4.0, 0.6, "gauss"),
    ("csv-s3", 3, "csv", 8.0, 1.8, "tesla"),
    ("db3-s4", 4, "db3", 0.0, 1.0, "gauss"),
)
"""Good runs: different seeds, formats (ROS 2 mcap and sqlite3 bags, a ROS 1 bag, the
team CSV layout), mountings and magnetometer units."""


def _params(yaw_deg: float, lever_m: float) -> sim.SimParams:
    return replace(sim.SimParams(), mount_yaw_rad=math.radians(yaw_deg), lever_arm_x_m=lever_m)


def _files(paths: list[Path]) -> list[str]:
    return [str(p) for p in paths if p.name not in ("truth.json", "truth.csv")]


def write_good(root: Path, name: str, seed: int, fmt: str, yaw_deg: float, lever_m: float,
               mag_units: str = "tesla") -> tuple[list[str], list[str]]:
    p = _params(yaw_deg, lever_m)
    c = sim.simulate("circles", seed=seed, rate_hz=RATE_HZ, duration_s=CIRCLES_S, params=p)
    d = sim.simulate("driving", seed=seed + 100, rate_hz=RATE_HZ, duration_s=DRIVING_S,
                     params=p)
    cf = _files(sim.write_run(c, root / name / "circles", [fmt], mag_units=mag_units))
    df = _files(sim.write_run(d, root / name / "driving", [fmt], mag_units=mag_units))
    return cf, df


def write_cohort(root: Path, good=GOOD) -> tuple[Path, dict[str, tuple[list[str], list[str]]]]:
    """A manifest CSV under ``root`` and {name: (circles files, driving files)}."""
    runs: dict[str, tuple[list[str], list[str]]] = {}
    for name, *how in good:
        runs[name] = write_good(root, name, *how)
    # a missing driving file
    c1, _ = runs[good[0][0]]
    runs["missing-file"] = (c1, [str(root / "nowhere" / "driving.bag")])
    # a truncated ROS 1 bag (the copy of a good one cut at a third)
    src = Path(runs["ros1-s2"][1][0]) if "ros1-s2" in runs else None
    if src is not None:
        cut = root / "truncated" / "driving.bag"
        cut.parent.mkdir(parents=True)
        data = src.read_bytes()
        cut.write_bytes(data[: len(data) // 3])
        runs["truncated-bag"] = (runs["ros1-s2"][0], [str(cut)])
    # a circles run that turns half a circle only
    half = sim.simulate(sim.circles(n_circles=0.5), seed=9, rate_hz=RATE_HZ)
    hc = _files(sim.write_run(half, root / "half" / "circles", ["mcap"]))
    runs["half-turn"] = (hc, runs[good[0][0]][1])
    lines = ["name,circles,driving"]
    for name, (c, d) in runs.items():
        lines.append(f"{name},{';'.join(c)},{';'.join(d)}")
    manifest = root / "manifest.csv"
    manifest.write_text("\n".join(lines) + "\n")
    return manifest, runs

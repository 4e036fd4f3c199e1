"""A flight turned into a verdict, figures and plots: the SITL record, the mission and the tlog.

Inputs: the folder ``quadarm sitl --record DIR`` wrote (``truth.csv``, ``sim.json``,
``fcu_log.csv``), the mission flown (home first, as :class:`~gcs_tools.mission.FlightPlan`
holds it) and the tlog the ground station kept. Outputs: a summary (``summary.json``,
``summary.md``) and PNG plots (path against the mission in 3-D and from above, altitude,
attitude, motor outputs, arm joints with the gripper events).

The delivery verdict comes from the simulator's truth, never from the vehicle's word: the
package is delivered when it rests on the ground, out of the gripper, within
:data:`DELIVERY_TOLERANCE_M` of the drop point (the position of the NAV item before the
mission's last DO_GRIPPER release). Tracking is the distance from the true path to the
mission's legs (the polyline through the NAV items' positions, from home), while airborne.
"""

from __future__ import annotations

import csv
import itertools
import json
import math
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from fcu.geo import GeoPoint, geo_to_ned
from fcu.mission import items as mi
from fcu.mission.items import MissionItem
from quadarm_common.files import atomic_write_text

DELIVERY_TOLERANCE_M = 0.5  # the package must rest this close to the drop point, m (horizontal)
ON_GROUND_M = 0.1  # a package centre below this height rests on the ground, m
AIRBORNE_M = 0.15  # the body this far above its rest height counts as flying, for tracking, m


@dataclass(frozen=True, slots=True)
class Track:
    """The truth samples (columns of truth.csv as float lists)."""

    cols: dict[str, list[float]]

    @staticmethod
    def read(path: Path) -> Track:
        with path.open(newline="") as f:
            rows = list(csv.DictReader(f))
        cols: dict[str, list[float]] = {k: [] for k in (rows[0].keys() if rows else ())}
        for r in rows:
            for k, v in r.items():
                cols[k].append(float(v) if v not in ("", None) else math.nan)
        return Track(cols)

    def __getitem__(self, key: str) -> list[float]:
        return self.cols[key]


def _item_ned(item: MissionItem, origin: GeoPoint, home_ned: tuple[float, float, float],
              last: tuple[float, float, float]) -> tuple[float, float, float]:
    """A NAV item's position in the local frame (0, 0 = where the vehicle was; altitude 0 in a relative frame
    with 0, 0: the current altitude), as the vehicle places it."""
    if item.frame in mi.RELATIVE_FRAMES:
        down = home_ned[2] - item.z
    else:
        down = origin.alt_amsl_m - item.z
    if item.x == 0 and item.y == 0:
        return (last[0], last[1], last[2] if item.frame in mi.RELATIVE_FRAMES and item.z == 0 else down)
    n, e, _ = geo_to_ned(origin, item.lat_deg, item.lon_deg, origin.alt_amsl_m)
    return (n, e, down)


def mission_path(items: tuple[MissionItem, ...], origin: GeoPoint, home_ned: tuple[float, float, float]
                 ) -> tuple[list[tuple[float, float, float]], tuple[float, float] | None]:
    """(the legs' corner points from home, NED m; the drop point N, E or None) of a mission."""
    pts = [home_ned]
    drop = None
    last_nav = home_ned
    for it in items[1:]:
        if it.command == mi.DO_GRIPPER and it.param2 == 0.0:
            drop = (last_nav[0], last_nav[1])
        if not it.is_nav:
            continue
        if it.command == mi.NAV_TAKEOFF:
            p = (last_nav[0], last_nav[1], home_ned[2] - it.z if it.frame in mi.RELATIVE_FRAMES
                 else origin.alt_amsl_m - it.z)
        elif it.command == mi.NAV_RETURN_TO_LAUNCH:
            p = home_ned
        elif it.command == mi.NAV_LAND:
            q = _item_ned(it, origin, home_ned, last_nav)
            pts.append((q[0], q[1], last_nav[2]))
            p = (q[0], q[1], home_ned[2])
        else:
            p = _item_ned(it, origin, home_ned, last_nav)
        pts.append(p)
        last_nav = p
    return pts, drop


def _closest(p: tuple[float, float, float], a: tuple[float, float, float], b: tuple[float, float, float]
             ) -> tuple[float, float, float]:
    d = (b[0] - a[0], b[1] - a[1], b[2] - a[2])
    ll = d[0] ** 2 + d[1] ** 2 + d[2] ** 2
    along = (p[0] - a[0]) * d[0] + (p[1] - a[1]) * d[1] + (p[2] - a[2]) * d[2]
    t = 0.0 if ll == 0 else max(0.0, min(1.0, along / ll))
    return (a[0] + t * d[0], a[1] + t * d[1], a[2] + t * d[2])


def tracking(track: Track, legs: list[tuple[float, float, float]], rest_down_m: float) -> dict:
    """RMS and largest distance (m) from the true path to the legs, airborne samples only: 3-D, horizontal, vertical."""
    sq3 = sqh = sqv = 0.0
    worst = 0.0
    n = 0
    for pn, pe, pd in zip(track["n_m"], track["e_m"], track["d_m"], strict=True):
        if pd > rest_down_m - AIRBORNE_M:
            continue
        p = (pn, pe, pd)
        best = min((_closest(p, a, b) for a, b in itertools.pairwise(legs)),
                   key=lambda q: (q[0] - p[0]) ** 2 + (q[1] - p[1]) ** 2 + (q[2] - p[2]) ** 2, default=p)
        dh2 = (best[0] - p[0]) ** 2 + (best[1] - p[1]) ** 2
        dv2 = (best[2] - p[2]) ** 2
        sq3 += dh2 + dv2
        sqh += dh2
        sqv += dv2
        worst = max(worst, math.sqrt(dh2 + dv2))
        n += 1
    if n == 0:
        return {"samples": 0}
    return {"samples": n, "rms_3d_m": round(math.sqrt(sq3 / n), 4), "rms_horizontal_m": round(math.sqrt(sqh / n), 4),
            "rms_vertical_m": round(math.sqrt(sqv / n), 4), "max_3d_m": round(worst, 4)}


def verdict(sim: dict, drop: tuple[float, float] | None, origin_ned_of_world: tuple[float, float]) -> dict:
    """Was the package delivered? From the simulator's package body only."""
    pkg = sim.get("package")
    if pkg is None:
        return {"delivered": False, "reason": "no package in this vehicle build: nothing can be delivered"}
    if drop is None:
        return {"delivered": False, "reason": "the mission has no DO_GRIPPER release: no drop point"}
    e, n, u = pkg["rest_enu_m"]
    dn, de = n - origin_ned_of_world[0] - drop[0], e - origin_ned_of_world[1] - drop[1]
    dist = math.hypot(dn, de)
    out = {"drop_point_ne_m": [round(drop[0], 3), round(drop[1], 3)], "package_rest_enu_m": pkg["rest_enu_m"],
           "distance_from_drop_m": round(dist, 3), "package_held": pkg["held"], "releases": pkg["releases"],
           "grasps": pkg["grasps"]}
    if pkg["held"]:
        return {"delivered": False, "reason": "the package is still in the gripper", **out}
    if u > ON_GROUND_M:
        return {"delivered": False, "reason": f"the package is not on the ground ({u:.2f} m up)", **out}
    if dist > DELIVERY_TOLERANCE_M:
        return {"delivered": False, "reason": f"the package rests {dist:.2f} m from the drop point", **out}
    return {"delivered": True, "reason": f"on the ground {dist:.2f} m from the drop point", **out}


def _save(fig, path: Path) -> Path:
    tmp = path.with_name(f".{path.stem}.tmp.png")
    fig.savefig(tmp, dpi=100, bbox_inches="tight")
    plt.close(fig)
    tmp.replace(path)
    return path


def plots(track: Track, legs: list[tuple[float, float, float]], events: list[tuple[float, str]], out: Path
          ) -> list[Path]:
    """The PNG plots; returns their paths."""
    t = track["t_s"]
    n, e, d = track["n_m"], track["e_m"], track["d_m"]
    paths = []
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    ax.plot([p[1] for p in legs], [p[0] for p in legs], [-p[2] for p in legs], "k--", lw=1, label="mission legs")
    ax.plot(e, n, [-v for v in d], "tab:blue", lw=1.2, label="flown (truth)")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_zlabel("up (m)")
    ax.legend()
    paths.append(_save(fig, out / "path_3d.png"))
    fig, ax = plt.subplots(figsize=(7, 6))
    ax.plot([p[1] for p in legs], [p[0] for p in legs], "k--", lw=1, label="mission legs")
    ax.plot(e, n, "tab:blue", lw=1.2, label="flown (truth)")
    pe, pn = track["pkg_e_m"], track["pkg_n_m"]
    if any(math.isfinite(v) for v in pe):
        ax.plot(pe, pn, "tab:orange", lw=1, label="package")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend()
    paths.append(_save(fig, out / "path_top.png"))

    def series(name: str, cols: list[tuple[str, str, float]], ylabel: str) -> None:
        fig, ax = plt.subplots(figsize=(9, 3.5))
        for key, label, scale in cols:
            ax.plot(t, [v * scale for v in track[key]], lw=0.9, label=label)
        for te, text in events:
            ax.axvline(te, color="grey", lw=0.6, ls=":")
            ax.text(te, ax.get_ylim()[1], text, rotation=90, va="top", fontsize=6, color="grey")
        ax.set_xlabel("simulated time (s)")
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
        paths.append(_save(fig, out / f"{name}.png"))

    series("altitude", [("d_m", "height of the body origin", -1.0)], "up (m)")
    deg = 180.0 / math.pi
    series("attitude", [("roll_rad", "roll", deg), ("pitch_rad", "pitch", deg)], "deg")
    series("motors", [(f"m{k}", f"motor {k}", 1.0) for k in range(1, 5)], "PWM (µs)")
    if any(math.isfinite(v) for v in track["q1"]):
        series("arm_joints", [(f"q{k}", f"θ{k}", deg) for k in range(1, 5)], "deg")
    return paths


def write(out: Path, summary: dict, images: list[Path]) -> None:
    """summary.json and summary.md (atomic)."""
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    v = summary["verdict"]
    tr = summary.get("tracking", {})
    lines = [f"# Delivery: {'delivered' if v['delivered'] else 'NOT delivered'}", "",
             f"{v['reason']}.", "",
             "| | |", "|---|---|",
             f"| mission | `{summary['mission']}` |",
             f"| vehicle | {summary['vehicle']} |",
             f"| flight time | {summary.get('flight_time_s', '?')} s (simulated) |",
             f"| energy used | {summary.get('energy_wh', '?')} Wh ({summary.get('consumed_mah', '?')} mAh) |",
             f"| tracking RMS, 3-D / horizontal / vertical | {tr.get('rms_3d_m', '?')} / "
             f"{tr.get('rms_horizontal_m', '?')} / {tr.get('rms_vertical_m', '?')} m "
             f"(largest {tr.get('max_3d_m', '?')} m) |",
             f"| items reached | {summary.get('reached', [])} |",
             f"| wall time | {summary.get('wall_s', '?')} s |", "",
             "## STATUSTEXT", ""]
    lines += [f"- {t:.2f} s: {text}" for t, text in summary.get("statustext", [])]
    lines += ["", "## Plots", ""] + [f"![{p.stem}]({p.name})" for p in images]
    atomic_write_text(out / "summary.md", "\n".join(lines) + "\n")

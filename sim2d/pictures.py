"""Pictures of a whole plan, run or sweep, with legends (matplotlib Agg, no pyplot state).

- :func:`plan_png`: paths, conflict regions coloured by kind, checkpoints marked by kind, and
  a legend of the kinds present (``cpad plan --png``).
- :func:`run_png`: each robot's driven trace over its planned path, where it held, how long
  and why, the swaps (a robot entering a region first and taking it over), contacts, and the
  final poses (``cpad run --png``, ``cpad replay --png``).
- :func:`sweep_png`: per robot, the distributions of arrival time and waiting time over the
  seeds of a sweep (``cpad sweep --png``).

Each returns the matplotlib ``Figure`` it saved, so tests can ask what is drawn (artists'
``gid``, legend labels) rather than compare pixels.
"""

from __future__ import annotations

import math
import pathlib
from typing import Any, Hashable, Mapping, Sequence

import numpy as np

from cpad._deps import require

from .frames import Frame, WorldStatic
from .render import (CHECKPOINT_STYLE, REGION_STYLE, checkpoint_marks, coordination_dict,
                     draw_dynamic, draw_static, region_outlines, robot_colors)

__all__ = ["plan_png", "run_png", "sweep_png", "hold_marks", "event_marks"]

_HOLD_EDGE, _SWAP_COLOUR, _CONTACT_COLOUR, _REPLAN_COLOUR = "#d62728", "#6a3d9a", "#d62728", "#1b9e77"
#: holds and swaps labelled, at most; a run with more labels its longest holds, half as many
_MAX_LABELS = 12


def _figure(static: WorldStatic, size: float, dpi: int):
    require("matplotlib", "viz")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    x0, y0, x1, y1 = static.bounds
    h = min(max(size * (y1 - y0) / (x1 - x0), 2.5), 3.0 * size)
    fig = Figure(figsize=(size, h), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot()


def _kind_handles(regions, checkpoints) -> list[Any]:
    """Legend entries for the region kinds and checkpoint kinds that are drawn."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    out = []
    present = {k for _, k in regions}
    for kind, (colour, label) in REGION_STYLE.items():
        if kind in present:
            out.append(Patch(facecolor=colour, alpha=0.45, edgecolor="none", label=label))
    present = {k for *_, k in checkpoints}
    for kind, (marker, colour, label) in CHECKPOINT_STYLE.items():
        if kind in present:
            out.append(Line2D([], [], ls="none", marker=marker, color=colour, mec="k", mew=0.5,
                              ms=6, label=label))
    return out


def _legend(ax, handles: list[Any], ncol: int = 3) -> None:
    if handles:
        # below the axes, clear of the tick labels and the x label (pad in font sizes)
        ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=ncol,
                  borderaxespad=4.6, fontsize=7.5, frameon=False, handlelength=1.8,
                  columnspacing=1.4)


def _save(fig, path) -> None:
    fig.savefig(str(pathlib.Path(path)), bbox_inches="tight", pad_inches=0.15)


def plan_png(path: str | pathlib.Path, frame: Frame, static: WorldStatic, coordination: Any, *,
             title: str | None = None, size: float = 8.0, dpi: int = 110):
    """The plan: obstacles, each robot's path and start, regions and checkpoints by kind."""
    from matplotlib.lines import Line2D

    coord = coordination_dict(coordination)
    fig, ax = _figure(static, size, dpi)
    colors = robot_colors(static.robots)
    regions, cps = region_outlines(coord, static), checkpoint_marks(coord, static)
    draw_static(ax, static, coord, colors=colors, regions=regions, checkpoints=cps)
    ends = np.array([np.asarray(pts)[-1] for key, pts in static.paths.items()
                     if key.endswith("#1")]).reshape(-1, 2)
    if len(ends):
        ax.scatter(ends[:, 0], ends[:, 1], marker="X", s=55, color="white", edgecolors="k",
                   linewidths=1.0, zorder=5.5, gid="goals")
    draw_dynamic(ax, frame, static, colors=colors, clock=False)
    handles = [Line2D([], [], color="#555555", lw=1.2, label="planned path"),
               Line2D([], [], ls="none", marker="o", ms=8, color="#555555", label="start"),
               Line2D([], [], ls="none", marker="X", ms=8, mfc="white", mec="k", label="goal")]
    handles += _kind_handles(regions, cps)
    _legend(ax, handles)
    if title:
        ax.set_title(title, fontsize=10)
    _save(fig, path)
    return fig


def _tracks(frames: Sequence[Frame]) -> dict[Hashable, np.ndarray]:
    """Robot -> (N, 3) array of (t, x, y) over the frames."""
    rows: dict[Hashable, list] = {}
    for f in frames:
        for r in f.robots:
            rows.setdefault(r.id, []).append((f.t, r.x, r.y))
    return {rid: np.asarray(v, dtype=float) for rid, v in rows.items()}


def _at(track: np.ndarray, t: float) -> tuple[float, float]:
    """Where a track was at time ``t`` (the nearest kept frame at or after it)."""
    i = min(int(np.searchsorted(track[:, 0], t - 1e-9)), len(track) - 1)
    return float(track[i, 1]), float(track[i, 2])


def hold_marks(outcome: Mapping[str, Any], tracks: Mapping[Hashable, np.ndarray]) -> list[dict]:
    """Every stop at a hold point: robot, where, when, for how long [s] (until the section
    was granted, else until the robot arrived or the run ended) and why (the arbiter's reason)."""
    events = outcome.get("events", [])
    end = float(outcome.get("sim_time", 0.0))
    arrival = {str(r): v.get("arrival_time") for r, v in outcome.get("robots", {}).items()}
    out = []
    for rid, rows in outcome.get("held", {}).items():
        track = tracks.get(rid, tracks.get(str(rid)))
        if track is None or not len(track):
            continue
        for t, section, why in rows:
            grant = next((e["t"] for e in events if e.get("kind") == "grant" and
                          str(e.get("robot")) == str(rid) and e.get("section") == section and
                          e["t"] >= t - 1e-9), None)
            until = grant if grant is not None else (arrival.get(str(rid)) or end)
            x, y = _at(track, t)
            out.append({"robot": rid, "t": float(t), "x": x, "y": y,
                        "wait": max(0.0, float(until) - float(t)), "why": str(why)})
    return out


def event_marks(outcome: Mapping[str, Any], tracks: Mapping[Hashable, np.ndarray],
                kind: str) -> list[dict]:
    """Every event of ``kind`` (``"swap"``: the robot entered the region first and took it
    over from ``other``; ``"replan"``: the robot was given a new path) with where the robot
    was then."""
    out = []
    for e in outcome.get("events", []):
        if e.get("kind") != kind:
            continue
        track = tracks.get(e["robot"], tracks.get(str(e["robot"])))
        if track is None or not len(track):
            continue
        x, y = _at(track, float(e["t"]))
        out.append({**e, "t": float(e["t"]), "x": x, "y": y})
    return out


def _run_title(outcome: Mapping[str, Any]) -> str:
    tasks = outcome.get("tasks")
    if tasks:   # a lifelong run: nobody "arrives"
        return (f"{outcome.get('scenario', 'run')}: {tasks['finished']} tasks finished "
                f"({tasks['throughput_per_hour']:.0f}/h), {tasks['refused']} refused, "
                f"collisions {outcome.get('collisions', 0)}"
                + (", DEADLOCK" if outcome.get("deadlock") else ""))
    robots = outcome.get("robots", {})
    arrived = sum(bool(v.get("arrived")) for v in robots.values())
    times = [v.get("arrival_time") for v in robots.values()]
    makespan = max(times) if times and all(t is not None for t in times) else None
    waits = sum(float(v.get("waiting_time", 0.0)) for v in robots.values())
    return (f"{outcome.get('scenario', 'run')}: {arrived}/{len(robots)} arrived"
            + (f", makespan {makespan:.1f} s" if makespan is not None else "")
            + f", waiting {waits:.1f} s in all, collisions {outcome.get('collisions', 0)}"
            + (", DEADLOCK" if outcome.get("deadlock") else ""))


def run_png(path: str | pathlib.Path, frames: Sequence[Frame], static: WorldStatic,
            coordination: Any, outcome: Mapping[str, Any], *, title: str | None = None,
            size: float = 9.0, dpi: int = 110):
    """What happened in a run: planned paths (dashed), driven traces (solid, from the kept
    ``frames``), starts (hollow circles), holds (red rings sized by the wait, the longest
    labelled "robot waits s: reason"), swaps (purple stars, labelled "A before B"), replans
    (green crosses), contacts (red crosses) and the final poses. A run with more than 12 holds
    and swaps labels only its 6 longest holds. ``outcome`` is ``Outcome.to_dict()`` (a recording's summary plus its events
    will do)."""
    from matplotlib.lines import Line2D

    if not frames:
        raise ValueError("no frames to draw")
    coord = coordination_dict(coordination)
    fig, ax = _figure(static, size, dpi)
    colors = robot_colors(static.robots)
    regions, cps = region_outlines(coord, static), checkpoint_marks(coord, static)
    draw_static(ax, static, coord, colors=colors, regions=regions, checkpoints=cps,
                show_paths=False)
    for key, pts in static.paths.items():
        rid = key.rsplit("#", 1)[0]
        a = np.asarray(pts)
        c = next((v for r, v in colors.items() if str(r) == rid), "#1f77b4")
        ax.plot(a[:, 0], a[:, 1], color=c, lw=0.9, ls=(0, (4, 3)), alpha=0.55, zorder=3,
                gid=f"planned:{rid}")
    tracks = _tracks(frames)
    for rid, tr in tracks.items():
        c = colors.get(rid, "#1f77b4")
        ax.plot(tr[:, 1], tr[:, 2], color=c, lw=2.2, alpha=0.9, solid_capstyle="round",
                zorder=5, gid=f"trace:{rid}")
        ax.plot(tr[0, 1], tr[0, 2], ls="none", marker="o", ms=7, mfc="white", mec=c, mew=1.5,
                zorder=5, gid=f"start:{rid}")
    holds = hold_marks(outcome, tracks)
    swaps = event_marks(outcome, tracks, "swap")
    # a crowded run (a warehouse) names only its longest holds, and no swaps, to stay legible
    crowded = len(holds) + len(swaps) > _MAX_LABELS
    if holds:
        w = np.array([h["wait"] for h in holds])
        ax.scatter([h["x"] for h in holds], [h["y"] for h in holds],
                   s=40 + 160 * np.sqrt(w / max(w.max(), 1e-9)), facecolors="none",
                   edgecolors=_HOLD_EDGE, linewidths=2.0, zorder=9, gid="holds")
        for h in sorted(holds, key=lambda h: -h["wait"])[:_MAX_LABELS // 2 if crowded else None]:
            ax.annotate(f"{h['robot']} waits {h['wait']:.1f} s: {h['why']}", (h["x"], h["y"]),
                        xytext=(8, -12), textcoords="offset points", fontsize=7,
                        color=_HOLD_EDGE, zorder=10,
                        bbox={"fc": "white", "ec": "none", "alpha": 0.75, "pad": 1})
    if swaps:
        ax.scatter([s["x"] for s in swaps], [s["y"] for s in swaps], marker="*", s=170,
                   color=_SWAP_COLOUR, edgecolors="white", linewidths=0.6, zorder=5.4,
                   gid="swaps")  # under the checkpoint it may stand on
        for s in [] if crowded else swaps:
            ax.annotate(f"{s['robot']} before {s['other']}", (s["x"], s["y"]), xytext=(8, 6),
                        textcoords="offset points", fontsize=7, color=_SWAP_COLOUR, zorder=10,
                        bbox={"fc": "white", "ec": "none", "alpha": 0.75, "pad": 1})
    replans = event_marks(outcome, tracks, "replan")
    if replans:
        ax.scatter([r["x"] for r in replans], [r["y"] for r in replans], marker="P", s=90,
                   color=_REPLAN_COLOUR, edgecolors="white", linewidths=0.6, zorder=9,
                   gid="replans")
        for r in replans:
            ax.annotate(f"{r['robot']} replans at {r['t']:.1f} s", (r["x"], r["y"]), xytext=(8, 6),
                        textcoords="offset points", fontsize=7, color=_REPLAN_COLOUR, zorder=10,
                        bbox={"fc": "white", "ec": "none", "alpha": 0.75, "pad": 1})
    contacts = [e["where"] for e in outcome.get("events", [])
                if e.get("kind") == "contact" and e.get("where")]
    if contacts:
        c = np.asarray(contacts, dtype=float)
        ax.scatter(c[:, 0], c[:, 1], marker="x", s=60, color=_CONTACT_COLOUR, linewidths=2,
                   zorder=11, gid="contacts")
    draw_dynamic(ax, frames[-1], static, colors=colors, clock=False)
    handles = [Line2D([], [], color="#555555", lw=0.9, ls=(0, (4, 3)), label="planned path"),
               Line2D([], [], color="#555555", lw=2.2, label="driven trace"),
               Line2D([], [], ls="none", marker="o", ms=7, mfc="white", mec="#555555",
                      label="start")]
    if holds:
        handles.append(Line2D([], [], ls="none", marker="o", ms=9, mfc="none", mec=_HOLD_EDGE,
                              mew=2, label="held (ring grows with the wait)"))
    if swaps:
        handles.append(Line2D([], [], ls="none", marker="*", ms=11, color=_SWAP_COLOUR,
                              label="swap: entered first, took the region"))
    if replans:
        handles.append(Line2D([], [], ls="none", marker="P", ms=9, color=_REPLAN_COLOUR,
                              label="replanned (new path, dashed: the old one)"))
    if contacts:
        handles.append(Line2D([], [], ls="none", marker="x", ms=8, mew=2, color=_CONTACT_COLOUR,
                              label="contact"))
    _legend(ax, handles + _kind_handles(regions, cps))
    ax.set_title(title or _run_title(outcome), fontsize=10)
    if outcome.get("tasks"):
        throughput_inset(ax, outcome["tasks"], float(outcome.get("sim_time", 0.0)))
    _save(fig, path)
    return fig


def throughput_inset(ax, tasks: Mapping[str, Any], horizon: float):
    """A lifelong run's throughput in a corner of ``ax``: tasks released and finished over
    time (a step each), the finished rate per hour in the legend."""
    inset = ax.inset_axes([0.70, 0.70, 0.29, 0.28], gid="throughput")
    rows = tasks.get("tasks", [])
    for key, colour, label in (("release", "#888888", "released"),
                               ("finish", "#2ca02c", f"finished "
                                f"({tasks.get('throughput_per_hour', 0):.0f}/h)")):
        ts = sorted(float(r[key]) for r in rows if r.get(key) is not None)
        inset.step([0.0, *ts, max(horizon, *ts, 0.0)], [0, *range(1, len(ts) + 1), len(ts)],
                   where="post", color=colour, lw=1.4, label=label)
    inset.set_xlabel("t [s]", fontsize=6)
    inset.set_ylabel("tasks", fontsize=6)
    inset.tick_params(labelsize=6)
    inset.legend(fontsize=6, loc="upper left", frameon=False)
    inset.patch.set_alpha(0.85)
    return inset


def sweep_png(path: str | pathlib.Path, per_robot: Mapping[Hashable, Mapping[str, Sequence]], *,
              title: str | None = None, dpi: int = 110):
    """Per robot, box plots with every seed as a dot: arrival time [s] (a seed where the robot
    did not arrive is counted above its box) and waiting time [s].
    ``per_robot``: robot -> ``{"arrival": [s or None per seed], "waiting": [s per seed]}``."""
    require("matplotlib", "viz")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    robots = list(per_robot)
    if not robots:
        raise ValueError("no robots to draw")
    n = len(robots)
    fig = Figure(figsize=(max(6.0, min(0.45 * n + 2.0, 18.0)), 6.4), dpi=dpi)
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 1, sharex=True)
    colors = robot_colors(robots)
    rng = np.random.default_rng(0)  # the dots' jitter only
    for ax, key, label in ((axes[0], "arrival", "arrival time [s]"),
                           (axes[1], "waiting", "waiting time [s]")):
        data, missing = [], []
        for r in robots:
            vals = [float(v) for v in per_robot[r][key] if v is not None and math.isfinite(v)]
            data.append(vals)
            missing.append(len(per_robot[r][key]) - len(vals))
        pos = np.arange(1, n + 1)
        filled = [d if d else [np.nan] for d in data]
        bp = ax.boxplot(filled, positions=pos, widths=0.55, patch_artist=True, showfliers=False,
                        medianprops={"color": "k", "lw": 1.2})
        for patch, r in zip(bp["boxes"], robots):
            patch.set(facecolor=colors[r], alpha=0.35, edgecolor=colors[r])
            patch.set_gid(f"box:{key}:{r}")
        for i, (d, r) in enumerate(zip(data, robots)):
            if d:
                x = pos[i] + rng.uniform(-0.16, 0.16, len(d))
                ax.plot(x, d, ls="none", marker="o", ms=3.5, color=colors[r], alpha=0.85,
                        gid=f"seeds:{key}:{r}")
        top = max((max(d) for d in data if d), default=0.0)
        if key == "arrival":
            for i, m in enumerate(missing):
                if m:
                    ax.text(pos[i], top * 1.02 + 0.2, f"{m} not\narrived", ha="center",
                            va="bottom", fontsize=7, color=_HOLD_EDGE, gid=f"missing:{robots[i]}")
        ax.set_ylabel(label)
        room = 1.3 if any(missing) and key == "arrival" else 1.1  # for the "not arrived" notes
        ax.set_ylim(0.0, max(1.0, room * top))
        ax.grid(axis="y", color="#dddddd", lw=0.6)
        ax.set_axisbelow(True)
    axes[1].set_xticks(np.arange(1, n + 1), [str(r) for r in robots],
                       rotation=90 if n > 12 else 0, fontsize=8)
    seeds = max(len(v["waiting"]) for v in per_robot.values())
    axes[0].set_title(title or f"{seeds} seeds: arrival and waiting time per robot", fontsize=10)
    fig.tight_layout()
    fig.savefig(str(pathlib.Path(path)))
    return fig

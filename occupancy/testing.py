"""A small analytic 2D lidar for tests and benchmarks: walls as segments, people as moving discs.

Closed-form ray/segment and ray/circle intersections in numpy, so scans (and the ground truth of
which beam hit a moving object) need no physics engine. The scans have the same form as sim2d's
lidar: ``(t, pose=(x, y, yaw), angles (N,), ranges (N,), max_range)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from cpad.geometry import unbounded_division

from .grid import Scan

__all__ = ["ray_segment_ranges", "ray_circle_ranges", "cast_scan", "WalkingRoom", "room_walls"]


def ray_segment_ranges(origin, directions: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Range along each unit ray to each segment (inf where they miss): (N, S).

    ``origin`` (2,), ``directions`` (N, 2) unit vectors, ``segments`` (S, 4) as x0, y0, x1, y1.
    Solves ``o + r d = p + s (q - p)`` with ``r >= 0`` and ``0 <= s <= 1`` (Cramer's rule).
    """
    seg = np.asarray(segments, dtype=float).reshape(-1, 4)
    if seg.size == 0:
        return np.full((len(directions), 0), np.inf)
    o = np.asarray(origin, dtype=float)
    p = seg[:, :2]
    e = seg[:, 2:] - p  # (S, 2)
    d = directions[:, None, :]  # (N, 1, 2)
    w = p - o  # (S, 2)
    denom = d[..., 0] * e[:, 1] - d[..., 1] * e[:, 0]  # cross(d, e): (N, S)
    with unbounded_division():
        r = (w[:, 0] * e[:, 1] - w[:, 1] * e[:, 0]) / denom
        s = (w[:, 0] * d[..., 1] - w[:, 1] * d[..., 0]) / denom
    ok = (np.abs(denom) > 1e-12) & (r >= 0) & (s >= 0) & (s <= 1)
    return np.where(ok, r, np.inf)


def ray_circle_ranges(origin, directions: np.ndarray, centres: np.ndarray,
                      radii: np.ndarray) -> np.ndarray:
    """Range along each unit ray to the first crossing of each circle (inf where none): (N, C).

    A ray that starts inside a circle hits it at range 0.
    """
    c = np.asarray(centres, dtype=float).reshape(-1, 2)
    if c.size == 0:
        return np.full((len(directions), 0), np.inf)
    rad = np.broadcast_to(np.asarray(radii, dtype=float), (len(c),))
    m = np.asarray(origin, dtype=float) - c  # (C, 2)
    b = directions @ m.T  # (N, C): d . (o - c)
    cc = (m * m).sum(axis=1) - rad ** 2  # (C,)
    disc = b * b - cc
    with np.errstate(invalid="ignore"):
        sq = np.sqrt(disc)
    r = -b - sq
    r = np.where(cc <= 0, 0.0, r)  # inside
    return np.where((disc >= 0) & (r >= 0), r, np.inf)


def cast_scan(pose, angles, max_range: float, segments, centres=None, radii=None, *,
              noise_std: float = 0.0, rng: np.random.Generator | None = None):
    """Ranges of one scan and the index of the disc each beam hit (-1: a wall or nothing).

    Beams that hit nothing within ``max_range`` return ``max_range`` (and -1). Gaussian range
    noise of ``noise_std`` [m] is added to returns (needs ``rng``).
    """
    x, y, yaw = pose
    ang = np.asarray(angles, dtype=float)
    th = ang + yaw
    dirs = np.column_stack([np.cos(th), np.sin(th)])
    rs = ray_segment_ranges((x, y), dirs, segments)
    wall = rs.min(axis=1) if rs.shape[1] else np.full(len(ang), np.inf)
    hit_disc = np.full(len(ang), -1)
    best = wall
    if centres is not None and len(centres):
        rc = ray_circle_ranges((x, y), dirs, centres, radii)
        k = rc.argmin(axis=1)
        dmin = rc[np.arange(len(ang)), k]
        closer = dmin < wall
        best = np.where(closer, dmin, wall)
        hit_disc = np.where(closer & np.isfinite(dmin), k, -1)
    ranges = best.copy()
    ret = ranges < max_range
    if noise_std > 0:
        if rng is None:
            raise ValueError("noise_std > 0 needs rng (a numpy.random.Generator)")
        ranges[ret] = np.maximum(ranges[ret] + rng.normal(0.0, noise_std, int(ret.sum())), 0.0)
    ranges[~ret] = max_range
    hit_disc[~ret] = -1
    return ranges, hit_disc


def room_walls(xmin: float, ymin: float, xmax: float, ymax: float,
               doors: tuple = ()) -> np.ndarray:
    """Segments (S, 4) of a rectangular room; ``doors`` are ``(side, centre, width)`` gaps with
    side in {"south", "north", "west", "east"}."""
    sides = {"south": ((xmin, ymin), (xmax, ymin)), "north": ((xmin, ymax), (xmax, ymax)),
             "west": ((xmin, ymin), (xmin, ymax)), "east": ((xmax, ymin), (xmax, ymax))}
    segs = []
    for name, (p, q) in sides.items():
        horizontal = p[1] == q[1]
        lo, hi = (p[0], q[0]) if horizontal else (p[1], q[1])
        gaps = sorted((c - w / 2, c + w / 2) for s, c, w in doors if s == name)
        cur = lo
        for g0, g1 in gaps + [(hi, hi)]:
            if g0 > cur:
                segs.append((cur, p[1], g0, p[1]) if horizontal else (p[0], cur, p[0], g0))
            cur = max(cur, g1)
    return np.array(segs, dtype=float)


def _box(cx: float, cy: float, hx: float, hy: float) -> list[tuple[float, float, float, float]]:
    a, b, c, d = (cx - hx, cy - hy), (cx + hx, cy - hy), (cx + hx, cy + hy), (cx - hx, cy + hy)
    return [(*a, *b), (*b, *c), (*c, *d), (*d, *a)]


@dataclass
class WalkingRoom:
    """People walking through a room while a robot scans it.

    A ``width`` x ``height`` room [m] with a door in each wall and two boxes; ``n_people`` walkers
    each enter through a door at a random time, cross to another door at their own speed and
    leave (outside the run they are absent). The robot drives slowly around a loop. All random
    choices come from ``seed``.
    """

    seed: int = 0
    width: float = 12.0
    height: float = 9.0
    n_people: int = 6
    duration: float = 20.0  # [s]
    rate: float = 10.0  # scans per second
    n_beams: int = 1080
    max_range: float = 10.0
    noise_std: float = 0.01  # [m]
    person_radius: tuple[float, float] = (0.2, 0.3)  # [m] range drawn from
    speed: tuple[float, float] = (0.8, 1.4)  # [m/s]
    segments: np.ndarray = field(init=False)
    _people: list = field(init=False, repr=False)

    def __post_init__(self) -> None:
        rng = np.random.default_rng(self.seed)
        w, h = self.width, self.height
        self.doors = {"west": (0.0, h / 2), "east": (w, h / 2), "south": (w / 2, 0.0),
                      "north": (w / 2, h)}
        walls = room_walls(0, 0, w, h, doors=(("west", h / 2, 1.2), ("east", h / 2, 1.2),
                                               ("south", w / 2, 1.2), ("north", w / 2, 1.2)))
        boxes = _box(0.22 * w, 0.25 * h, 0.5, 0.4) + _box(0.75 * w, 0.72 * h, 0.4, 0.6)
        self.segments = np.vstack([walls, np.array(boxes)])
        names = list(self.doors)
        self._people = []
        for _ in range(self.n_people):
            a, b = rng.choice(len(names), size=2, replace=False)
            p0 = np.array(self.doors[names[a]])
            p1 = np.array(self.doors[names[b]])
            # Walk via a middle waypoint so routes are not all through the centre.
            mid = np.array([w / 2, h / 2]) + rng.uniform(-1.5, 1.5, 2)
            route = np.array([p0, mid, p1])
            seglen = np.linalg.norm(np.diff(route, axis=0), axis=1)
            speed = rng.uniform(*self.speed)
            t0 = rng.uniform(0.5, max(0.6, self.duration - seglen.sum() / speed))
            r = rng.uniform(*self.person_radius)
            self._people.append((route, np.concatenate([[0], np.cumsum(seglen)]), speed, t0, r))

    def robot_pose(self, t: float) -> tuple[float, float, float]:
        """The robot drives an ellipse around the room's centre at about 0.3 m/s."""
        w, h = self.width, self.height
        a, b = 0.18 * w, 0.12 * h
        om = 0.3 / ((a + b) / 2)
        ph = om * t
        x, y = w / 2 + a * math.cos(ph), h / 2 + b * math.sin(ph)
        yaw = math.atan2(b * math.cos(ph), -a * math.sin(ph))
        return (x, y, yaw)

    def people_at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Centres (K, 2) [m] and radii (K,) [m] of the people in the room at ``t``."""
        cs, rs = [], []
        for route, cum, speed, t0, r in self._people:
            s = (t - t0) * speed
            if s < 0 or s > cum[-1]:
                continue
            i = min(int(np.searchsorted(cum, s, side="right")) - 1, len(route) - 2)
            f = (s - cum[i]) / max(cum[i + 1] - cum[i], 1e-12)
            cs.append(route[i] + f * (route[i + 1] - route[i]))
            rs.append(r)
        return np.array(cs, dtype=float).reshape(-1, 2), np.array(rs, dtype=float)

    def scans(self):
        """Yield ``(scan, moving_beam)``: a :class:`~occupancy.grid.Scan` and a bool (N,) mask of
        the beams whose return came from a person (the simulator's ground truth)."""
        rng = np.random.default_rng([self.seed, 1])
        angles = np.linspace(-math.pi, math.pi, self.n_beams, endpoint=False)
        n = int(round(self.duration * self.rate))
        for k in range(n):
            t = k / self.rate
            pose = self.robot_pose(t)
            centres, radii = self.people_at(t)
            ranges, disc = cast_scan(pose, angles, self.max_range, self.segments, centres, radii,
                                     noise_std=self.noise_std, rng=rng)
            yield Scan(t, pose, angles, ranges, self.max_range), disc >= 0

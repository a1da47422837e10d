"""Occupancy fed by sim2d's lidar: people walking through a room appear as observations and
never in the static map; moving cells against the simulator's ground truth."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("pymunk")

from occupancy import GridSpec, OccupancyGrid
from occupancy.evaluate import moving_cell_scores, true_moving_cells
from sim2d.frames import PersonFrame
from sim2d.lidar import LidarSpec
from sim2d.sensing import beams_on_people
from sim2d.world import World


def room(seed: int) -> World:
    w = World((0, 0, 20, 14), dt=0.05, seed=seed)
    w.add_boundary()
    w.add_obstacle([(6, 9), (8, 9), (8, 11), (6, 11)], name="crate")
    # a parked robot watching the room
    w.add_robot("watch", (2.0, 7.0, 0.0), 0.4, kind="diff",
                lidar=LidarSpec(beams=360, fov=2 * np.pi, max_range=20.0, noise=0.01, period=0.1))
    rng = np.random.default_rng(seed)
    for k in range(5):
        y0, y1 = rng.uniform(2, 12, 2)
        w.add_person([(18.5, y0), (5.0, y1)], speed=1.3, noise=0.1, at_end="reverse",
                     start_time=float(rng.uniform(0, 4)), rng=np.random.default_rng(seed * 10 + k))
    return w


def _leaked(grid: OccupancyGrid, spec: GridSpec) -> np.ndarray:
    """Static-occupied cells farther than 0.3 m from the walls and the crate: (K, 2) [m]."""
    occ = grid.static_map().occupied
    iy, ix = np.nonzero(occ)
    xy = spec.cell_to_world(np.column_stack([ix, iy]))
    near_wall = ((xy[:, 0] < 0.5) | (xy[:, 0] > 19.5) | (xy[:, 1] < 0.5) | (xy[:, 1] > 13.5)
                 | ((xy[:, 0] > 5.7) & (xy[:, 0] < 8.3) & (xy[:, 1] > 8.7) & (xy[:, 1] < 11.3)))
    return xy[~near_wall]


def _watch(seed: int, duration: float):
    """Run the room for ``duration`` [s]; per scored scan (after a 2 s warm-up): time, predicted
    and true moving cells (plain truth, and the truth that leaves out returns from the crate's
    face next to people walking through it), people and observations; and the most cells
    leaked into the static map at any scan after the warm-up."""
    w = room(seed)
    spec = GridSpec.from_bounds(0, 0, 20, 14, 0.1)
    grid = OccupancyGrid(spec)
    static = w.static()
    rows = []
    leaked_max = 0
    n = 0
    while w.t < duration:
        w.step()
        for scan in w.new_scans():
            up = grid.insert_scan(scan)
            people = w.people_states()
            n += 1
            if n > 20:  # the free space is known after two seconds of scans
                truth = true_moving_cells(spec, scan, beams_on_people(scan, people))
                strict = true_moving_cells(spec, scan, beams_on_people(scan, people, static=static))
                rows.append((scan.t, up.moving_cells, truth, strict, people, up.observations))
                if n % 5 == 0:
                    leaked_max = max(leaked_max, len(_leaked(grid, spec)))
    return grid, spec, rows, leaked_max


def _window_recall(rows, column: int, width: float = 5.0) -> list[float]:
    """Recall of moving cells per ``width`` [s] window of scan times."""
    t = np.array([r[0] for r in rows])
    k = ((t - t[0]) // width).astype(int)
    return [moving_cell_scores([r[1] for r, j in zip(rows, k) if j == i],
                               [r[column] for r, j in zip(rows, k) if j == i]).recall
            for i in range(k.max() + 1)]


@pytest.mark.parametrize("seed", [0, 1])
def test_people_walking_through_a_room(seed):
    grid, spec, rows, leaked_max = _watch(seed, 25.0)
    scores = moving_cell_scores([r[1] for r in rows], [r[2] for r in rows])
    print("moving cells:", scores.to_dict())
    assert scores.precision >= 0.9 and scores.recall >= 0.9
    # Returns that truly came from a person (not from the crate's face where people walk
    # through it in the simulator): recall higher, in every 5 s window of the repeated walks.
    strict = moving_cell_scores([r[1] for r in rows], [r[3] for r in rows])
    windows = _window_recall(rows, 3)
    print("without the crate's face:", strict.to_dict(), "per 5 s:", np.round(windows, 3).tolist())
    assert strict.precision >= 0.9 and strict.recall >= 0.93
    assert min(windows) >= 0.88
    # people appear as observation sequences, each close to a real person
    seen = sum(len(r[5]) for r in rows)
    assert seen > 100
    for *_, people, obs in rows:
        for o in obs:
            d = min(np.hypot(o.position[0] - p.x, o.position[1] - p.y) for p in people)
            assert d < 0.6
    # ...and never in the static map: no occupied cell farther than 0.3 m from walls or crate,
    # at the end and at any time after the warm-up
    xy = _leaked(grid, spec)
    assert len(xy) == 0, xy[:5]
    assert leaked_max == 0


def test_repeated_routes_stay_moving_for_a_minute():
    """People walk their routes back and forth six times: the cells of the routes keep being
    seen as free in between, so later passes are as moving as the first (no drift into the
    static map, no loss of recall)."""
    grid, spec, rows, leaked_max = _watch(2, 60.0)
    windows = _window_recall(rows, 3, width=10.0)
    print("per 10 s:", np.round(windows, 3).tolist())
    assert min(windows) >= 0.93
    assert windows[-1] >= windows[0] - 0.03  # the last pass as good as the first
    assert moving_cell_scores([r[1] for r in rows], [r[3] for r in rows]).precision >= 0.95
    assert leaked_max == 0 and len(_leaked(grid, spec)) == 0


def test_beams_on_people_leaves_the_obstacles_face_to_the_obstacle():
    """People pass through obstacles in the simulator: with ``static`` given, a beam that ends
    on an obstacle's face next to a person inside it is not a person's; one that ends on a
    person well in front of the face still is."""
    crate = [[(6.0, 9.0), (8.0, 9.0), (8.0, 11.0), (6.0, 11.0)]]
    scan = SimpleNamespace(pose=(2.0, 10.0, 0.0), angles=np.zeros(3), max_range=20.0,
                           ranges=np.array([4.0, 3.5, 18.0]))
    inside = PersonFrame(1, 6.3, 10.0, 0.0, 0.0, 0.25)  # pokes out of the face by 0.05 m
    assert beams_on_people(scan, [inside]).tolist() == [True, False, False]
    assert beams_on_people(scan, [inside], static=crate).tolist() == [False, False, False]
    front = PersonFrame(2, 5.75, 10.0, 0.0, 0.0, 0.25)  # its near side at 5.5 m: 0.5 m in front
    assert beams_on_people(scan, [front], static=crate).tolist() == [False, True, False]
    w = room(0)
    assert beams_on_people(scan, [front], static=w.static()).tolist() == [False, True, False]

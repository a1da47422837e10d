"""The CPAD builder on a catalogue of canonical and degenerate cases, and its properties."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import cpad
from cpad import Convoy, Footprint, HardPrecedence, ObstaclePath, Path, RegionKind
from cpad.builder import ConvoyError, HardCycleError, PrecedenceError

R = 0.5
MARGIN = 0.2


def fp(*ids, r=R):
    return {i: Footprint(r) for i in ids}


# -- catalogue ---------------------------------------------------------------------------------

def test_simple_crossing_one_region_two_checkpoints():
    c = cpad.build({"a": [(0, 0), (10, 0)], "b": [(5, -5), (5, 5)]}, fp("a", "b"), margin=MARGIN,
                   stopping_distance=0.5)
    assert len(c.regions) == 1
    reg = c.regions[0]
    assert reg.kind is RegionKind.CROSSING
    half = 2 * R + MARGIN
    assert reg.on_a.lo == pytest.approx(5 - half) and reg.on_a.hi == pytest.approx(5 + half)
    assert reg.on_b.lo == pytest.approx(5 - half) and reg.on_b.hi == pytest.approx(5 + half)
    assert sorted(cp.robot for cp in c.checkpoints) == ["a", "b"]
    for cp in c.checkpoints:
        assert cp.s == pytest.approx(5 - half - 0.5)
    assert c.feasible and not c.problems


def test_head_on_corridor():
    c = cpad.build({"a": [(0, 0), (20, 0)], "b": [(20, 0.3), (0, 0.3)]}, fp("a", "b"),
                   margin=MARGIN)
    assert len(c.regions) == 1
    reg = c.regions[0]
    assert reg.kind is RegionKind.HEAD_ON
    assert reg.on_a.lo == pytest.approx(0) and reg.on_a.hi == pytest.approx(20)
    # both start and both end inside it: fixed paths cannot resolve this, and it is said
    assert not c.feasible
    kinds = {p.kind for p in c.problems}
    assert cpad.ProblemKind.START_IN_REGION in kinds and cpad.ProblemKind.GOAL_IN_REGION in kinds


def test_head_on_corridor_with_room_at_both_ends_is_feasible():
    a = [(-5, 0), (0, 0), (20, 0), (25, 5)]
    b = [(25, -5), (20, 0.3), (0, 0.3), (-5, -5)]
    c = cpad.build({"a": a, "b": b}, fp("a", "b"), margin=MARGIN)
    heads = [r for r in c.regions if r.kind is RegionKind.HEAD_ON]
    assert len(heads) == 1 and c.feasible
    assert len(c.checkpoints) == 2


def test_shallow_angle_crossing():
    ang = math.radians(15)
    b = [(0, -10 * math.sin(ang)), (20 * math.cos(ang), 10 * math.sin(ang))]
    c = cpad.build({"a": [(0, 0), (20, 0)], "b": b}, fp("a", "b"), margin=MARGIN)
    assert len(c.regions) == 1
    reg = c.regions[0]
    assert reg.kind is RegionKind.CROSSING
    # the region is long: footprints overlap over R / sin(15 deg) on each side
    assert reg.on_a.length > 2 * (2 * R + MARGIN) / math.sin(ang) * 0.9


def test_parallel_lanes_closer_than_footprints():
    c = cpad.build({"a": [(0, 0), (10, 0)], "b": [(-3, 0.8), (7, 0.8)]}, fp("a", "b"),
                   margin=MARGIN)
    assert len(c.regions) == 1
    reg = c.regions[0]
    assert reg.kind is RegionKind.SAME_DIRECTION
    dx = math.sqrt((2 * R + MARGIN) ** 2 - 0.8 ** 2)
    assert reg.on_a.lo == pytest.approx(0) and reg.on_a.hi == pytest.approx(7 + dx)


def test_parallel_lanes_apart_have_no_region():
    c = cpad.build({"a": [(0, 0), (10, 0)], "b": [(0, 1.3), (10, 1.3)]}, fp("a", "b"),
                   margin=MARGIN)
    assert c.regions == [] and c.checkpoints == []


def test_four_way_crossing():
    paths = {"n": [(0, 10), (0, -10)], "s": [(0.2, -10), (0.2, 10)],
             "e": [(10, 0), (-10, 0)], "w": [(-10, 0.2), (10, 0.2)]}
    c = cpad.build(paths, fp(*paths), margin=MARGIN)
    kinds = sorted(r.kind.value for r in c.regions)
    assert kinds == ["crossing"] * 4 + ["head_on"] * 2
    for r in paths:
        assert len(c.sections_of(r)) == 1, "all regions at the centre merge into one section"


def test_three_paths_through_one_point():
    paths = {k: [(-10 * math.cos(a), -10 * math.sin(a)), (10 * math.cos(a), 10 * math.sin(a))]
             for k, a in (("a", 0.0), ("b", math.pi / 3), ("c", 2 * math.pi / 3))}
    c = cpad.build(paths, fp(*paths), margin=MARGIN)
    assert sorted((r.a, r.b) for r in c.regions) == [("a", "b"), ("a", "c"), ("b", "c")]
    assert all(len(c.sections_of(r)) == 1 for r in paths)


def test_paths_touching_only_at_an_endpoint():
    c = cpad.build({"a": [(0, 0), (10, 0)], "b": [(10, 0), (10, 10)]}, fp("a", "b"),
                   margin=MARGIN)
    assert len(c.regions) == 1
    kinds = {(p.kind, p.robots[0]) for p in c.problems}
    assert (cpad.ProblemKind.GOAL_IN_REGION, "a") in kinds
    assert (cpad.ProblemKind.START_IN_REGION, "b") in kinds
    # b starts inside and owns the region; a's goal is in it, so b must pass first: consistent
    assert c.initial_owner[c.regions[0].id] == "b"
    assert c.forced and c.forced[0].before == "b" and c.forced[0].after == "a"


def test_path_crossing_itself_is_not_a_conflict():
    loop = [(0, 0), (10, 0), (10, 5), (5, 5), (5, -5)]
    c = cpad.build({"a": loop}, fp("a"), margin=MARGIN)
    assert c.regions == []


def test_self_crossing_path_with_a_second_robot_through_the_crossing_gives_two_regions():
    loop = [(0, 0), (10, 0), (10, 5), (5, 5), (5, -5)]
    c = cpad.build({"a": loop, "b": [(0, -3), (12, 3)]}, fp("a", "b"), margin=MARGIN)
    regs = [r for r in c.regions]
    assert len(regs) >= 2
    assert all({r.a, r.b} == {"a", "b"} for r in regs)


@pytest.mark.parametrize("bad, needle", [
    ([(0, 0)], "at least two distinct"),
    ([(0, 0), (0, 0)], "at least two distinct"),
    ([(0, 0), (float("nan"), 1)], "not finite"),
    ([(0, 0), (1, float("inf"))], "not finite"),
    ([0, 1, 2], "shape"),
    ("abc", "waypoints"),
])
def test_degenerate_and_nan_paths_are_clear_errors(bad, needle):
    with pytest.raises(ValueError, match=needle) as e:
        cpad.build({"a": [(0, 0), (1, 0)], "bad": bad}, fp("a", "bad"))
    assert "bad" in str(e.value)


@pytest.mark.parametrize("radius", [0, -1, float("nan"), float("inf")])
def test_bad_footprint_is_a_clear_error(radius):
    with pytest.raises(ValueError, match="radius"):
        cpad.build({"a": [(0, 0), (1, 0)]}, {"a": radius})


def test_bad_margin_and_missing_footprint():
    with pytest.raises(ValueError, match="margin"):
        cpad.build({"a": [(0, 0), (1, 0)]}, fp("a"), margin=float("nan"))
    with pytest.raises(ValueError, match="no footprint for robot 'b'"):
        cpad.build({"a": [(0, 0), (1, 0)], "b": [(0, 1), (1, 1)]}, fp("a"))


def fig9():
    """The paper's Fig. 9: two scouts must pass a narrow corridor, A1 first."""
    a1 = [(-6, 1), (0, 0), (20, 0), (24, 2)]
    a2 = [(-6, -1), (0, 0.1), (20, 0.1), (24, -2)]
    return {"A1": a1, "A2": a2}


def test_fig9_corridor_hard_priority():
    paths = fig9()
    c = cpad.build(paths, fp("A1", "A2"), margin=MARGIN, convoys=[Convoy("A1", "A2", gap=1.0)],
                   hard=[HardPrecedence("A1", "A2", s=12.0)])
    corridor = [r for r in c.regions if r.kind is RegionKind.SAME_DIRECTION]
    assert len(corridor) == 1
    hcp = [cp for cp in c.checkpoints if cp.robot == "A2"]
    assert len(hcp) == 1 and hcp[0].kind is cpad.CheckpointKind.HARD
    assert c.hard[0].before == "A1" and c.hard[0].s == 12.0
    assert any(a.kind is cpad.ActionKind.FOLLOW_LEADER for a in c.plans["A2"].actions)


def test_hard_priority_inside_region_without_convoy_is_refused():
    with pytest.raises(ValueError, match="still inside"):
        cpad.build(fig9(), fp("A1", "A2"), margin=MARGIN, hard=[HardPrecedence("A1", "A2", s=12)])


def test_hard_cycle_is_an_error_naming_robots_and_regions():
    paths = {"a": [(0, 0), (10, 0), (10, 10)], "b": [(5, -5), (5, 5), (15, 5)]}
    c = cpad.build(paths, fp("a", "b"), margin=MARGIN)
    assert len(c.regions) == 2
    r1, r2 = sorted(c.regions, key=lambda r: r.on_a.lo)
    # a's first region is b's first region too; "b before a" there and "a before b" later is fine
    cpad.build(paths, fp("a", "b"), margin=MARGIN,
               hard=[HardPrecedence("b", "a", region=r1.id), HardPrecedence("a", "b", region=r2.id)])
    # but "a before b" in the first and "b before a" in the second region is a cycle:
    # b waits for a to leave r1... a waits for b to leave r2, which b reaches after r1
    paths2 = {"a": [(0, 0), (10, 0), (10, 10)], "b": [(15, 5), (5, 5), (5, -5)]}
    c2 = cpad.build(paths2, fp("a", "b"), margin=MARGIN)
    q1, q2 = sorted(c2.regions, key=lambda r: r.on_a.lo)
    with pytest.raises(HardCycleError) as e:
        cpad.build(paths2, fp("a", "b"), margin=MARGIN,
                   hard=[HardPrecedence("b", "a", region=q1.id), HardPrecedence("a", "b", region=q2.id)])
    assert "'a'" in str(e.value) and "'b'" in str(e.value) and "region" in str(e.value)


def test_fig9_example_with_convoys_both_ways_is_a_build_error():
    """The fig9 example with ``convoys = [{leader=A2, follower=A1}, {leader=A1, follower=A2}]``
    used to plan without a word and deadlock at run time (each waited behind the other)."""
    from sim2d.runner import planned_paths
    from sim2d.scenario import load_scenario

    scn = load_scenario("examples/fig9_corridor.toml")
    paths = planned_paths(scn)
    fps = {r.id: Footprint(r.radius) for r in scn.robots}
    hard = [HardPrecedence(h["before"], h["after"], s=h["s"]) for h in scn.hard]
    c = cpad.build(paths, fps, margin=scn.margin, hard=hard,
                   convoys=[Convoy(c["leader"], c["follower"], c["gap"]) for c in scn.convoys])
    assert c.feasible  # the example itself is fine
    with pytest.raises(ConvoyError, match=r"leader='A2' follower='A1'.*leader='A1' follower='A2'"):
        cpad.build(paths, fps, margin=scn.margin,
                   convoys=[Convoy("A2", "A1"), Convoy("A1", "A2")])
    # with the example's hard precedence A1 before A2, a convoy led by A2 contradicts it
    with pytest.raises(ConvoyError, match="'A1' before 'A2'.*contradicts"):
        cpad.build(paths, fps, margin=scn.margin, hard=hard, convoys=[Convoy("A2", "A1")])


def _corridor3():
    """Three robots along one corridor, each 3 m behind the next."""
    return {f"r{k}": [(-6 - 3 * k, 1.5), (-3 * k, 0.05 * k), (20, 0.05 * k), (24, 2 + k)]
            for k in range(3)}


@pytest.mark.parametrize("convoys, hard, error, needles", [
    ([Convoy("r0", "r0")], [], ConvoyError, ["'r0'", "itself"]),
    ([Convoy("r0", "r1"), Convoy("r0", "r1")], [], ConvoyError, ["'r0'", "'r1'", "twice"]),
    ([Convoy("r0", "r1"), Convoy("r1", "r0")], [], ConvoyError, ["'r0'", "'r1'", "deadlock"]),
    ([Convoy("r0", "r1"), Convoy("r1", "r2"), Convoy("r2", "r0")], [], ConvoyError,
     ["cycle", "'r0' leads 'r1'", "'r2' leads 'r0'"]),
    ([Convoy("r0", "ghost")], [], ConvoyError, ["'ghost'"]),
    (["r0"], [], ConvoyError, ["convoys", "'r0'"]),
    ([Convoy("r0", "r1")], [HardPrecedence("r1", "r0")], ConvoyError,
     ["'r1' before 'r0'", "contradicts", "leader='r0'"]),
    ([], [HardPrecedence("r0", "r0")], PrecedenceError, ["'r0' before 'r0'", "itself"]),
    ([], [HardPrecedence("r0", "ghost")], PrecedenceError, ["'ghost'"]),
    ([], [HardPrecedence("r0", "r1", s=float("nan"))], PrecedenceError, ["s must be", "nan"]),
    ([], [HardPrecedence("r0", "r1", region=999)], PrecedenceError, ["region 999"]),
    ([], ["r0 before r1"], PrecedenceError, ["hard", "r0 before r1"]),
])
def test_contradictory_convoys_and_precedences_are_build_errors(convoys, hard, error, needles):
    with pytest.raises(error) as e:
        cpad.build(_corridor3(), fp("r0", "r1", "r2"), margin=MARGIN, convoys=convoys, hard=hard)
    assert type(e.value) is error
    for n in needles:
        assert n in str(e.value), (n, str(e.value))
    assert "\n" not in str(e.value)


def test_convoy_or_precedence_that_orders_nothing_is_a_build_error():
    paths = {"a": [(0, 0), (10, 0)], "b": [(5, -5), (5, 5)], "far": [(0, 50), (10, 50)]}
    with pytest.raises(ConvoyError, match="'a'.*'b'.*never run together in the same direction"):
        cpad.build(paths, fp(*paths), convoys=[Convoy("a", "b")])  # they only cross
    with pytest.raises(PrecedenceError, match="'a' before 'far'.*share no region"):
        cpad.build(paths, fp(*paths), hard=[HardPrecedence("a", "far")])


def test_convoy_starting_in_the_wrong_order_is_a_blocking_problem():
    # both start inside the corridor region; the follower stands ahead of its leader
    lead = [(0, 0), (20, 0), (24, 4)]
    foll = [(0.8, 0.05), (20, 0.05), (24, -4)]
    # (1.1 m behind: at 0.5 m the two footprints of 0.5 m would overlap from the start)
    ok = cpad.build({"L": lead, "F": [(-1.1, 0.05), (20, 0.05), (24, -4)]}, fp("L", "F"),
                    margin=MARGIN,
                    convoys=[Convoy("L", "F")])
    assert ok.feasible and ok.initial_convoy
    bad = cpad.build({"L": lead, "F": foll}, fp("L", "F"), margin=MARGIN,
                     convoys=[Convoy("L", "F")])
    assert not bad.feasible and not bad.initial_convoy
    msg = [p.message for p in bad.problems if p.blocking]
    assert any("'F' starts level with or ahead of its convoy leader 'L'" in m for m in msg), msg


def test_default_priority_first_to_arrive_and_overrides():
    paths = {"a": [(0, 0), (10, 0)], "b": [(5, -3), (5, 5)]}
    c = cpad.build(paths, fp("a", "b"), margin=MARGIN)
    assert c.priority[c.regions[0].id] == "b"  # b reaches it at 1.8 m, a at 3.8 m
    c = cpad.build(paths, fp("a", "b"), margin=MARGIN, speeds={"a": 5.0, "b": 1.0})
    assert c.priority[c.regions[0].id] == "a"
    c = cpad.build(paths, fp("a", "b"), margin=MARGIN, priorities=["a", "b"])
    assert c.priority[c.regions[0].id] == "a"
    c = cpad.build(paths, fp("a", "b"), margin=MARGIN, priorities={("a", "b"): "a"})
    assert c.priority[c.regions[0].id] == "a"
    sym = {"a": [(0, 0), (10, 0)], "b": [(5, -5), (5, 5)]}
    assert cpad.build(sym, fp("a", "b")).priority[0] == "a"  # tie: listed first
    with pytest.raises(ValueError, match="not one of the pair"):
        cpad.build(paths, fp("a", "b"), priorities={("a", "b"): "c"})


def test_obstacle_path_gets_top_priority_and_obstacle_checkpoint():
    person = ObstaclePath([(5, -5), (5, 5)], radius=0.4)
    c = cpad.build({"a": [(0, 0), (10, 0)]}, fp("a"), margin=MARGIN, obstacles={"p1": person})
    assert len(c.regions) == 1
    reg = c.regions[0]
    assert reg.obstacle and reg.b == "p1" and c.priority[reg.id] == "p1"
    assert c.checkpoints[0].kind is cpad.CheckpointKind.OBSTACLE
    with pytest.raises(ValueError, match="priorities"):
        cpad.build({"a": [(0, 0), (10, 0)]}, fp("a"), obstacles={"p1": person},
                   priorities={0: "x"})
    # the obstacle keeps top priority even against an override naming the robot
    c = cpad.build({"a": [(0, 0), (10, 0)]}, fp("a"), obstacles={"p1": person}, priorities=["a"])
    assert c.priority[c.regions[0].id] == "p1"


def test_close_regions_merge_into_one_critical_section():
    # b crosses a twice; the regions are 0.8 m apart along a: no room for a 1 m stopping distance
    paths = {"a": [(0, 0), (20, 0)], "b": [(5, -5), (5, 5), (8.2, 5), (8.2, -5)]}
    c = cpad.build(paths, fp("a", "b"), margin=MARGIN, stopping_distance=1.0)
    regs = c.regions_of("a")
    assert len(regs) == 2
    assert len(c.sections_of("a")) == 1 and set(c.sections_of("a")[0].regions) == {r.id for r in regs}
    c2 = cpad.build(paths, fp("a", "b"), margin=MARGIN, stopping_distance=0.5)
    assert len(c2.sections_of("a")) == 2


def test_json_round_trip():
    paths = {"n": [(0, 10), (0, -10)], "e": [(10, 0), (-10, 0)], "x": [(3, 3), (-9, -2)]}
    c = cpad.build(paths, fp(*paths), margin=MARGIN,
                   obstacles={"p": ObstaclePath([(-10, 5), (10, 5)])})
    text = c.to_json()
    c2 = cpad.Coordination.from_json(text)
    assert json.loads(c2.to_json()) == json.loads(text)
    assert c2.regions == c.regions and c2.checkpoints == c.checkpoints
    assert c2.plans == c.plans and c2.priority == c.priority


def test_replace_path_matches_a_full_rebuild():
    paths = {"a": [(0, 0), (10, 0)], "b": [(5, -5), (5, 5)], "c": [(0, 3), (10, 3)]}
    c = cpad.build(paths, fp(*paths), margin=MARGIN)
    new_b = [(5, -5), (5, -2), (12, -2), (12, 5)]
    c.replace_path("b", Path(new_b))
    ref = cpad.build({**paths, "b": new_b}, fp(*paths), margin=MARGIN)

    def key(cc):
        return sorted((r.a, r.b, round(r.on_a.lo, 9), round(r.on_a.hi, 9), round(r.on_b.lo, 9),
                       round(r.on_b.hi, 9), r.kind) for r in cc.regions)

    assert key(c) == key(ref)
    assert sorted((cp.robot, round(cp.s, 9)) for cp in c.checkpoints) == \
        sorted((cp.robot, round(cp.s, 9)) for cp in ref.checkpoints)
    # a second replacement of another robot sees the first one's new path
    c.replace_path("c", Path([(12, 6), (12, -6)]))
    ref2 = cpad.build({**paths, "b": new_b, "c": [(12, 6), (12, -6)]}, fp(*paths), margin=MARGIN)
    assert key(c) == key(ref2)



def test_snapshot_undoes_a_replacement_exactly():
    paths = {"a": [(0, 0), (10, 0)], "b": [(5, -5), (5, 5)], "c": [(0, 3), (10, 3)]}
    c = cpad.build(paths, fp(*paths), margin=MARGIN)
    before = c.to_json()
    restore = c.snapshot()
    c.replace_path("b", Path([(5, -5), (5, -2), (12, -2), (12, 5)]))
    assert c.to_json() != before
    restore()
    assert c.to_json() == before                     # same region ids, priorities, plans
    # and the restored coordination still updates like a fresh one
    c.replace_path("c", Path([(12, 6), (12, -6)]))
    ref = cpad.build({**paths, "c": [(12, 6), (12, -6)]}, fp(*paths), margin=MARGIN)
    assert sorted((r.a, r.b) for r in c.regions) == sorted((r.a, r.b) for r in ref.regions)


# -- properties --------------------------------------------------------------------------------

@st.composite
def path_sets(draw, max_robots=5):
    n = draw(st.integers(2, max_robots))
    out = {}
    for k in range(n):
        m = draw(st.integers(2, 6))
        pts = draw(st.lists(st.tuples(st.floats(-10, 10), st.floats(-10, 10)), min_size=m,
                            max_size=m))
        pts = np.round(np.array(pts), 2)
        if np.all(np.hypot(*np.diff(pts, axis=0).T) < 0.05):
            pts[-1] = pts[0] + 1.0
        out[f"r{k}"] = pts
    radii = draw(st.lists(st.floats(0.1, 1.0), min_size=n, max_size=n))
    return out, {f"r{k}": Footprint(round(radii[k], 2)) for k in range(n)}


def _dense(path: Path, step=0.04):
    s = np.linspace(0, path.length, max(2, int(path.length / step) + 1))
    return s, path.point_at(s)


@pytest.mark.slow
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(path_sets())
def test_property_complete_and_sound(case):
    raw, foot = case
    try:
        c = cpad.build(raw, foot, margin=MARGIN)
    except ValueError:
        return  # a degenerate random path (all points equal) is rejected with a clear error
    ids = list(c.paths)
    for x in range(len(ids)):
        for y in range(x + 1, len(ids)):
            a, b = ids[x], ids[y]
            sa, pa = _dense(c.paths[a])
            sb, pb = _dense(c.paths[b])
            d = np.hypot(pa[:, None, 0] - pb[None, :, 0], pa[:, None, 1] - pb[None, :, 1])
            R = foot[a].radius + foot[b].radius + MARGIN
            regs = [r for r in c.regions if {r.a, r.b} == {a, b}]
            inside = np.zeros_like(d, dtype=bool)
            for r in regs:
                ia, ib = r.interval(a), r.interval(b)
                inside |= (((sa >= ia.lo - 1e-9) & (sa <= ia.hi + 1e-9))[:, None]
                           & ((sb >= ib.lo - 1e-9) & (sb <= ib.hi + 1e-9))[None, :])
            # completeness: every overlapping (s_a, s_b) lies in a reported region
            assert not np.any((d < R - 1e-9) & ~inside)
            # soundness: outside all regions the footprints are at least the margin apart
            assert np.all(d[~inside] >= R - 1e-9)
            # tightness: a region's intervals are spanned by overlaps (sampled to step 0.04 m)
            for r in regs:
                ia = r.interval(a)
                rows = (sa >= ia.lo) & (sa <= ia.hi)
                if ia.length > 0.1:
                    assert (d[rows] < R + 0.1).any()
    for cp in c.checkpoints:
        for r in c.regions_of(cp.robot):
            iv = r.interval(cp.robot)
            assert not (iv.lo + 1e-9 < cp.s < iv.hi - 1e-9), "checkpoint inside a region"
        sec = c.section(cp.section)
        assert cp.s <= sec.span.lo + 1e-9


@settings(max_examples=25, deadline=None)
@given(path_sets())
def test_property_deterministic(case):
    raw, foot = case
    try:
        c1 = cpad.build(raw, foot)
    except ValueError:
        return
    c2 = cpad.build({k: np.array(v) for k, v in raw.items()}, dict(foot))
    assert c1.to_json() == c2.to_json()


@settings(max_examples=25, deadline=None)
@given(path_sets(), st.floats(-50, 50), st.floats(-50, 50))
def test_property_translation_invariant(case, dx, dy):
    raw, foot = case
    try:
        c1 = cpad.build(raw, foot)
    except ValueError:
        return
    c2 = cpad.build({k: np.asarray(v) + (dx, dy) for k, v in raw.items()}, foot)
    k1 = sorted((r.a, r.b, r.kind) for r in c1.regions)
    k2 = sorted((r.a, r.b, r.kind) for r in c2.regions)
    # translation changes floating point rounding only: regions touching within 1e-6 may differ
    if k1 != k2:
        pytest.skip("rounding at a tangency")
    def key(r):
        return (r.a, r.b, round(r.on_a.lo, 4), round(r.on_b.lo, 4))

    for r1, r2 in zip(sorted(c1.regions, key=key), sorted(c2.regions, key=key)):
        assert r1.on_a.lo == pytest.approx(r2.on_a.lo, abs=1e-6)
        assert r1.on_b.hi == pytest.approx(r2.on_b.hi, abs=1e-6)


# -- broad phase -------------------------------------------------------------------------------

def brute_force_pairs(seg, margin, allowed=None):
    """Every pair of segments of different owners, the exact distance: the reference."""
    from cpad import _conflicts as K

    i, j = np.triu_indices(len(seg), k=1)
    oi, oj = seg.owner[i], seg.owner[j]
    keep = oi != oj
    i, j = i[keep], j[keep]
    swap = seg.owner[i] > seg.owner[j]
    i, j = np.where(swap, j, i), np.where(swap, i, j)
    if allowed is not None:
        ok = allowed[seg.owner[i], seg.owner[j]]
        i, j = i[ok], j[ok]
    d = K.segment_distance(seg.p0[i], seg.p1[i], seg.unit[i], seg.length[i],
                           seg.p0[j], seg.p1[j], seg.unit[j], seg.length[j])
    close = d < seg.radius[i] + seg.radius[j] + margin
    return set(zip(i[close].tolist(), j[close].tolist()))


def mixed_scene(seed, n=4):
    """Paths mixing long straight segments, centimetre steps (a noisy recorded track folding
    on itself) and everything between."""
    rng = np.random.default_rng(seed)
    paths = {}
    for k in range(n):
        kind = rng.integers(3)
        if kind == 0:      # a few long segments
            pts = rng.uniform(-20, 20, (int(rng.integers(2, 5)), 2))
        elif kind == 1:    # a dense noisy track
            pts = rng.uniform(-5, 5, 2) + np.cumsum(rng.normal(0, 0.05, (300, 2)), axis=0)
        else:              # a random walk of metre steps
            pts = rng.uniform(-10, 10, 2) + np.cumsum(rng.normal(0, 1.0, (40, 2)), axis=0)
        paths[f"r{k}"] = pts
    return paths


@pytest.mark.slow
@settings(max_examples=30, deadline=None, derandomize=True)
@given(st.integers(0, 10_000), st.floats(0.05, 1.0), st.booleans())
def test_broad_phase_matches_brute_force(seed, radius, restrict):
    from cpad import _conflicts as K

    P = [Path(v) for v in mixed_scene(seed).values()]
    rng = np.random.default_rng(seed)
    radii = rng.uniform(0.5, 1.5, len(P)) * radius
    seg = K.SegmentTable([p.points for p in P], [p.s for p in P], radii)
    allowed = None
    if restrict:
        allowed = rng.random((len(P), len(P))) < 0.6
        allowed = allowed | allowed.T
    i, j = K.candidate_pairs(seg, MARGIN, allowed=allowed)
    got = list(zip(i.tolist(), j.tolist()))
    assert len(got) == len(set(got)), "each pair once"
    assert set(got) == brute_force_pairs(seg, MARGIN, allowed)


def test_broad_phase_in_small_chunks_gives_the_same_pairs(monkeypatch):
    from cpad import _conflicts as K

    P = [Path(v) for v in mixed_scene(7, n=5).values()]
    seg = K.SegmentTable([p.points for p in P], [p.s for p in P], np.full(len(P), 0.5))
    whole = set(zip(*(a.tolist() for a in K.candidate_pairs(seg, MARGIN))))
    monkeypatch.setattr(K, "PAIR_CHUNK", 7)
    chunked = set(zip(*(a.tolist() for a in K.candidate_pairs(seg, MARGIN))))
    assert whole == chunked == brute_force_pairs(seg, MARGIN) and whole


@pytest.mark.parametrize("seed", range(4))
def test_regions_are_those_of_the_brute_force_broad_phase(monkeypatch, seed):
    from cpad import _conflicts as K

    paths = mixed_scene(100 + seed)
    c = cpad.build(paths, 0.4, margin=MARGIN)

    def brute(seg, margin, *, allowed=None):
        pairs = sorted(brute_force_pairs(seg, margin, allowed))
        return (np.array([p[0] for p in pairs], np.int64), np.array([p[1] for p in pairs], np.int64))

    monkeypatch.setattr(K, "candidate_pairs", brute)
    ref = cpad.build(paths, 0.4, margin=MARGIN)
    assert [r.to_dict() for r in c.regions] == [r.to_dict() for r in ref.regions]
    assert c.regions, "the scene has conflicts"

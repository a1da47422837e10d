"""The safety certificate (cpad.certificate): the failures of issue 24, each a regression, and
the mutation check: with each rule of the certifier switched off, some unsafe case passes."""

from __future__ import annotations

import dataclasses
import json

import pytest

import cpad
from cpad import Convoy, HardPrecedence
from cpad.certificate import RULES, CertificateError, certify
from cpad.coordination import CoordinationFormatError
from cpad.planning import FreeSpace, plan_fleet
from cpad.planning._timed_check import TimedPlanError
from cpad.types import CriticalSection, ProblemKind

CROSS = {"a": [(0, 0), (10, 0)], "b": [(5, -5), (5, 5)]}
APART = {"a": [(0, 0), (10, 0)], "b": [(20, 5), (20, -5)]}
README_TIMED = {"a": [(0, 0), (1, 0), (2, 0)], "b": [(1, -1), (1, -1), (1, -1), (1, 0), (1, 1)]}


def trailed():
    tp = cpad.from_timed_paths(README_TIMED, 0.3)
    assert tp.ok and tp.coordination.trails
    return tp.coordination


def test_every_way_of_making_a_coordination_is_certified():
    assert certify(cpad.build(CROSS, 0.5)).ok
    assert certify(trailed()).ok
    from cpad import verify

    assert cpad.certify is certify and verify.certify is certify


@pytest.mark.parametrize("plan", [{"a": [(0, 0), (1, 0), (3, 0), (4, 0)], "b": [(2, 0)]},
                                  {"a": [(0, 0), (1, 0), (2, 0), (3, 0)], "b": [(2, 0.1)]}])
def test_a_timed_plan_that_collides_in_itself_is_refused_naming_the_step(plan):
    for trail in (True, False):
        with pytest.raises(TimedPlanError, match=r"step 1 -> 2: robot") as e:
            cpad.from_timed_paths(plan, 0.3, trail=trail)
        assert "a" in e.value.robots and e.value.step == 1


def test_a_jump_over_a_free_cell_is_refused_on_both_routes():
    # (with trail=False such a plan was accepted and deadlocked)
    plan = {"a": [(0, 0), (2, 0), (3, 0)], "b": [(1, 3), (1, 2), (1, 1), (1, 0), (1, -1)]}
    for trail in (True, False):
        with pytest.raises(TimedPlanError, match="step 0 -> 1: robot 'a' jumps 2 m"):
            cpad.from_timed_paths(plan, 0.3, trail=trail)


def test_swap_and_vertex_conflicts_and_grid_jumps_are_refused():
    with pytest.raises(TimedPlanError, match="step 0 -> 1.*'a' and 'b' touch"):
        cpad.from_timed_paths({"a": [(0, 0), (1, 0)], "b": [(1, 0), (0, 0)]}, 0.3)
    with pytest.raises(cpad.InputError, match="both at"):
        cpad.from_timed_paths({"a": [(0, 0), (1, 0)], "b": [(2, 0), (1, 0)]}, 0.3)
    with pytest.raises(TimedPlanError, match="jumps from cell"):
        cpad.from_timed_paths({"a": [(0.5, 0.5), (2.5, 0.5)], "b": [(5.5, 5.5), (5.5, 6.5)]},
                              0.3, places={"a": [(0, 0), (2, 0)], "b": [(5, 5), (5, 6)]})
    # following at a right angle into the cell the other leaves is a plan, not a collision
    tp = cpad.from_timed_paths({"a": [(1, 0), (0, 0)], "b": [(1, 1), (1, 0)]}, 0.45,
                               margin=0.05, stopping_distance=0.25)
    assert tp.coordination is not None


@pytest.mark.parametrize("y", [0.65, 0.75])
def test_a_robot_parked_beside_a_passing_one_is_not_feasible_on_either_route(y):
    # 0.05-0.3 m inside the margin of a's path: the trail route used to call it feasible
    for trail in (True, False):
        tp = cpad.from_timed_paths({"a": [(0, 0), (1, 0), (2, 0), (3, 0)], "b": [(2, y)]},
                                   0.3, trail=trail)
        assert not tp.ok, (y, trail)


def test_a_document_with_a_raised_trail_bound_is_refused_naming_the_trail():
    d = trailed().to_dict()
    d["trails"][0]["bound"] = [cpad.Coordination.from_dict(d).paths["b"].length] * len(
        d["trails"][0]["bound"])
    with pytest.raises(CoordinationFormatError, match="trails: 'a' on .* 'b' on"):
        cpad.Coordination.from_dict(d)


def test_a_document_whose_path_was_edited_to_cross_is_refused():
    d = cpad.build(APART, 0.5).to_dict()
    d["robots"]["b"]["path"] = [[5, 5], [5, -5]]
    with pytest.raises(CoordinationFormatError, match=r"regions: 'a' on \[3.800, 6.200\] m"):
        cpad.Coordination.from_json(json.dumps(d))


def test_plan_fleet_refuses_a_given_path_through_an_obstacle():
    space = FreeSpace((0, 0, 20, 12), [[(8, 4), (12, 4), (12, 8), (8, 8)]])
    with pytest.raises(CertificateError, match=r"paths\['a'\].*touches an obstacle"):
        plan_fleet(space, {"a": (1, 6)}, {"a": (19, 6)}, 0.5, paths={"a": [(1, 6), (19, 6)]})
    ok = plan_fleet(space, {"a": (1, 6)}, {"a": (19, 6)}, 0.5,
                    paths={"a": [(1, 6), (5, 2), (15, 2), (19, 6)]})
    assert ok


def test_the_map_rule_on_grids_is_exact():
    import numpy as np
    from cpad.planning import CellMap

    m = CellMap(np.array([[True, True, True], [True, False, True], [True, True, True]]))
    c = cpad.build({"a": [(0.5, 0.5), (2.5, 0.5)]}, 0.45)
    assert certify(c, map=m).ok                       # 0.05 m clear of the blocked cell
    c = cpad.build({"a": [(0.5, 0.6), (2.5, 0.6)]}, 0.45)
    (x,) = certify(c, map=m).conflicts
    assert x.kind == "map" and x.robots == ("a",)


def test_an_uncertified_build_is_infeasible_with_a_problem_naming_it():
    c = cpad.build(CROSS, 0.5)
    c.regions = []
    c.forget_lookups()
    (x,) = certify(c).conflicts
    assert x.kind == "uncovered" and x.robots == ("a", "b") and x.where == (5.0, 0.0)
    p = x.to_problem()
    assert p.kind is ProblemKind.UNCERTIFIED and p.blocking


# -- the mutation check: each rule is necessary ------------------------------------------------
def _no_region():
    c = cpad.build(CROSS, 0.5)
    c.regions = []
    c.sections = {"a": [], "b": []}
    return c


def _section_too_short():
    c = cpad.build(CROSS, 0.5)
    sec = c.sections["a"][0]
    c.sections["a"] = [dataclasses.replace(sec, span=cpad.Interval(sec.span.lo + 1.0,
                                                                    sec.span.hi))]
    return c


def _hold_inside():
    c = cpad.build({"a": [(0, 0), (20, 0)], "b": [(5, -5), (5, 5)], "c": [(12, -5), (12, 5)]},
                   0.5)
    second = c.sections["a"][1]
    # a section listed first whose hold point lies inside a's second crossing: a would wait
    # there before owning that crossing
    extra = CriticalSection(99, "a", cpad.Interval(14.0, 15.0), (), second.span.lo + 0.5)
    c.sections["a"] = [extra, *c.sections["a"]]
    c.forget_lookups()
    return c


def _starts_unowned():
    c = cpad.build({"a": [(5, 0), (10, 0)], "b": [(5, -5), (5, 5)]}, 0.5)
    assert c.initial_owner
    c.initial_owner = {}
    return c


def _trail_raised():
    c = trailed()
    t = c.trails[0]
    c.trails = [dataclasses.replace(t, bound=tuple(c.paths[t.robot].length for _ in t.bound))]
    return c


def _follow_reversed():
    c = cpad.build({"L": [(0, 0), (20, 0), (24, 4)], "F": [(-1.1, 0.05), (20, 0.05), (24, -4)]},
                   0.5, convoys=[Convoy("L", "F")])
    assert c.feasible and c.initial_convoy
    c.convoys = [Convoy("F", "L")]   # the robot behind claims to lead: it drives into L
    return c


def _goal_unordered():
    c = cpad.build({"a": [(0, 0), (5, 0.3)], "b": [(5, -6), (5, 6)]}, 0.5)
    assert c.forced
    c.forced = []
    return c


def _cycle():
    return cpad.build({"a": [(0, 0), (10, 0)], "b": [(5, -5), (5, 5)]}, 0.5,
                      hard=[HardPrecedence("a", "b")])


def _cycled(c):
    (reg,) = c.regions
    c.hard = [HardPrecedence("a", "b", reg.id, reg.on_a.hi), HardPrecedence("b", "a", reg.id,
                                                                             reg.on_b.hi)]
    return c


def _through_obstacle():
    return cpad.build({"a": [(1, 6), (19, 6)]}, 0.5)


UNSAFE = {
    "conflicts": (_no_region, None),
    "sections": (_section_too_short, None),
    "holds": (_hold_inside, None),
    "starts": (_starts_unowned, None),
    "trails": (_trail_raised, None),
    "follow": (_follow_reversed, None),
    "liveness": (lambda: _cycled(_cycle()), None),
    "map": (_through_obstacle, FreeSpace((0, 0, 20, 12), [[(8, 4), (12, 4), (12, 8), (8, 8)]])),
}


def test_the_mutation_table_names_every_rule():
    assert set(UNSAFE) == RULES


@pytest.mark.parametrize("rule", sorted(RULES))
def test_each_rule_is_necessary(rule):
    make, m = UNSAFE[rule]
    c = make()
    cert = certify(c, map=m)
    assert not cert.ok, rule
    assert certify(make(), map=m, skip=frozenset({rule})).ok, (
        rule, [x.message for x in certify(make(), map=m, skip=frozenset({rule})).conflicts])


def test_a_parked_goal_without_its_order_is_not_live():
    c = _goal_unordered()
    assert [x.kind for x in certify(c).conflicts] == ["goal"]


def test_unknown_rules_are_refused():
    with pytest.raises(cpad.InputError, match="unknown rules"):
        certify(cpad.build(CROSS, 0.5), skip=frozenset({"nope"}))


def test_a_run_time_change_is_certified_whole():
    c = cpad.build({**CROSS, "far": [(0, 50), (10, 50)]}, 0.5)
    assert c.feasible
    c.regions, c.priority = [], {}   # a gap between a and b that a later change must not hide
    c.sections.update(a=[], b=[])
    c.forget_lookups()
    c.replace_path("far", [(0, 60), (10, 60)])
    assert not c.feasible
    assert any(p.kind is ProblemKind.UNCERTIFIED and set(p.robots) == {"a", "b"}
               for p in c.problems)
    c.add_obstacles({"o": cpad.ObstaclePath([(-5, 30), (15, 30)], 0.5)})
    assert not c.feasible

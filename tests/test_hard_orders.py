"""Hard precedences that the paths' starts and goals contradict: each is a blocking problem
naming both robots, the region and why (never accepted silently, never dropped)."""

from __future__ import annotations

import pytest

import cpad
from cpad import Convoy, Footprint, HardPrecedence, ProblemKind

MARGIN = 0.2


def fp(*ids):
    return {i: Footprint(0.5) for i in ids}


def blocking(c):
    return [p for p in c.problems if p.blocking]


# ``b`` starts 0.3 m below ``a``'s path, inside their crossing region (b owns it from the start)
STARTS_INSIDE = {"a": [(0, 0), (10, 0)], "b": [(5, -0.3), (5, 6)]}
# ``a``'s goal lies inside the crossing region (it parks there: ``b`` must pass first)
PARKS_INSIDE = {"a": [(0, 0), (5, 0.3)], "b": [(5, -6), (5, 6)]}
# a convoy lined up from the start on one corridor, ``F`` 1.1 m behind ``L`` (closer, their
# footprints of 0.5 m would overlap from the start)
LINED_UP = {"L": [(0, 0), (20, 0), (24, 4)], "F": [(-1.1, 0.05), (20, 0.05), (24, -4)]}


def test_precedence_against_a_robot_starting_in_the_region_is_blocking():
    c0 = cpad.build(STARTS_INSIDE, fp("a", "b"), margin=MARGIN)
    (reg,) = c0.regions
    assert c0.feasible and c0.initial_owner == {reg.id: "b"}
    # b before a agrees with the start: still feasible, nothing blocking
    ok = cpad.build(STARTS_INSIDE, fp("a", "b"), margin=MARGIN, hard=[HardPrecedence("b", "a")])
    assert ok.feasible and not blocking(ok)
    # a before b cannot be kept: b is in the region before a gets there
    for hard in ([HardPrecedence("a", "b")], [HardPrecedence("a", "b", region=reg.id)],
                 [HardPrecedence("a", "b", s=9.0)]):
        c = cpad.build(STARTS_INSIDE, fp("a", "b"), margin=MARGIN, hard=hard)
        assert not c.feasible
        (p,) = blocking(c)
        assert p.kind is ProblemKind.HARD_CYCLE and p.robots == ("a", "b")
        assert p.region == reg.id and p.where == pytest.approx((5.0, -0.3))
        assert (f"hard precedence 'a' before 'b' in region {reg.id} cannot be kept: 'b' starts "
                "inside the region (holds it from the start)") in p.message
        # kept on record, not dropped; both robots are told to replan
        assert [(h.before, h.after, h.region) for h in c.hard] == [("a", "b", reg.id)]
        for r in ("a", "b"):
            assert any(x.kind is cpad.ActionKind.REQUEST_REPLAN and x.detail == p.message
                       for x in c.plans[r].actions)


def test_the_same_precedence_given_twice_is_one_problem():
    c = cpad.build(STARTS_INSIDE, fp("a", "b"), margin=MARGIN,
                   hard=[HardPrecedence("a", "b"), HardPrecedence("a", "b", region=0)])
    assert len(blocking(c)) == 1 and len(c.hard) == 2


def test_precedence_against_a_goal_parked_in_the_region_is_blocking():
    c0 = cpad.build(PARKS_INSIDE, fp("a", "b"), margin=MARGIN)
    (reg,) = c0.regions
    assert c0.feasible and [(f.before, f.after) for f in c0.forced] == [("b", "a")]
    ok = cpad.build(PARKS_INSIDE, fp("a", "b"), margin=MARGIN, hard=[HardPrecedence("b", "a")])
    assert ok.feasible and not blocking(ok)
    # a (which parks there for good) before b: b could never pass
    c = cpad.build(PARKS_INSIDE, fp("a", "b"), margin=MARGIN, hard=[HardPrecedence("a", "b")])
    assert not c.feasible and c.hard and not c.forced
    (p,) = blocking(c)
    assert p.kind is ProblemKind.HARD_CYCLE and set(p.robots) == {"a", "b"}
    assert p.region == reg.id
    assert f"'a' before 'b' (region {reg.id}: a hard precedence given)" in p.message
    assert f"'b' before 'a' (region {reg.id}: 'a' parks there)" in p.message


def test_precedence_both_contradict_start_and_goal():
    # b starts in the region and a parks in it: "a before b" contradicts both, each said once
    paths = {"a": [(0, 0), (5, 0.3)], "b": [(5, 0.0), (5, 6)]}
    c = cpad.build(paths, fp("a", "b"), margin=MARGIN, hard=[HardPrecedence("a", "b")])
    msgs = sorted(p.message for p in blocking(c))
    assert len(msgs) == 2, msgs
    assert "'b' starts inside the region" in msgs[1] and "'a' parks there" in msgs[0]


def test_precedence_letting_a_lined_up_follower_in_only_after_its_leader_is_blocking():
    conv = [Convoy("L", "F")]
    c0 = cpad.build(LINED_UP, fp("L", "F"), margin=MARGIN, convoys=conv)
    (reg,) = c0.regions
    assert c0.feasible and c0.initial_convoy == {reg.id: "F"}
    # an s inside the region orders the entries only: F is lined up behind L, kept
    ok = cpad.build(LINED_UP, fp("L", "F"), margin=MARGIN, convoys=conv,
                    hard=[HardPrecedence("L", "F", s=5.0)])
    assert ok.feasible and not blocking(ok)
    # s unset: F may enter only once L has left, but F is inside from the start
    c = cpad.build(LINED_UP, fp("L", "F"), margin=MARGIN, convoys=conv,
                   hard=[HardPrecedence("L", "F")])
    assert not c.feasible
    (p,) = blocking(c)
    assert p.kind is ProblemKind.HARD_CYCLE and p.robots == ("L", "F") and p.region == reg.id
    assert "'F' starts inside it behind its convoy leader 'L'" in p.message
    assert "only once 'L' has left" in p.message


def test_blocking_problem_survives_json():
    c = cpad.build(STARTS_INSIDE, fp("a", "b"), margin=MARGIN, hard=[HardPrecedence("a", "b")])
    back = cpad.Coordination.from_json(c.to_json())
    assert not back.feasible and [p.message for p in blocking(back)] == [
        p.message for p in blocking(c)]


SCENARIO = """
format = 1
name = "hard_against_start"
duration = 60.0
[world]
bounds = [0.0, 0.0, 30.0, 30.0]
[coordination]
margin = 0.25
HARD
[[robots]]
id = "a"
waypoints = [[2, 10], [20, 10]]
[[robots]]
id = "b"
waypoints = [[11, 9.7], [11, 25]]
"""


@pytest.mark.parametrize("hard, code", [
    ('hard = [{before = "a", after = "b"}]', 3),
    ('hard = [{before = "b", after = "a"}]', 0),
    ("", 0),
])
def test_cpad_plan_names_the_problem(tmp_path, capsys, hard, code):
    pytest.importorskip("pymunk")
    from sim2d.cli import main

    scn = tmp_path / "s.toml"
    scn.write_text(SCENARIO.replace("HARD", hard))
    assert main(["plan", str(scn)]) == code
    out = capsys.readouterr().out
    if code:
        line = next(x for x in out.splitlines() if x.strip().startswith("BLOCKING"))
        assert "hard_cycle" in line and "'a' before 'b' in region" in line
        assert "'b' starts inside the region" in line
    else:
        assert "BLOCKING" not in out

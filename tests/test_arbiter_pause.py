"""An operator's pause (Arbiter.pause / resume): the paused robot is granted nothing, stops
outside every region (or at its next hold point), gives back grants it will not reach, and the
others go on; in a simulated run, pauses at any moment keep the safety contract."""

import pytest

import cpad
from cpad.runtime import Arbiter, RobotReport


def _cross():
    # a along x, b along y: one crossing region around (5, 0); hold points at s = 3.3
    return cpad.build({"a": [(0, 0), (10, 0)], "b": [(5, -5), (5, 5)]}, 0.5)


def test_paused_robot_at_its_hold_point_is_not_granted_and_the_other_goes():
    arb = Arbiter(_cross())
    arb.pause("a")     # a has priority (listed first) and stands at its hold point
    d = arb.update(0.0, [RobotReport("a", 3.3, 0.0, "holding"), RobotReport("b", 3.3, 0.0, "holding")])
    assert d["a"].limit == pytest.approx(3.3) and d["a"].reason == "paused"
    assert d["b"].limit == pytest.approx(10.0)          # b is granted the crossing
    assert arb.state("a").owned == frozenset()
    arb.resume("a")
    d = arb.update(0.1, [RobotReport("a", 3.3, 0.0, "holding"), RobotReport("b", 5.0, 1.0, "moving")])
    assert d["a"].limit == pytest.approx(3.3) and d["a"].reason.startswith("owned by b")
    assert [e.kind for e in arb.events].count("pause") == 1
    assert [e.kind for e in arb.events].count("resume") == 1


def test_paused_robot_inside_a_region_drives_out_of_it():
    arb = Arbiter(_cross())
    arb.update(0.0, [RobotReport("b", 3.3, 0.0, "holding"), RobotReport("a", 0.0, 0.0, "holding")])
    assert arb.state("b").owned            # b granted first (a far away)
    arb.pause("b")
    d = arb.update(0.1, [RobotReport("b", 4.5, 1.0, "moving"), RobotReport("a", 0.0, 0.0, "holding")])
    lo, hi = arb.interval(next(iter(arb.state("b").owned)), "b")
    assert lo < 4.5 < hi
    assert d["b"].limit == pytest.approx(hi) and d["b"].reason == "paused"


def test_paused_robot_gives_back_a_grant_it_will_not_reach():
    c = _cross()
    arb = Arbiter(c)
    arb.update(0.0, [RobotReport("b", 2.8, 1.0, "moving"), RobotReport("a", 0.0, 0.0, "holding")])
    assert arb.state("b").granted          # granted within its look-ahead, before the region
    arb.pause("b")
    d = arb.update(0.1, [RobotReport("b", 2.8, 1.0, "moving"), RobotReport("a", 0.0, 0.0, "holding")])
    assert arb.state("b").granted == frozenset() and arb.state("b").owned == frozenset()
    assert d["b"].limit <= c.sections_of("b")[0].hold_s + 1e-9
    assert arb.paused == {"b"}


def test_pause_of_an_unknown_robot_is_refused():
    arb = Arbiter(_cross())
    with pytest.raises(cpad.InputError, match="unknown robot 'zz'"):
        arb.pause("zz")
    with pytest.raises(cpad.InputError, match="unknown robot"):
        arb.resume("zz")


@pytest.mark.parametrize("when", [(2.0, 9.0), (8.0, 14.0), (11.0, 11.5)])
def test_pauses_in_a_run_keep_the_safety_contract(when):
    """four_way: every robot paused at once, then let go; nobody is ever inside a region with
    another, nobody touches, everybody arrives, and each paused robot stood still outside every
    region of its path."""
    from sim2d.runner import run_scenario

    t_pause, t_resume = when
    stood = {}

    def setup(run):
        def hook(run):
            arb = run.arbiter
            if abs(run.t - t_pause) < 1e-6:
                for r in run.controllers:
                    arb.pause(r)
            if abs(run.t - t_resume) < 1e-6:
                for r in run.controllers:
                    arb.resume(r)
            if arb.paused and run.t > t_pause + 3.0:    # stopped by now
                for r in arb.paused:
                    st = arb.state(r)
                    stood[r] = st.speed
                    assert not any(arb.inside(r, k) for k in st.owned)
        run.hooks.append(hook)

    out = run_scenario("examples/four_way.toml", setup=setup).outcome
    assert out.collisions == 0 and out.region_violations == 0 and not out.deadlock
    assert out.all_arrived
    if t_resume - t_pause > 3.0:
        assert stood and all(v < 1e-3 for v in stood.values())

"""The task model: constructors, the scenario's [[tasks]] format both ways, and bad input that
names the task, the field and the value."""

from __future__ import annotations

import math

import pytest

import cpad
from cpad.tasks import Errand, Task, TaskError, load_tasks, patrol, pick_and_drop, visit


def test_constructors_build_the_errands_in_order():
    t = visit("t1", [(12, 4), (30, 18)], service=[1.0, 2.0], release=3.0, deadline=90.0)
    assert t.points == [(12.0, 4.0), (30.0, 18.0)] and t.service == 3.0 and t.kind == "visit"
    p = pick_and_drop("t2", (0, 0), (5, 5), pick_service=4.0)
    assert [e.kind for e in p.errands] == ["pick", "drop"] and p.errands[0].service == 4.0
    q = patrol("t3", [(0, 0), (10, 0), (10, 10)], laps=2)
    assert q.points == [(0, 0), (10, 0), (10, 10)] * 2 + [(0, 0)]


@pytest.mark.parametrize("task", [
    visit("v", [(1, 2)], service=2.5, release=1.0, deadline=10.0, priority=3),
    pick_and_drop("pd", (0, 0), (3.5, -2), pick_service=1.0, drop_service=2.0),
    patrol("p", [(0, 0), (4, 0)], laps=3, service=0.5),
    Task("s", (Errand((1, 1), 2.0, "view", 1.5), Errand((3, 1), 2.0, "view", -0.5)),
         kind="survey", area=((0, 0), (4, 0), (4, 4))),
])
def test_dict_round_trip(task):
    d = task.to_dict()
    assert Task.from_dict(d) == task
    import json
    assert Task.from_dict(json.loads(json.dumps(d))) == task  # JSON-ready


def test_from_dict_short_forms():
    t = Task.from_dict({"id": "t1", "errands": [[12, 4], [30, 18]], "service": 2.0})
    assert [e.service for e in t.errands] == [2.0, 2.0] and t.release == 0.0
    p = Task.from_dict({"id": "p", "kind": "patrol", "errands": [[0, 0], [1, 0]], "laps": 2})
    assert p == patrol("p", [(0, 0), (1, 0)], laps=2)


@pytest.mark.parametrize("d, words", [
    ({"id": "x", "errands": [[0, math.nan]]}, ["'x'", "errands[0][1]", "nan"]),
    ({"id": "x", "errands": [[0, 0]], "release": math.nan}, ["'x'", "release", "nan"]),
    ({"id": "x", "errands": [[0, 0]], "release": -1}, ["'x'", "release", "-1"]),
    ({"id": "x", "errands": [[0, 0]], "deadline": -2.0}, ["'x'", "deadline", "-2"]),
    ({"id": "x", "errands": []}, ["'x'", "errands"]),
    ({"id": "x"}, ["'x'", "errands missing"]),
    ({"id": "", "errands": [[0, 0]]}, ["id", "''"]),
    ({"errands": [[0, 0]]}, ["id", "None"]),
    ({"id": "x", "errands": [[0, 0]], "kind": "fly"}, ["'x'", "kind", "'fly'"]),
    ({"id": "x", "errands": [[0, 0]], "colour": "red"}, ["'x'", "colour"]),
    ({"id": "x", "errands": [{"point": [0, 0], "service": -1}]}, ["errands[0].service", "-1"]),
    ({"id": "x", "errands": [{"where": [0, 0]}]}, ["errands[0]", "where"]),
    ({"id": "x", "errands": [[0, 0, 0]]}, ["errands[0]", "[0, 0, 0]"]),
    ({"id": "x", "errands": [[0, 0]], "priority": "high"}, ["priority", "'high'"]),
    ({"id": "x", "kind": "pick_and_drop", "errands": [[0, 0]]}, ["pick_and_drop", "2 errands"]),
    ({"id": "x", "kind": "patrol", "errands": [[0, 0], [1, 0]], "laps": 0}, ["laps", "0"]),
    ({"id": "x", "kind": "survey", "area": [[0, 0], [1, 0], [1, 1]]}, ["'x'", "sensor"]),
    ({"id": "x", "kind": "survey", "area": [[0, 0], [1, 0]], "sensor": {"range": 2}},
     ["'x'", "area"]),
    ({"id": "x", "kind": "survey", "area": [[0, 0], [9, 0], [9, 9]], "sensor": {"range": -2}},
     ["sensor.range", "-2"]),
    ("t1", ["table", "'t1'"]),
])
def test_bad_entries_name_the_field(d, words):
    with pytest.raises(TaskError) as e:
        Task.from_dict(d)
    assert isinstance(e.value, cpad.InputError)
    for w in words:
        assert w in str(e.value), (w, str(e.value))


def test_load_tasks_splits_a_survey_and_refuses_duplicates():
    items = [{"id": "s", "kind": "survey", "area": [[0, 0], [20, 0], [20, 10], [0, 10]],
              "sensor": {"range": 4.0}, "robots": 3, "service": 1.0},
             {"id": "t", "errands": [[1, 1]]}]
    ts = load_tasks(items)
    assert [t.id for t in ts] == ["s.0", "s.1", "s.2", "t"]
    assert all(t.kind == "survey" and t.area is not None for t in ts[:3])
    assert all(e.service == 1.0 and e.kind == "view" for t in ts[:3] for e in t.errands)
    with pytest.raises(TaskError, match="'t' appears twice"):
        load_tasks(items + [{"id": "t", "errands": [[2, 2]]}])

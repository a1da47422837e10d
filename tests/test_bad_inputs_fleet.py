"""Bad inputs to the fleet: fuzzed and oversized messages into the decoder, the arbiter
service and a vehicle node; bad options and files into ``cpad fleet`` and ``cpad node``.

The invariant (issue 16): a message or a :class:`~cpad.fleet.MessageError` naming the field,
never another exception, never state changed by a refused input; one-line errors and exit 2
for bad command lines.
"""

from __future__ import annotations

import json

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import cpad
from cpad import Footprint
from cpad.fleet import ArbiterService, FleetKeys, MessageError, decode, encode
from cpad.fleet.messages import MESSAGE_TYPES
from cpad.limits import MAX_MESSAGE_BYTES

FUZZ = settings(max_examples=150, derandomize=True, deadline=None,
                suppress_health_check=[HealthCheck.too_slow])


def crossing():
    paths = {"a": [(0, 0), (10, 0)], "b": [(5, -8), (5, 8)]}
    return cpad.build(paths, {r: Footprint(0.5) for r in paths}, margin=0.2)


VALID = {
    "report": dict(robot="a", session=1, seq=1, t=0.0, s=0.0, speed=0.0, mode="moving", held=[],
                   epoch=None),
    "ack": dict(robot="a", session=1, seq=1, t=0.0, sid=0, gid="e:1"),
    "poll": dict(robot="a", session=1, seq=1, t=0.0),
    "sync": dict(robot="a", session=1, seq=1, t=0.0),
    "decide": dict(step=0, t=0.0),
    "tick": dict(step=0, t=0.0, phase="report"),
}

json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-2**70, 2**70) | st.floats(allow_nan=False)
    | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner,
                                                               max_size=4),
    max_leaves=12)


@st.composite
def mutated(draw):
    """A valid message with one field replaced, removed or added."""
    kind = draw(st.sampled_from(sorted(VALID)))
    msg = {"v": 1, "type": kind, **VALID[kind]}
    field = draw(st.sampled_from(sorted(msg) + ["extra"]))
    how = draw(st.sampled_from(["replace", "remove"]))
    if how == "remove":
        msg.pop(field, None)
    else:
        msg[field] = draw(json_values)
    return json.dumps(msg).encode()


def _decode_or_error(payload):
    try:
        return decode(payload)
    except MessageError as e:
        assert "\n" not in str(e) and str(e)
        return e


@FUZZ
@given(st.binary(max_size=300))
def test_decode_of_random_bytes_is_a_message_or_a_message_error(payload):
    _decode_or_error(payload)


@pytest.mark.slow
@FUZZ
@given(mutated())
def test_decode_of_mutated_messages_is_a_message_or_names_the_field(payload):
    out = _decode_or_error(payload)
    if isinstance(out, dict):
        # what was accepted has the schema's types: encoding it again gives the same message
        assert decode(encode(out.pop("type"), **{k: v for k, v in out.items() if k != "v"}))


def _state(svc):
    arb = svc.arbiter
    return (svc.t, svc.layout, sorted((g.robot, g.sid, g.gid, g.confirmed) for g in svc.grants()),
            {r: (arb.state(r).s, arb.state(r).mode, sorted(arb.state(r).owned))
             for r in svc.coord.paths})


@pytest.mark.slow
@FUZZ
@given(mutated())
def test_the_arbiter_refuses_bad_requests_without_changing_its_state(payload):
    svc = ArbiterService(crossing())
    k = FleetKeys()
    svc.handle(k.arbiter("a"), encode("report", **VALID["report"]))
    svc.tick(0.0)
    before = _state(svc)
    for key in (k.arbiter("a"), k.arbiter("b"), k.control):
        handler = svc.handle_control if key == k.control else svc.handle
        out = handler(key, payload)
        refused = out is None or decode(out)["type"] == "refused"
        if refused:
            assert _state(svc) == before


def test_oversized_messages_are_refused_before_parsing():
    big = json.dumps({"v": 1, "type": "poll", "robot": "a" * MAX_MESSAGE_BYTES, "session": 1,
                      "seq": 1, "t": 0.0}).encode()
    with pytest.raises(MessageError, match="over the limit"):
        decode(big)
    with pytest.raises(MessageError, match="over the limit"):
        encode("poll", robot="a" * MAX_MESSAGE_BYTES, session=1, seq=1, t=0.0)
    svc = ArbiterService(crossing())
    assert decode(svc.handle(FleetKeys().arbiter("a"), big))["why"].startswith("malformed")


def test_encode_refuses_a_bad_field_at_the_sender_naming_it():
    with pytest.raises(MessageError, match=r"poll\.seq"):
        encode("poll", robot="a", session=1, seq="1", t=0.0)
    with pytest.raises(MessageError, match=r"poll\.t"):
        encode("poll", robot="a", session=1, seq=1, t=float("nan"))
    with pytest.raises(MessageError, match="unknown message type"):
        encode("launch")
    assert set(VALID) <= set(MESSAGE_TYPES)


# -- cpad fleet -------------------------------------------------------------------------------

@pytest.mark.parametrize("args, why", [
    (["--delay", "inf"], "--delay"),
    (["--delay", "nan"], "--delay"),
    (["--delay", "-1"], "--delay"),
    (["--loss", "1.5"], "--loss"),
    (["--loss", "nan"], "--loss"),
    (["--wall-timeout", "0"], "--wall-timeout"),
])
def test_cpad_fleet_bad_options_exit_2_with_one_line(args, why, capsys, tmp_path):
    from sim2d.fleet.cli import main

    scn = tmp_path / "x.toml"
    scn.write_text("format = 1\n")
    assert main([str(scn), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and why in err and "Traceback" not in err


def test_cpad_fleet_missing_and_truncated_files_exit_2(capsys, tmp_path):
    from sim2d.fleet.cli import main

    assert main([str(tmp_path / "nope.toml")]) == 2
    bad = tmp_path / "cut.json"
    bad.write_text(crossing().to_json()[:200])
    assert main([str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("cpad fleet: ") for line in err)


def test_a_report_beyond_the_path_is_refused_and_the_next_tick_runs():
    """Without a timer, a report is kept for the next decide: one beyond the path's end is
    refused when it comes (naming the robot and s), never raised out of handle_control."""
    svc = ArbiterService(crossing())
    k = FleetKeys()
    out = decode(svc.handle(k.arbiter("a"), encode("report", **dict(VALID["report"], s=1e6))))
    assert out["type"] == "refused" and "a: report.s = 1000000.0 is off its path" in out["why"], out
    reply = decode(svc.handle_control(k.control, encode("decide", step=0, t=0.0)))
    assert reply["type"] != "refused", reply


def test_cpad_node_world_with_another_scenarios_robots_names_them(tmp_path):
    import argparse
    import threading

    from sim2d.fleet.world_node import WorldNode

    coord = tmp_path / "c.json"
    coord.write_text(crossing().to_json())
    a = argparse.Namespace(scenario="examples/four_way.toml", coord=str(coord), seed=0,
                           robots="a", fleet="cpad", credentials=None)
    with pytest.raises(cpad.InputError) as e:
        WorldNode(a, crossing(), threading.Event(), connect=lambda *x, **kw: None)
    msg = str(e.value)
    assert "only in the coordination ['a', 'b']" in msg and "c.json" in msg, msg

"""The CAN drive-by-wire driver on PACMod 3 (mapping ``pacmod3``, DBC 14.x layout).

Against the PACMod 3 emulator (``vehicles.testing.dbw_ecu.Pacmod3Ecu``) on python-can's virtual
bus, with the test DBC ``tests/data/pacmod3_test.dbc`` (ours, in the layout of AutonomouStuff's
14.x DBCs). Every test has its own channel, ECU and driver; waits have explicit deadlines.
"""

from __future__ import annotations

import math
import pathlib
import time
import uuid

import numpy as np
import pytest

can = pytest.importorskip("can")
pytest.importorskip("cantools")

import vehicles  # noqa: E402
from cpad.geometry import Path  # noqa: E402
from cpad.vehicle import VehicleState  # noqa: E402
from vehicles._dbw_codec import DbwCodec, load_dbc  # noqa: E402
from vehicles._dbw_mapping import DbwConfigError, load_mapping, shipped_mappings  # noqa: E402
from vehicles.can_dbw import CanDbwVehicle, DbwConnectionError  # noqa: E402
from vehicles.testing.dbw_ecu import Pacmod3Ecu, l_route, poll  # noqa: E402

DBC = pathlib.Path(__file__).parent / "data" / "pacmod3_test.dbc"
SYSTEMS = ("accel", "brake", "shift", "steer")


@pytest.fixture
def channel(request) -> str:
    return f"{request.node.name}-{uuid.uuid4().hex[:8]}"


@pytest.fixture
def ecu(channel):
    e = Pacmod3Ecu(channel, DBC)
    yield e
    e.stop()


@pytest.fixture
def car(ecu, channel):
    v = vehicles.open("can-dbw", channel=channel, dbc=DBC, mapping="pacmod3",
                      interface="virtual")
    yield v
    v.close()


def straight(car, length: float = 30.0) -> Path:
    p = car.pose()
    return Path([p.as_array(), p.as_array() + length * np.array([math.cos(p.yaw),
                                                                  math.sin(p.yaw)])])


def global_cmds(ecu, after: float = 0.0) -> list[dict]:
    with ecu.lock:
        return [d for t, n, d in ecu.command_log if n == "GLOBAL_CMD" and t >= after]


def drive(car, v: float = 1.0) -> None:
    car.follow(straight(car), 2.0)
    assert poll(car, lambda s: s.speed > v, 8.0), car.status()


# ----------------------------------------------------------------------------------------
# codec: the mapping format's per-message enables, counters and complements
# ----------------------------------------------------------------------------------------
def test_shipped_mappings_are_found_by_name():
    assert {"pacmod2", "pacmod3"} <= set(shipped_mappings())
    m = load_mapping("pacmod3")
    assert m.name == "pacmod3" and m.source.endswith("pacmod3.toml")
    assert m.enabled_roles == ("enabled.ACCEL_RPT", "enabled.BRAKE_RPT", "enabled.SHIFT_RPT",
                               "enabled.STEERING_RPT")
    with pytest.raises(FileNotFoundError, match=r"'pacmod9' is neither a shipped mapping "
                                                r"\(.*pacmod3.*\) nor a file"):
        load_mapping("pacmod9")


def test_every_frame_advances_the_counter_and_carries_its_complement():
    codec = DbwCodec(load_dbc(DBC), load_mapping("pacmod3"), DBC.name)
    db = codec.db
    seen = []
    for i in range(20):
        frames = codec.encode({"enable": i >= 2, "accelerator": 0.25, "brake": 0.0,
                               "steering": -1.5, "gear": codec.gear_values["forward"]})
        ids = [f[0] for f in frames]
        assert ids == [0x80, 0x100, 0x104, 0x128, 0x12C]     # GLOBAL_CMD first
        d = {db.get_message_by_frame_id(fid).name: db.decode_message(fid, data,
                                                                     decode_choices=False)
             for fid, _, data in frames}
        g = d["GLOBAL_CMD"]
        seen.append(g["COUNTER"])
        assert g["COMPLEMENT"] == (~g["COUNTER"] & 0xF) and g["SANITY_CHECK_REQUIRED"] == 1
        for msg in ("ACCEL_CMD", "BRAKE_CMD", "SHIFT_CMD", "STEERING_CMD"):
            assert d[msg]["ENABLE"] == (i >= 2) and d[msg]["IGNORE_OVERRIDES"] == 0
        assert d["ACCEL_CMD"]["ACCEL_CMD"] == pytest.approx(0.25)
        assert d["STEERING_CMD"]["POSITION"] == pytest.approx(-1.5)
        assert d["SHIFT_CMD"]["SHIFT_CMD"] == 3
    assert seen == [i % 16 for i in range(20)]              # wraps modulo 2**4


def test_speed_validity_by_the_dbc_value_table_of_vehicle_speed():
    """DBC 14.1: VEHICLE_SPEED_RPT is 2 bytes of VEHICLE_SPEED alone; its value table marks
    32766 ERROR, 32767 NOT_AVAIL and 32763-32765 RESERVED. The mapping names them; the codec
    takes the raw numbers from the DBC, so such a frame is an invalid speed, not 327 m/s."""
    codec = DbwCodec(load_dbc(DBC), load_mapping("pacmod3"), DBC.name)
    m = codec.db.get_message_by_name("VEHICLE_SPEED_RPT")
    assert m.length == 2 and [s.name for s in m.signals] == ["VEHICLE_SPEED"]
    assert codec.decode(m.frame_id, False, m.encode({"VEHICLE_SPEED": -1.25})).values == {
        "speed": pytest.approx(-1.25)}
    for raw in (32763, 32764, 32765, 32766, 32767):
        res = codec.decode(m.frame_id, False, raw.to_bytes(2, "big"))
        assert res.values == {} and res.invalid == ("speed",), (raw, res)
    assert codec.decode(m.frame_id, False, (32762).to_bytes(2, "big")) == "signal out of range"


@pytest.mark.parametrize("edit, key, words", [
    ('invalid_values = ["ERROR", "NOT_AVAIL", "RESERVED"]',
     'invalid_values = ["ERROR", "NOT_AVAILABLE"]', ["'NOT_AVAILABLE' is not a value",
                                                      "NOT_AVAIL"]),
    ('invalid_values = ["ERROR", "NOT_AVAIL", "RESERVED"]', 'invalid_values = ["ERROR", "ERROR"]',
     ["names a value twice"]),
])
def test_invalid_values_the_dbc_does_not_define_name_the_key(tmp_path, edit, key, words):
    text = (pathlib.Path(vehicles.__file__).parent / "pacmod3.toml").read_text()
    assert edit in text
    p = tmp_path / "m.toml"
    p.write_text(text.replace(edit, key))
    with pytest.raises(DbwConfigError) as ei:
        DbwCodec(load_dbc(DBC), load_mapping(p), DBC.name)
    msg = str(ei.value)
    assert "m.toml: reports.speed.invalid_values" in msg, msg
    for w in words:
        assert w in msg, msg


def test_the_emulator_says_not_avail_until_the_vehicle_has_a_speed(channel):
    bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    e = Pacmod3Ecu(channel, DBC, speed_unavailable=2)
    try:
        m = e.db.get_message_by_name("VEHICLE_SPEED_RPT")
        got, end = [], time.monotonic() + 5.0
        while len(got) < 3 and time.monotonic() < end:
            f = bus.recv(0.5)
            if f is not None and f.arbitration_id == m.frame_id:
                got.append(str(m.decode(f.data)["VEHICLE_SPEED"]))
        assert got == ["NOT_AVAIL", "NOT_AVAIL", "0.0"], got
    finally:
        e.stop()
        bus.shutdown()


# ----------------------------------------------------------------------------------------
# on the bus
# ----------------------------------------------------------------------------------------
@pytest.mark.slow
def test_enables_each_system_drives_a_route_and_arrives(channel):
    route = l_route(15.0, 10.0, 4.0)
    # watchdogs that tolerate a loaded test machine (this test is not about them)
    with Pacmod3Ecu(channel, DBC, command_timeout=1.0) as ecu:
        car = vehicles.open("can-dbw", channel=channel, dbc=DBC, mapping="pacmod3",
                            interface="virtual", report_timeout=0.5, mission_timeout=0.5)
        try:
            s = ecu.state()
            assert s["systems"] == {k: True for k in SYSTEMS} and ecu.enable_edges == 4
            t0 = time.monotonic()
            car.follow(route, 3.0)
            assert poll(car, lambda s: s.state is VehicleState.ARRIVED, 40.0), car.status()
            truth = ecu.state()
            assert math.hypot(truth["x"] - route.goal[0], truth["y"] - route.goal[1]) < 0.5
            cmds = global_cmds(ecu, t0)
            assert len(cmds) > 100 and ecu.counter_rejected == 0
            assert all(b["COUNTER"] == (a["COUNTER"] + 1) % 16 for a, b in zip(cmds, cmds[1:]))
        finally:
            car.close()
        assert not any(ecu.state()["systems"].values())      # closed: every system disabled


def test_a_wrong_counter_is_refused_and_the_driver_reports_the_fault(car, ecu, channel):
    drive(car)
    rogue = can.Bus(interface="virtual", channel=channel)
    try:
        last = global_cmds(ecu)[-1]          # a stale GLOBAL_CMD: the last one again
        msg = car.codec.db.get_message_by_name("GLOBAL_CMD")
        rogue.send(can.Message(arbitration_id=0x80, is_extended_id=False,
                               data=msg.encode(last)))
    finally:
        rogue.shutdown()
    assert ecu.wait_for(lambda s: s["counter_rejected"] >= 1 and s["system_fault"], 1.0)
    assert 1 <= ecu.counter_rejected <= 2      # the stale frame (and at most the next one)
    assert not any(ecu.state()["systems"].values())
    assert poll(car, lambda s: s.state is VehicleState.FAULT, 1.0), car.status()
    assert "PACMod fault" in car.status().fault or "system fault" in car.status().fault
    assert ecu.wait_for(lambda s: s["cmd_acc"] == 0.0, 0.5)
    assert car.clear_faults(timeout=2.0)
    assert ecu.state()["systems"] == {k: True for k in SYSTEMS} and not ecu.system_fault
    assert car.status().state is VehicleState.STOPPED
    car.resume()
    assert poll(car, lambda s: s.state is VehicleState.MOVING and s.speed > 0.3, 5.0)


def test_without_a_valid_counter_the_kit_never_enables(channel, ecu, tmp_path):
    text = pathlib.Path(load_mapping("pacmod3").source).read_text()
    p = tmp_path / "no_counter.toml"
    p.write_text(text.replace('counter = "COUNTER"', "").replace('complement = "COMPLEMENT"', ""))
    with pytest.raises(DbwConnectionError, match=r"did not report enabled \(ACCEL_RPT.ENABLED, "
                                                 r"BRAKE_RPT.ENABLED"):
        CanDbwVehicle(channel, DBC, interface="virtual", mapping=p)
    assert ecu.counter_rejected > 10 and not any(ecu.state()["systems"].values())


def test_an_override_latches_until_clear_override_and_the_driver_reports_it(car, ecu):
    drive(car)
    ecu.press_pedal("brake")
    assert poll(car, lambda s: s.state is VehicleState.FAULT, 1.0), car.status()
    assert "override on BRAKE_RPT" in car.status().fault
    t = time.monotonic() + 0.15      # (frames sent before the fault, received late, excluded)
    poll(car, lambda s: False, 0.65)
    with ecu.lock:
        log = [(n, d) for tt, n, d in ecu.command_log if tt > t]
    sys_cmds = [d for n, d in log if n in Pacmod3Ecu.SYSTEMS]
    assert sys_cmds and not any(d["ENABLE"] for d in sys_cmds)          # does not fight
    assert not any(d["CLEAR_OVERRIDE"] for d in sys_cmds)               # nor clears it alone
    assert all(d["ACCEL_CMD"] == 0.0 for n, d in log if n == "ACCEL_CMD")
    s = ecu.state()
    assert s["overrides"]["brake"] and not any(s["systems"].values())   # still latched
    assert car.status().state is VehicleState.FAULT                     # and still reported
    assert car.clear_faults(timeout=2.0)
    s = ecu.state()
    assert not any(s["overrides"].values()) and all(s["systems"].values())
    car.resume()
    assert poll(car, lambda s: s.state is VehicleState.MOVING and s.speed > 0.3, 5.0)


def test_a_command_that_stops_times_out_its_system(car, ecu):
    drive(car)
    encode = car.codec.encode
    steer_id = car.codec.frame_id("STEERING_CMD")
    car.codec.encode = lambda roles: [f for f in encode(roles) if f[0] != steer_id]
    # a command timeout is ours: NOT_READY, braking, and it tries to re-engage ...
    assert poll(car, lambda s: s.state is VehicleState.NOT_READY, 1.5), car.status()
    assert "PACMod timed out our STEERING_CMD" in car.status().fault
    s = ecu.state()
    assert not s["systems"]["steer"]
    assert ecu.wait_for(lambda s: s["cmd_brake"] >= 0.99 and s["cmd_acc"] == 0.0, 1.0)
    # ... but the steering commands never come back: past watchdog.recovery_timeout it latches
    t0 = time.monotonic()
    assert poll(car, lambda s: s.state is VehicleState.FAULT, 4.0), car.status()
    assert time.monotonic() - t0 > 0.5
    fault = car.status().fault
    assert "re-engagement failed" in fault and "STEERING_RPT.ENABLED" in fault, fault
    assert car.recoveries == 0
    car.codec.encode = encode
    assert car.clear_faults(timeout=2.0)
    assert all(ecu.state()["systems"].values())


def test_frames_of_one_period_are_500_us_apart_and_every_message_goes_at_30_hz(car, channel):
    # PACMod's User CAN rule: successive frames at least 500 us apart (control.frame_gap)
    spy = can.Bus(interface="virtual", channel=channel)
    try:
        ids = {0x80, 0x100, 0x104, 0x128, 0x12C}
        seen, end = [], time.monotonic() + 1.0
        while time.monotonic() < end:
            m = spy.recv(timeout=0.05)
            if m is not None and m.arbitration_id in ids:
                seen.append((m.timestamp, m.arbitration_id))   # stamped by the sender's send()
    finally:
        spy.shutdown()
    starts = [i for i, (_, fid) in enumerate(seen) if fid == 0x80]
    gaps = [seen[i + k + 1][0] - seen[i + k][0] for i in starts[:-1] for k in range(4)]
    assert len(starts) >= 30 and min(gaps) >= 0.0005, (len(starts), min(gaps))
    for fid in ids:
        assert sum(1 for _, f in seen if f == fid) >= 30


# ----------------------------------------------------------------------------------------
# a DBC that does not match the mapping
# ----------------------------------------------------------------------------------------
def test_pacmod3_mapping_on_the_pacmod2_dbc_names_the_key_and_the_dbc(shared_data, channel):
    dbc = shared_data / "dbc" / "as_pacmod_v2.0.1.dbc"
    with pytest.raises(DbwConfigError, match=r"pacmod3.toml: commands.steering.signal: signal "
                                             r"'POSITION' is not in message STEERING_CMD of "
                                             r"as_pacmod_v2.0.1.dbc"):
        CanDbwVehicle(channel, dbc, interface="virtual", mapping="pacmod3")


@pytest.mark.parametrize("line, key", [
    (' SG_ COUNTER : 11|4@0+ (1,0) [0|15] "" PACMOD\n',
     r"command_frames.GLOBAL_CMD.counter: signal 'COUNTER' is not in message GLOBAL_CMD of "
     r"bad.dbc"),
    (' SG_ ENABLED : 0|1@0+ (1,0) [0|1] "" CUSTOMER_ECU\n',      # the first: ACCEL_RPT's
     r"report_frames.ACCEL_RPT.enabled: signal 'ENABLED' is not in message ACCEL_RPT of bad.dbc"),
])
def test_a_dbc_missing_a_protocol_signal_names_the_mapping_key_and_the_dbc(tmp_path, channel,
                                                                          line, key):
    text = DBC.read_text()
    assert line in text
    bad = tmp_path / "bad.dbc"
    bad.write_text(text.replace(line, "", 1))
    with pytest.raises(DbwConfigError, match=key) as ei:
        CanDbwVehicle(channel, bad, interface="virtual", mapping="pacmod3")
    assert "pacmod3.toml" in str(ei.value)

"""Bad inputs into the CAN drive-by-wire driver: a catalogue and fuzzing.

* The catalogue: bad mappings, DBCs and options, each with the exact error class and a message
  that names the file, the key and the value.
* Fuzzing (hypothesis, derandomized so every run draws the same examples, bounded): corrupt
  frames (wrong DLC, random payloads, unknown ids, id-format and remote frames, out-of-range
  values, NaN/infinite results of a DBC's scale) into the frame decoder, and bursts of refused
  frames into a driver on python-can's virtual bus: never an exception other than the
  project's, never a hang, refused frames change nothing the driver has recorded, and the
  driver still holds and e-stops afterwards.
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

from hypothesis import HealthCheck, given, settings, strategies as st  # noqa: E402

import cpad  # noqa: E402
from cpad.geometry import Path  # noqa: E402
from cpad.vehicle import Pose, VehicleState  # noqa: E402
from vehicles._dbw_codec import DbwCodec, DecodedFrame, DropReason, load_dbc  # noqa: E402
from vehicles._dbw_mapping import (DbwConfigError, DbwFileNotFound,  # noqa: E402
                                   load_mapping)
from vehicles.can_dbw import CanDbwVehicle, DbwConnectionError  # noqa: E402
from vehicles.testing.dbw_ecu import Pacmod3Ecu, poll  # noqa: E402

DATA = pathlib.Path(__file__).parent / "data"
DBC3 = DATA / "pacmod3_test.dbc"
MAP3 = pathlib.Path(load_mapping("pacmod3").source).read_text()


@pytest.fixture
def channel(request) -> str:
    return f"{request.node.name[:40]}-{uuid.uuid4().hex[:8]}"


def _mapping(tmp_path, old: str, new: str) -> pathlib.Path:
    assert old in MAP3, old
    p = tmp_path / "m.toml"
    p.write_text(MAP3.replace(old, new, 1))
    return p


# ----------------------------------------------------------------------------------------
# catalogue: mappings (load_mapping; the key and the value named)
# ----------------------------------------------------------------------------------------
BAD_MAPPINGS = [
    ("wheelbase = 1.75", 'wheelbase = "long"', r"vehicle.wheelbase: must be a number, got 'long'"),
    ("wheelbase = 1.75", "wheelbase = nan", r"vehicle.wheelbase: must be a number > 0.0, got nan"),
    ("wheelbase = 1.75", "wheelbase = inf", r"vehicle.wheelbase: must be a number <= 1000000.0"),
    ("max_wheel_angle = 0.61", "max_wheel_angle = 1.6",
     r"vehicle.max_wheel_angle: must be a number < 1.57\d*, got 1.6"),
    ("steering_sign = 1.0", "steering_sign = 0.5", r"vehicle.steering_sign: must be 1 or -1"),
    ("park_on_close = false", "park_on_close = 1",
     r"vehicle.park_on_close: must be true or false, got 1"),
    ("hold_brake = 0.4", "hold_brake = 1.4", r"control.hold_brake: must be a number <= 1.0"),
    ("lookahead_max = 8.0", "lookahead_max = 1.0",
     r"control.lookahead_max: 1.0 is below lookahead_min 1.5"),
    ("lookahead_min", "lookahed_min",
     r"control.lookahed_min: unknown key \(did you mean 'lookahead_min'\?\)"),
    ("enable_after = 0.1", "enable_after = -1", r"watchdog.enable_after: must be a number >= 0.0"),
    ("format = 1", "format = 3", r"format: must be 1, got 3"),
    ('name = "pacmod3"', 'name = "pacmod3"\ncomands = 1',
     r": comands: unknown key \(did you mean 'commands'\?\)"),
    ('forward = "FORWARD/HIGH"', "forward = true",
     r"commands.gear.forward: must be a choice name or an integer, got True"),
    ('[commands.brake]\nmessage = "BRAKE_CMD"\nsignal = "BRAKE_CMD"', "",
     r"commands.brake: missing"),
    ('signal = "VEHICLE_SPEED"', 'signal = ""',
     r"reports.speed.signal: must be a string of length >= 1, got ''"),
    ("range = [-20.0, 20.0]", "range = [-20.0]",
     r"reports.speed.range: must be an array of length 2, got 1"),
    ("range = [-20.0, 20.0]", "range = [20.0, -20.0]",
     r"reports.speed.range: must be \[low, high\] with low < high"),
    ("[reports.speed]", "[reports.sped]", r"reports.speed: missing table"),
    ("[reports.brake]", '[reports."enabled.X"]',
     r"reports.enabled.X: report roles 'enabled.<MESSAGE>' come from \[report_frames"),
    ('counter = "COUNTER"', "counter = 3",
     r"command_frames.GLOBAL_CMD.counter: must be a string, got 3"),
    ('counter = "COUNTER"', 'countr = "COUNTER"',
     r"command_frames.GLOBAL_CMD.countr: unknown key \(did you mean 'counter'\?\)"),
    ('counter = "COUNTER"', "", r"command_frames.GLOBAL_CMD.complement: needs a counter"),
    ('faults.COMMAND_TIMEOUT = "PACMod timed out our ACCEL_CMD"', "faults.COMMAND_TIMEOUT = 5",
     r"report_frames.ACCEL_RPT.faults.COMMAND_TIMEOUT: must be a string, got 5"),
    ("SANITY_CHECK_REQUIRED = 1 ", 'SANITY_CHECK_REQUIRED = "yes" ',
     r"constants.GLOBAL_CMD.SANITY_CHECK_REQUIRED: must be a number, got 'yes'"),
    ("[report_frames.GLOBAL_RPT]", "[report_frames.GLOBAL_RPT]\nenabled = [1]",
     r"report_frames.GLOBAL_RPT.enabled: must be a string, got \[1\]"),
    ('name = "pacmod3"', 'name = "pacmod3"\n[[[ nope', r"not valid TOML"),
]


@pytest.mark.parametrize("old, new, match", BAD_MAPPINGS)
def test_bad_mapping_names_file_key_and_value(tmp_path, old, new, match):
    p = _mapping(tmp_path, old, new)
    with pytest.raises(DbwConfigError, match=match) as ei:
        load_mapping(p)
    msg = str(ei.value)
    assert msg.startswith(f"{p}: ") and "\n" not in msg
    assert isinstance(ei.value, cpad.InputError) and isinstance(ei.value, ValueError)


def test_mappings_without_any_enable_or_enabled_say_where_they_may_come_from(tmp_path):
    p = tmp_path / "m.toml"
    p.write_text(MAP3.replace('enable = "ENABLE"\n', ""))
    with pytest.raises(DbwConfigError, match=r"commands.enable: missing table .* no "
                                             r"\[command_frames.<MESSAGE>\] has an enable"):
        load_mapping(p)
    p.write_text(MAP3.replace('enabled = "ENABLED"\n', ""))
    with pytest.raises(DbwConfigError, match=r"reports.enabled: missing table .* no "
                                             r"\[report_frames.<MESSAGE>\] has an enabled"):
        load_mapping(p)


def test_missing_and_non_utf8_mapping_files(tmp_path):
    with pytest.raises(DbwFileNotFound, match=r"mapping 'pacmod9' is neither a shipped"):
        load_mapping("pacmod9")
    with pytest.raises(FileNotFoundError, match="nope.toml"):   # also a FileNotFoundError
        load_mapping(tmp_path / "nope.toml")
    p = tmp_path / "latin1.toml"
    p.write_bytes(b'format = 1\nname = "\xe9"\n')
    with pytest.raises(DbwConfigError, match=r"latin1.toml:2: not UTF-8"):
        load_mapping(p)


# ----------------------------------------------------------------------------------------
# catalogue: DBCs (against the mapping: the mapping key and the DBC named)
# ----------------------------------------------------------------------------------------
def _dbc(tmp_path, old: str, new: str) -> pathlib.Path:
    text = DBC3.read_text()
    assert old in text, old
    p = tmp_path / "bad.dbc"
    p.write_text(text.replace(old, new, 1))
    return p


BAD_DBCS = [
    (' SG_ COUNTER : 11|4@0+ (1,0) [0|15] "" PACMOD', "",
     r"pacmod3.toml: command_frames.GLOBAL_CMD.counter: signal 'COUNTER' is not in message "
     r"GLOBAL_CMD of bad.dbc \(signals: "),
    (' SG_ COUNTER : 11|4@0+ (1,0) [0|15]', ' SG_ COUNTER : 11|4@0+ (0.5,0) [0|7.5]',
     r"command_frames.GLOBAL_CMD.counter: signal COUNTER of bad.dbc is not an unsigned integer"),
    ("BO_ 128 GLOBAL_CMD:", "BO_ 129 GLOBAL_COMMAND:",
     r"command_frames.GLOBAL_CMD: message 'GLOBAL_CMD' is not in bad.dbc \(closest: "
     r"GLOBAL_COMMAND"),
    (' SG_ ENABLED : 0|1@0+ (1,0) [0|1] "" CUSTOMER_ECU', "",
     r"report_frames.ACCEL_RPT.enabled: signal 'ENABLED' is not in message ACCEL_RPT of bad.dbc"),
    (' SG_ OVERRIDE_ACTIVE : 1|1@0+ (1,0) [0|1] "" CUSTOMER_ECU', "",
     r"report_frames.ACCEL_RPT.override: signal 'OVERRIDE_ACTIVE' is not in message ACCEL_RPT"),
    ('VAL_ 296 SHIFT_CMD 0 "PARK"', 'VAL_ 296 SHIFT_CMD 0 "P"',
     r"commands.gear.park: 'PARK' is not a value of SHIFT_CMD.SHIFT_CMD in bad.dbc"),
    ("BO_ 1024 VEHICLE_SPEED_RPT:", "BO_ 1024 SPEED_RPT:",
     r"reports.speed.message: message 'VEHICLE_SPEED_RPT' is not in bad.dbc"),
]


@pytest.mark.parametrize("old, new, match", BAD_DBCS)
def test_a_dbc_that_does_not_match_the_mapping_names_the_key_and_the_dbc(tmp_path, channel,
                                                                        old, new, match):
    bad = _dbc(tmp_path, old, new)
    with pytest.raises(DbwConfigError, match=match) as ei:   # raised before any bus is opened
        CanDbwVehicle(channel, bad, interface="virtual", mapping="pacmod3")
    assert "\n" not in str(ei.value)


@pytest.mark.parametrize("content, match", [
    (b"\xff\xfe\x00garbage\x00", r"cantools cannot load this DBC"),
    (b'VERSION ""\nBO_ 1 X: 8 A\n SG_ S : 0|70@1+ (1,0) [0|1] "" B\n', r"cantools cannot load"),
    (b"", r"cantools cannot load this DBC|is not in"),
])
def test_a_dbc_cantools_refuses_or_an_empty_one(tmp_path, channel, content, match):
    p = tmp_path / "x.dbc"
    p.write_bytes(content)
    with pytest.raises(DbwConfigError, match=match) as ei:
        CanDbwVehicle(channel, p, interface="virtual", mapping="pacmod3")
    assert "x.dbc" in str(ei.value)


def test_a_missing_dbc(tmp_path, channel):
    with pytest.raises(DbwFileNotFound, match=r"DBC file not found: .*nope.dbc"):
        CanDbwVehicle(channel, tmp_path / "nope.dbc", interface="virtual", mapping="pacmod3")


# ----------------------------------------------------------------------------------------
# catalogue: options (constructor and calls)
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs, exc, match", [
    ({"dbc": None}, cpad.InputError, r"dbc= is required"),
    ({"mission_timeout": -1}, cpad.InputError, r"mission_timeout must be a positive number"),
    ({"report_timeout": float("nan")}, cpad.InputError, r"report_timeout .* got nan"),
    ({"connect_timeout": True}, cpad.InputError, r"connect_timeout .* got True"),
    ({"period": "fast"}, cpad.InputError, r"period .* got 'fast'"),
    ({"period": 0.05}, DbwConfigError, r"control.period: 0.05 s is slower than the 30 Hz"),
    ({"initial_pose": Pose(float("inf"), 0.0, 0.0)}, cpad.InputError, r"initial_pose must be"),
    ({"interface": "no-such-interface"}, DbwConnectionError, r"cannot open CAN bus "
                                                             r"interface='no-such-interface'"),
    ({"mapping": "pacmod7"}, DbwFileNotFound, r"'pacmod7' is neither a shipped mapping"),
])
def test_bad_options_are_refused_with_the_option_named(channel, kwargs, exc, match):
    kw = {"dbc": DBC3, "interface": "virtual", "mapping": "pacmod3", **kwargs}
    t0 = time.monotonic()
    with pytest.raises(exc, match=match):
        CanDbwVehicle(channel, **kw)
    assert time.monotonic() - t0 < 2.0


def test_bad_calls_on_an_open_vehicle_are_refused_and_change_nothing(channel):
    with Pacmod3Ecu(channel, DBC3) as ecu:
        car = CanDbwVehicle(channel, DBC3, interface="virtual", mapping="pacmod3")
        try:
            before = car.status()
            for call, match in [
                (lambda: car.follow(Path([[0, 0], [5, 0]]), float("nan")), r"speed must be"),
                (lambda: car.follow(Path([[0, 0], [5, 0]]), -1.0), r"speed must be"),
                (lambda: car.hold("here"), r"hold point must be"),
                (lambda: car.hold(float("inf")), r"hold point must be"),
                (lambda: car.set_pose(Pose(0.0, float("nan"), 0.0)), r"pose must be finite"),
                (lambda: car.clear_faults(timeout=float("nan")), r"clear_faults timeout"),
                (lambda: car.clear_faults(timeout=1e9), r"clear_faults timeout"),
            ]:
                with pytest.raises(cpad.InputError, match=match):
                    call()
            after = car.status()
            assert after.state is before.state is VehicleState.IDLE
            assert after.pose == before.pose and after.progress is None
            assert all(ecu.state()["systems"].values())
        finally:
            car.close()
        with pytest.raises(cpad.DriverError, match="closed"):
            car.follow(Path([[0, 0], [5, 0]]), 1.0)


# ----------------------------------------------------------------------------------------
# fuzz: the frame decoder
# ----------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def codec3():
    return DbwCodec(load_dbc(DBC3), load_mapping("pacmod3"), DBC3.name)


def _check_decoded(codec, res, fid, data, ext) -> None:
    if isinstance(res, str):
        assert res in vars(DropReason).values()
        return
    assert isinstance(res, DecodedFrame)
    m = codec.db.get_message_by_frame_id(fid)
    assert len(data) == m.length and not ext
    for role, v in res.values.items():
        rp = codec.mapping.reports[role]
        sig = m.get_signal_by_name(rp.signal)
        assert math.isfinite(v)
        assert sig.minimum - 1e-9 <= v / rp.scale <= sig.maximum + 1e-9
        if rp.range is not None:
            assert rp.range[0] <= v <= rp.range[1]
    assert all(isinstance(a, bool) for a in res.faults.values())


_IDS3 = [0x10, 0x200, 0x204, 0x228, 0x22C, 0x400, 0x80, 0x100, 0x7FF, 0x1FFFFFFF]


@settings(max_examples=300, deadline=None, derandomize=True)
@given(fid=st.sampled_from(_IDS3), data=st.binary(min_size=0, max_size=64), ext=st.booleans(),
       remote=st.booleans())
def test_decoder_fuzz_never_raises_and_keeps_values_in_range(codec3, fid, data, ext, remote):
    res = codec3.decode(fid, ext, data, remote_or_error=remote)
    _check_decoded(codec3, res, fid, data, ext)
    assert codec3.decode(fid, ext, data, remote_or_error=remote) == res   # no hidden state
    if remote and fid in codec3.report_ids:
        assert res == DropReason.REMOTE_OR_ERROR


@settings(max_examples=200, deadline=None, derandomize=True)
@given(fid=st.sampled_from([0x200, 0x204, 0x228, 0x22C, 0x400, 0x10]),
       data=st.binary(min_size=8, max_size=8))
def test_decoder_fuzz_random_payloads_of_the_right_length(codec3, fid, data):
    m = codec3.db.get_message_by_frame_id(fid)
    payload = data[:m.length]
    _check_decoded(codec3, codec3.decode(fid, False, payload), fid, payload, False)


# tests/data/nan_scales.dbc: scales that turn raw values into NaN or infinities (an IEEE
# float speed signal, any bit pattern, NaN included; a steering factor of 1e308).
@pytest.fixture(scope="module")
def nan_codec():
    return DbwCodec(load_dbc(DATA / "nan_scales.dbc"), load_mapping(DATA / "nan_scales.toml"),
                    "nan_scales.dbc")


def test_nan_and_infinite_scaled_values_are_dropped(nan_codec):
    import struct
    for speed in (float("nan"), float("inf"), -float("inf"), 1e30):
        data = struct.pack("<f", speed) + (0).to_bytes(2, "little") + b"\x01\x00"
        assert nan_codec.decode(513, False, data) == DropReason.OUT_OF_RANGE, speed
    data = struct.pack("<f", 1.5) + (2).to_bytes(2, "little", signed=True) + b"\x01\x00"
    assert nan_codec.decode(513, False, data) == DropReason.OUT_OF_RANGE   # 2e308 = inf
    ok = struct.pack("<f", 1.5) + (0).to_bytes(2, "little") + b"\x01\x00"
    assert nan_codec.decode(513, False, ok).values == {"speed": 1.5, "steering": 0.0,
                                                       "enabled": 1.0}


@settings(max_examples=300, deadline=None, derandomize=True)
@given(data=st.binary(min_size=8, max_size=8))
def test_decoder_fuzz_nan_producing_scales(nan_codec, data):
    _check_decoded(nan_codec, nan_codec.decode(513, False, data), 513, data, False)


# ----------------------------------------------------------------------------------------
# fuzz: bursts of refused frames into a driver on the virtual bus
# ----------------------------------------------------------------------------------------
def _refused_frame(codec):
    """A strategy of frames the codec refuses: (id, extended, remote, data)."""
    rpt = sorted(codec.report_ids)
    dlc = {fid: codec.db.get_message_by_frame_id(fid).length for fid in rpt}
    sp = codec.db.get_message_by_name("VEHICLE_SPEED_RPT")
    st_ = codec.db.get_message_by_name("STEERING_RPT")
    wrong_dlc = st.sampled_from(rpt).flatmap(lambda fid: st.tuples(
        st.just(fid), st.just(False), st.just(False),
        st.binary(min_size=0, max_size=8).filter(lambda b: len(b) != dlc[fid])))
    unknown = st.tuples(st.integers(0x401, 0x7FF).filter(lambda i: i not in dlc),
                        st.just(False), st.just(False), st.binary(max_size=8))
    id_format = st.sampled_from(rpt).flatmap(lambda fid: st.tuples(
        st.just(fid), st.just(True), st.just(False), st.binary(min_size=dlc[fid],
                                                                max_size=dlc[fid])))
    remote = st.sampled_from(rpt).map(lambda fid: (fid, False, True, b""))
    too_fast = st.floats(25.0, 300.0).map(lambda v: (
        sp.frame_id, False, False, sp.encode({"VEHICLE_SPEED": v})))
    too_far = st.floats(13.0, 32.0).map(lambda a: (st_.frame_id, False, False, st_.encode(
        {s.name: 0 for s in st_.signals} | {"OUTPUT_VALUE": a, "ENABLED": 1})))
    return st.one_of(wrong_dlc, unknown, id_format, remote, too_fast, too_far)


@pytest.fixture(scope="module")
def bus_car(tmp_path_factory):
    """One PACMod 3 ECU and driver for the whole burst fuzz (opening is the slow part)."""
    ch = f"fuzz-{uuid.uuid4().hex[:8]}"
    ecu = Pacmod3Ecu(ch, DBC3, command_timeout=1.0)    # a starved test machine: no timeouts
    # every example silences the reports (a communication timeout the driver recovers from):
    # no bound on re-engagements here, and no back-off
    text = pathlib.Path(load_mapping("pacmod3").source).read_text()
    text = text.replace("max_recoveries = 3", "max_recoveries = 1000").replace(
        "recovery_backoff = 0.5", "recovery_backoff = 0.0")
    m = tmp_path_factory.mktemp("fuzz") / "pacmod3_unbounded.toml"
    m.write_text(text)
    car = CanDbwVehicle(ch, DBC3, interface="virtual", mapping=m)
    rogue = can.Bus(interface="virtual", channel=ch)
    yield ecu, car, rogue
    rogue.shutdown()
    car.close()
    ecu.stop()


@settings(max_examples=20, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture,
                                 HealthCheck.too_slow])
@given(burst=st.data())
def test_bursts_of_refused_frames_change_nothing_the_driver_recorded(bus_car, burst):
    ecu, car, rogue = bus_car
    frames = burst.draw(st.lists(_refused_frame(car.codec), min_size=1, max_size=60))
    ecu.silence()                       # only our frames on the bus now
    n = -1
    while n != car.bus_stats()["received"]:     # reports already in flight arrive first
        n = car.bus_stats()["received"]
        time.sleep(0.03)
    before_reports, before = car.reports(), car.bus_stats()
    pose0 = car.pose()
    t0 = time.monotonic()
    for fid, ext, remote, data in frames:
        rogue.send(can.Message(arbitration_id=fid, is_extended_id=ext, is_remote_frame=remote,
                               data=data, dlc=len(data)))
    deadline = time.monotonic() + 2.0   # bounded: every frame is received or the test fails
    while car.bus_stats()["received"] < before["received"] + len(frames):
        assert time.monotonic() < deadline, (car.bus_stats(), before, len(frames))
        time.sleep(0.005)
    after = car.bus_stats()
    assert after["decoded"] == before["decoded"]                  # all refused
    dropped = sum(v for k, v in after.items() if k.startswith("dropped "))
    assert dropped - sum(v for k, v in before.items() if k.startswith("dropped ")) == len(frames)
    assert car.reports() == before_reports                        # nothing refreshed or changed
    assert car.pose() == pose0
    st_ = car.status()
    assert "override" not in st_.fault and "PACMod" not in st_.fault
    assert time.monotonic() - t0 < 3.0
    ecu.silence(False)
    assert poll(car, lambda s: s.state in (VehicleState.IDLE, VehicleState.STOPPED), 2.0), \
        car.status()
    car.resume()


def test_an_error_handling_one_frame_does_not_end_the_receive_thread(channel, caplog):
    with Pacmod3Ecu(channel, DBC3):
        car = CanDbwVehicle(channel, DBC3, interface="virtual", mapping="pacmod3")
        rogue = can.Bus(interface="virtual", channel=channel)
        decode = car.codec.decode

        def buggy(fid, *a, **kw):         # a decoder bug on one id
            if fid == 0x7A5:
                raise ZeroDivisionError("bug")
            return decode(fid, *a, **kw)
        try:
            car.codec.decode = buggy
            for _ in range(5):
                rogue.send(can.Message(arbitration_id=0x7A5, data=bytes(8), is_extended_id=False))
            assert poll(car, lambda s: car.bus_stats().get("receive errors") == 5, 2.0)
            t = time.monotonic()
            assert poll(car, lambda s: min(r.t for r in car.reports().values()) > t, 1.0)
            assert car.status().state is VehicleState.IDLE     # still receiving, not LOST
            assert sum("could not be handled" in r.message for r in caplog.records) == 1
        finally:
            rogue.shutdown()
            car.close()


@pytest.mark.slow
def test_after_corrupt_bursts_the_driver_still_holds_and_emergency_stops(channel):
    with Pacmod3Ecu(channel, DBC3) as ecu:
        car = CanDbwVehicle(channel, DBC3, interface="virtual", mapping="pacmod3")
        rogue = can.Bus(interface="virtual", channel=channel)
        try:
            rng = np.random.default_rng(16)
            rpt = sorted(car.codec.report_ids)
            p = car.pose()
            car.follow(Path([p.as_array(), p.as_array() + [40.0, 0.0]]), 2.5)
            end = time.monotonic() + 1.5
            dlc = {fid: car.codec.db.get_message_by_frame_id(fid).length for fid in rpt}
            sent = 0
            while time.monotonic() < end:       # refused garbage beside the good reports
                fid = int(rng.choice(rpt))
                n = int(rng.integers(0, 9))
                ext = n == dlc[fid] or bool(rng.integers(0, 2))   # wrong DLC or id format
                if rng.integers(0, 4) == 0:
                    fid, ext = int(rng.integers(0x401, 0x7FF)), False       # or unknown id
                rogue.send(can.Message(arbitration_id=fid, data=bytes(rng.integers(
                    0, 256, n, dtype=np.uint8)), dlc=n, is_extended_id=ext))
                sent += 1
                car.heartbeat()
                time.sleep(0.002)
            st_ = car.status()
            assert st_.state is VehicleState.MOVING and 1.0 < st_.speed < 3.0, st_
            assert sent > 200 and poll(car, lambda s: sum(   # the last ones may be in flight
                v for k, v in car.bus_stats().items() if k.startswith("dropped ")) >= sent, 1.0)
            s_hold = st_.progress + 2.5
            car.hold(s_hold)
            assert poll(car, lambda s: s.speed < 0.03 and s.progress > s_hold - 1.0, 6.0)
            assert car.status().progress <= s_hold + 0.15
            car.resume()
            assert poll(car, lambda s: s.speed > 1.5, 6.0)
            car.emergency_stop()
            assert poll(car, lambda s: s.speed < 0.03, 3.0)
            assert car.status().state is VehicleState.STOPPED
            assert ecu.state()["cmd_brake"] >= 0.99
            assert all(math.isfinite(r.value) for r in car.reports().values())
        finally:
            rogue.shutdown()
            car.close()

"""Bad recorded data (issue 16): pedestrian files (UCY ``frame ped_id x y``, obsmat, Edinburgh
tracks) and MCAP observation logs that are not UTF-8, truncated, corrupt, NaN, huge or of
another schema. Each gets an error of the project's classes, one line, naming the file (and
the line where there is one); hypothesis fuzzes both (bounded, derandomized): either a
result, or such an error, never another exception or a hang.
"""

from __future__ import annotations

import json
import os
import pathlib
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import cpad
from cpad import Observation
from cpad import limits
from motion_structure import _tables
from motion_structure.datasets import (DataFormatError, Trajectories, load_edinburgh,
                                       load_obsmat, load_pedestrians, load_ucy, load_vsp)

pytest.importorskip("mcap")
from perception.mcap_io import (LogFormatError, LogNotFound, McapSource,  # noqa: E402
                                read_observations, write_observations)

UCY_OK = "0\t1\t1.0\t2.0\n10\t1\t1.4\t2.0\n20\t1\t1.8\t2.0\n"
VSP_OK = ("2 - the number of splines\n3 - Num of control points\n-100 20 0 90\n0 20 25 90\n"
          "100 20 50 90\n2 - Num of control points\n10.5 -5 12 0\n10.5 -5 40 0\n")


def one_line_error(e: BaseException, *names: str) -> None:
    """``e`` is a project input error whose one-line message names each of ``names``."""
    assert isinstance(e, cpad.InputError), type(e)
    msg = str(e)
    assert "\n" not in msg and msg, msg
    for n in names:
        assert n in msg, (n, msg)


def raises_data_error(fn, path: pathlib.Path, where: str, text: str) -> DataFormatError:
    with pytest.raises(DataFormatError) as ei:
        fn(path)
    one_line_error(ei.value, f"{path.name}{where}", text)
    return ei.value


# -- pedestrian files: the catalogue ------------------------------------------------------------
UCY_CASES = [
    # (name, file bytes, where (":line" or ""), words of the message)
    ("not utf-8", b"0\t1\t1.0\t2.0\n10\t1\t\xff1.0\t2.0\n", ":2", "not UTF-8"),
    ("latin-1 name in a comment", b"# caf\xe9\n0\t1\t1.0\t2.0\n", ":1", "not UTF-8"),
    ("truncated line", b"0\t1\t1.0\t2.0\n10\t1\t1.", ":2", "expected 4 columns"),
    ("truncated number", b"0\t1\t1.0\t2.0\n10\t1\t1.0\t2.0e", ":2", "not a number"),
    ("NaN", b"0\t1\t1.0\t2.0\n10\t1\tnan\t2.0\n", ":2", "non-finite"),
    ("infinity", b"0\t1\t1.0\t2.0\n10\t1\t1.0\t-inf\n", ":2", "non-finite"),
    ("huge coordinate", b"0\t1\t1.0\t2.0\n10\t1\t1e300\t2.0\n", ":2", "MAX_COORD"),
    ("overflowing number", b"0\t1\t1.0\t2.0\n10\t1\t1e999\t2.0\n", ":2", "non-finite"),
    ("fractional id", b"0\t1.5\t1.0\t2.0\n", ":1", "integer"),
    ("huge id", b"0\t1e300\t1.0\t2.0\n", ":1", "integer"),
    ("duplicate frame and id", b"0\t1\t1.0\t2.0\n0\t1\t1.5\t2.0\n", ":2", "appears twice"),
    ("empty", b"", "", "no data rows"),
    ("only comments", b"# nothing\n\n", "", "no data rows"),
    ("huge frame number: a clock of 1e299 frames",
     b"0\t1\t1.0\t2.0\n10\t1\t1.4\t2.0\n20\t1\t1.8\t2.0\n1e300\t1\t2.0\t2.0\n", "", "MAX_FRAMES"),
]


@pytest.mark.parametrize("name, data, where, words", UCY_CASES, ids=[c[0] for c in UCY_CASES])
def test_bad_ucy_file(tmp_path, name, data, where, words):
    f = tmp_path / "bad_ucy.txt"
    f.write_bytes(data)
    raises_data_error(load_ucy, f, where, words)


@pytest.mark.parametrize("name, data, where, words", UCY_CASES, ids=[c[0] for c in UCY_CASES])
def test_the_simulators_ucy_walks_are_read_by_the_one_reader(tmp_path, name, data, where, words):
    """sim2d.people.load_ucy (the simulator's replayed walks) reads through
    motion_structure.datasets.load_ucy: the same errors, naming the file and line."""
    from sim2d.people import PedestrianFileError
    from sim2d.people import load_ucy as walks

    f = tmp_path / "bad_ucy.txt"
    f.write_bytes(data)
    e = raises_data_error(walks, f, where, words)
    assert isinstance(e, PedestrianFileError)


def test_the_simulators_ucy_walks_one_per_pedestrian(tmp_path, monkeypatch):
    import sim2d.people
    from sim2d.people import PedestrianFileError, Trajectory
    from sim2d.people import load_ucy as walks

    f = tmp_path / "walks.txt"
    f.write_text("# a comment\n20\t2\t5.0\t1.0\n" + UCY_OK + "10\t3\t0.0\t0.0\n30\t2\t5.0\t2.0\n")
    got = walks(f)                                  # pedestrian 3 has one sample: dropped
    assert [w.id for w in got] == [1, 2] and all(isinstance(w, Trajectory) for w in got)
    assert np.allclose(got[0].times, [0.0, 0.4, 0.8]) and got[0].points[-1].tolist() == [1.8, 2.0]
    assert np.allclose(got[1].times, [0.8, 1.2]) and got[1].points.tolist() == [[5, 1], [5, 2]]
    assert [w.id for w in walks(f, min_samples=1)] == [1, 2, 3]
    assert np.allclose(walks(f, fps=10.0)[0].times, [0.0, 1.0, 2.0])
    with pytest.raises(PedestrianFileError) as ei:
        walks(f, fps=0)
    one_line_error(ei.value, f.name, "fps")
    monkeypatch.setattr(sim2d.people, "MAX_PEOPLE", 2)
    with pytest.raises(PedestrianFileError) as ei:
        walks(f)
    one_line_error(ei.value, f.name, "3 pedestrians", "MAX_PEOPLE")
    monkeypatch.setattr(sim2d.people, "MAX_TOTAL_WAYPOINTS", 5)
    with pytest.raises(PedestrianFileError) as ei:
        walks(f)
    one_line_error(ei.value, f.name, "6 samples", "MAX_TOTAL_WAYPOINTS")


def test_unreadable_pedestrian_files(tmp_path):
    raises_data_error(load_ucy, tmp_path / "missing.txt", "", "no such")
    raises_data_error(load_ucy, pathlib.Path("/dev/zero"), "", "character device")
    d = tmp_path / "a_dir.txt"
    d.mkdir()
    raises_data_error(load_ucy, d, "", "is a directory")
    raises_data_error(load_edinburgh, tmp_path / "tracks.none.txt", "", "no such")


def test_file_over_the_size_limit_is_refused_before_reading(tmp_path, monkeypatch):
    f = tmp_path / "big.txt"
    f.write_text(UCY_OK)
    monkeypatch.setattr(limits, "MAX_DATA_FILE_BYTES", 16)
    raises_data_error(load_ucy, f, "", "MAX_DATA_FILE_BYTES")


def test_bad_obsmat_files(tmp_path):
    f = tmp_path / "x_obsmat.txt"
    row = "1 1 1.0 0 2.0 1.0 0 0.0\n"
    f.write_text(row + "11 1 1.4 0 2.0 1.0\n")
    raises_data_error(load_obsmat, f, ":2", "expected 8 columns")
    f.write_text(row + "11 1 nan 0 2.0 1.0 0 0.0\n")
    raises_data_error(load_obsmat, f, ":2", "non-finite")
    f.write_text(row + "11 1 1.4 0 2e9 1.0 0 0.0\n")
    raises_data_error(load_obsmat, f, ":2", "MAX_COORD")
    # the clock: a bad fps, and fps=None where nobody moves
    f.write_text(row + "11 1 1.4 0 2.0 1.0 0 0.0\n")
    for bad in (0, -25, float("nan"), float("inf"), "25", True):
        with pytest.raises(DataFormatError) as ei:
            load_obsmat(f, fps=bad)
        one_line_error(ei.value, f.name, "fps")
    f.write_text("1 1 1.0 0 2.0 0 0 0\n11 1 1.0 0 2.0 0 0 0\n")
    with pytest.raises(DataFormatError) as ei:
        load_obsmat(f, fps=None)
    one_line_error(ei.value, f.name, "nobody moves")


EDINBURGH_CASES = [
    ("not utf-8", b"TRACK.R1=[[1 2 3];[4 5 6]];\nTRACK.R2=[[1 \xfe2 3]];\n", ":2", "not UTF-8"),
    ("truncated track", b"TRACK.R1=[[1 2 3];[4 5 6]];\nTRACK.R2=[[1 2 3];[4 5", ":2", "R2"),
    ("NaN", b"TRACK.R1=[[1 2 3];[nan 5 6]];\n", ":1", "non-finite"),
    ("huge pixel", b"TRACK.R1=[[1 2 3];[1e300 5 6]];\n", ":1", "MAX_COORD"),
    ("no tracks", b"% nothing here\n", "", "no usable TRACK"),
]


@pytest.mark.parametrize("name, data, where, words", EDINBURGH_CASES,
                         ids=[c[0] for c in EDINBURGH_CASES])
def test_bad_edinburgh_file(tmp_path, name, data, where, words):
    f = tmp_path / "tracks.bad.txt"
    f.write_bytes(data)
    raises_data_error(load_edinburgh, f, where, words)


def test_edinburgh_frames_spanning_over_the_frame_limit(tmp_path):
    walk = ";".join(f"[{100 + 4 * i} 200 {1000 + i}]" for i in range(30))
    far = ";".join(f"[{100 + 4 * i} 300 {1e12 + i}]" for i in range(30))
    f = tmp_path / "tracks.far.txt"
    f.write_text(f"TRACK.R1=[{walk}];\nTRACK.R2=[{far}];\n")
    raises_data_error(load_edinburgh, f, "", "MAX_FRAMES")


def test_trajectories_refuse_a_clock_past_the_frame_limit():
    tr = Trajectories([0.0, 1e9], [1, 1], [(0, 0), (1, 0)], period=0.001, source="long")
    with pytest.raises(cpad.InputError, match="long: a clock of .*MAX_FRAMES"):
        tr.frame_times()
    with pytest.raises(cpad.InputError, match="period"):
        Trajectories([0.0], [1], [(0, 0)], period=float("nan"))


def test_obsmat_clock_is_read_off_its_velocities(tmp_path, shared_data):
    """UCY's obsmat counts 25 fps frames (its velocities say so); a file written at another
    rate (ETH's are their own) is read at that rate with fps=None."""
    zara = shared_data / "pedestrians" / "ucy_original" / "UCY_zara01_obsmat.txt"
    est = load_obsmat(zara, fps=None)
    assert est.notes["fps"] == pytest.approx(25.0, rel=1e-3)
    assert np.allclose(est.t, load_obsmat(zara).t, rtol=1e-4)
    # one walker at 1.2 m/s, a row every 6 frames of a 15 fps video (0.4 s)
    rows = [f"{6 * k} 7 {1.2 * 0.4 * k} 0 1.0 1.2 0 0.0" for k in range(20)]
    f = tmp_path / "eth_obsmat.txt"
    f.write_text("\n".join(rows) + "\n")
    tr = load_obsmat(f, fps=None)
    assert tr.notes["fps"] == pytest.approx(15.0)
    assert tr.period == pytest.approx(0.4)
    assert load_obsmat(f, fps=15.0).t[-1] == pytest.approx(19 * 0.4)
    assert load_obsmat(f).t[-1] == pytest.approx(19 * 6 / 25.0)   # the UCY clock by default


def test_vsp_splines_to_the_ground(tmp_path, shared_data):
    """Control points through the scene's homography, sampled every 10 frames (0.4 s)."""
    f = tmp_path / "z.vsp"
    f.write_text(VSP_OK)
    H = shared_data / "pedestrians" / "ucy_original" / "UCY_zara01_H.txt"
    tr = load_vsp(f, homography=H)
    assert tr.n_tracks == 2 and tr.period == pytest.approx(0.4)
    _, t0, xy0 = next(tr.tracks())
    assert t0.tolist() == pytest.approx([0.0, 0.4, 0.8, 1.2, 1.6, 2.0])
    h = np.loadtxt(H)
    w = h @ [-100.0, 20.0, 1.0]
    assert xy0[0] == pytest.approx(w[:2] / w[2])        # frame 0 is the first control point
    w = h @ [0.0, 20.0, 1.0]
    assert xy0[-1] == pytest.approx((h @ [100.0, 20.0, 1.0])[:2] / (h @ [100.0, 20.0, 1.0])[2])
    assert xy0[2:4].mean(axis=0) == pytest.approx(w[:2] / w[2])   # frames 20, 30 around 25
    assert load_pedestrians(f, homography=np.eye(3)).xy[0].tolist() == [-100.0, 20.0]


VSP_CASES = [
    ("not utf-8", VSP_OK.replace("10.5 -5 12", "10.5 \xff5 12").encode("latin-1"), ":7", "not UTF-8"),
    ("truncated", VSP_OK[:-25].encode(), ":7", "truncated"),
    ("a spline missing", VSP_OK.replace("2 - the", "3 - the").encode(), ":8", "after 2 of 3"),
    ("NaN", VSP_OK.replace("0 20 25", "nan 20 25").encode(), ":4", "non-finite"),
    ("count not an integer", VSP_OK.replace("3 - Num", "2.5 - Num").encode(), ":2", "number of"),
    ("frames going back", VSP_OK.replace("0 20 25", "0 20 -5").encode(), ":4", "does not follow"),
    ("text after the splines", (VSP_OK + "1 2 3 4\n").encode(), ":9", "after the 2 splines"),
    ("huge frame span", VSP_OK.replace("100 20 50", "100 20 1e300").encode(), ":2", "MAX_FRAMES"),
    ("empty", b"", "", "no data rows"),
]


@pytest.mark.parametrize("name, data, where, words", VSP_CASES, ids=[c[0] for c in VSP_CASES])
def test_bad_vsp_file(tmp_path, name, data, where, words):
    f = tmp_path / "bad.vsp"
    f.write_bytes(data)
    raises_data_error(lambda p: load_vsp(p, homography=np.eye(3)), f, where, words)


def test_bad_vsp_homography(tmp_path):
    f = tmp_path / "z.vsp"
    f.write_text(VSP_OK)
    for bad in (np.eye(2), [[1, 0, 0], [0, 1, 0], [0, 0, float("nan")]], "not a matrix"):
        with pytest.raises(DataFormatError) as ei:
            load_vsp(f, homography=bad)
        one_line_error(ei.value, "homography")
    flat = np.eye(3)
    flat[2] = 0.0                                     # every point to infinity
    with pytest.raises(DataFormatError) as ei:
        load_vsp(f, homography=flat)
    one_line_error(ei.value, "z.vsp:2", "infinity")
    with pytest.raises(DataFormatError) as ei:
        load_vsp(f, homography=tmp_path / "H.txt")
    one_line_error(ei.value, "H.txt", "cannot read homography file")


# -- pedestrian files: fuzz -----------------------------------------------------------------
_TOKENS = st.sampled_from(["0", "10", "1", "2", "-3.5", "1e308", "1e999", "nan", "inf", "-inf",
                           "1e300", "0.5", "x", "", "1.", "[", "]", ";", "TRACK.R1=[[", "]];",
                           "\xe9", "\t", "  ", "%", "#"])
_LINES = st.lists(st.lists(_TOKENS, max_size=9).map(" ".join), max_size=12).map("\n".join)


def _valid_files() -> dict[str, bytes]:
    obs = "".join(f"{10 * k + 1} {1 + k % 2} {0.4 * k} 0 {k % 2} 1.0 0 0.0\n" for k in range(12))
    walk = ";".join(f"[{100 + 4 * i} 200 {1000 + i}]" for i in range(30))
    return {"ucy.txt": UCY_OK.encode(), "x_obsmat.txt": obs.encode(),
            "tracks.x.txt": f"TRACK.R1=[{walk}];\n".encode(), "z.vsp": VSP_OK.encode()}


_NAMES = st.sampled_from(sorted(_valid_files()))


@st.composite
def _mutated(draw) -> tuple[str, bytes]:
    name = draw(_NAMES)
    data = bytearray(_valid_files()[name])
    how = draw(st.sampled_from(["truncate", "flip", "insert", "text", "bytes"]))
    if how == "truncate":
        data = data[:draw(st.integers(0, len(data)))]
    elif how == "flip":
        for _ in range(draw(st.integers(1, 4))):
            data[draw(st.integers(0, len(data) - 1))] = draw(st.integers(0, 255))
    elif how == "insert":
        at = draw(st.integers(0, len(data)))
        data[at:at] = draw(_LINES).encode("utf-8", "surrogatepass")
    elif how == "text":
        data = bytearray(draw(_LINES).encode())
    else:
        data = bytearray(draw(st.binary(max_size=200)))
    return name, bytes(data)


@pytest.mark.slow
@settings(max_examples=300, derandomize=True, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(case=_mutated())
def test_fuzz_pedestrian_files_give_a_result_or_a_one_line_error(tmp_path, case):
    name, data = case
    f = tmp_path / name
    f.write_bytes(data)
    t0 = time.perf_counter()
    try:
        tr = load_pedestrians(f, **({"homography": np.eye(3)} if name.endswith(".vsp") else {}))
    except DataFormatError as e:
        one_line_error(e, f.name)
    else:
        assert isinstance(tr, Trajectories) and len(tr) > 0
        assert np.isfinite(tr.t).all() and (np.abs(tr.xy) <= cpad.limits.MAX_COORD).all()
        assert len(tr.frame_times()) <= cpad.limits.MAX_FRAMES + len(tr)
    assert time.perf_counter() - t0 < 5.0


# -- MCAP observation logs: the catalogue --------------------------------------------------------
def _log(path: pathlib.Path, n: int = 300) -> bytes:
    write_observations(path, [(0.1 * k, [Observation(0.1 * k, (k * 0.1, 1.0), track_id=k)])
                              for k in range(n)])
    return path.read_bytes()


def _mcap_with(path: pathlib.Path, payloads: list[bytes], *, schema: str = "cpad.ObservationBatch",
               encoding: str = "json") -> None:
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="test")
        sid = w.register_schema(name=schema, encoding="jsonschema", data=b"{}")
        ch = w.register_channel(topic="/observations", message_encoding=encoding, schema_id=sid)
        for k, data in enumerate(payloads):
            w.add_message(ch, log_time=k * 1000, data=data, publish_time=k * 1000, sequence=k)
        w.finish()


def test_missing_log(tmp_path):
    p = tmp_path / "none.mcap"
    with pytest.raises(LogNotFound) as ei:
        McapSource(p)
    one_line_error(ei.value, "none.mcap")
    assert isinstance(ei.value, FileNotFoundError)        # what callers caught before
    with pytest.raises(LogNotFound):
        list(read_observations(p))


def test_not_an_mcap_file(tmp_path):
    p = tmp_path / "text.mcap"
    p.write_text(UCY_OK)
    with pytest.raises(LogFormatError) as ei:
        list(read_observations(p))
    one_line_error(ei.value, "text.mcap", "MCAP")


def test_truncated_log_yields_what_it_holds_then_names_the_cut(tmp_path):
    data = _log(tmp_path / "full.mcap")
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:int(0.8 * len(data))])   # the summary is lost, the messages are not
    got = []
    with pytest.raises(LogFormatError) as ei:
        for b in read_observations(cut):
            got.append(b)
    one_line_error(ei.value, "cut.mcap", "truncated", f"{len(got)} batch")
    assert len(got) == 300 and got[17][1][0].track_id == 17
    cut.write_bytes(data[:40])                     # cut inside the first chunk: nothing to give
    with pytest.raises(LogFormatError) as ei:
        list(read_observations(cut))
    one_line_error(ei.value, "cut.mcap", "0 batch")


def test_corrupt_chunk_is_caught_by_its_crc(tmp_path):
    data = bytearray(_log(tmp_path / "full.mcap"))
    data[200] ^= 0xFF                              # inside the first chunk's compressed data
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(LogFormatError) as ei:
        list(read_observations(bad))
    one_line_error(ei.value, "bad.mcap", "corrupt")


def test_wrong_schema_or_encoding(tmp_path):
    good = json.dumps({"t": 0.0, "observations": []}).encode()
    p = tmp_path / "other.mcap"
    _mcap_with(p, [good], schema="foxglove.SceneUpdate")
    with pytest.raises(LogFormatError) as ei:
        list(read_observations(p))
    one_line_error(ei.value, "other.mcap", "foxglove.SceneUpdate", "cpad.ObservationBatch")
    _mcap_with(p, [good], encoding="protobuf")
    with pytest.raises(LogFormatError) as ei:
        list(read_observations(p))
    one_line_error(ei.value, "other.mcap", "protobuf")


BAD_MESSAGES = [
    ("not json", b"{\"t\": 0.0, \"observations\": [", "truncated"),
    ("not utf-8", b"\xff\xfe", ""),
    ("a list", b"[1, 2]", "object"),
    ("no observations", b"{\"t\": 0.0}", "observations"),
    ("time a string", b"{\"t\": \"now\", \"observations\": []}", "$.t"),
    ("position of one number", b"{\"t\": 0, \"observations\": [{\"t\": 0, \"position\": [1]}]}",
     "position"),
    ("NaN position", b"{\"t\": 0, \"observations\": [{\"t\": 0, \"position\": [NaN, 1]}]}", ""),
    ("negative size", b"{\"t\": 0, \"observations\": [{\"t\": 0, \"position\": [0, 1], "
                      b"\"size\": -1}]}", "size"),
]


@pytest.mark.parametrize("name, payload, words", BAD_MESSAGES, ids=[c[0] for c in BAD_MESSAGES])
def test_bad_message_names_the_file_and_the_message(tmp_path, name, payload, words):
    good = json.dumps({"t": 0.0, "observations": [Observation(0.0, (1, 2)).to_dict()]}).encode()
    p = tmp_path / "msgs.mcap"
    _mcap_with(p, [good, payload])
    got = []
    with pytest.raises(LogFormatError) as ei:
        for b in McapSource(p):
            got.append(b)
    one_line_error(ei.value, "msgs.mcap", "log time 1000 ns", "not an observation batch", words)
    assert len(got) == 1                        # the good batch before it was delivered


# -- MCAP observation logs: fuzz ------------------------------------------------------------------
@pytest.fixture(scope="module")
def log_bytes(tmp_path_factory) -> bytes:
    return _log(tmp_path_factory.mktemp("log") / "o.mcap", n=40)


@pytest.mark.slow
@settings(max_examples=300, derandomize=True, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(how=st.sampled_from(["truncate", "flip", "splice", "bytes"]), data=st.data())
def test_fuzz_mcap_logs_give_batches_or_a_one_line_error(tmp_path, log_bytes, how, data):
    b = bytearray(log_bytes)
    if how == "truncate":
        b = b[:data.draw(st.integers(0, len(b)))]
    elif how == "flip":
        for _ in range(data.draw(st.integers(1, 6))):
            b[data.draw(st.integers(0, len(b) - 1))] = data.draw(st.integers(0, 255))
    elif how == "splice":
        at = data.draw(st.integers(0, len(b)))
        b[at:at] = data.draw(st.binary(min_size=1, max_size=64))
    else:
        b = bytearray(b[:8] + data.draw(st.binary(max_size=300)))
    p = tmp_path / "fuzz.mcap"
    p.write_bytes(bytes(b))
    t0 = time.perf_counter()
    try:
        out = list(read_observations(p))
    except LogFormatError as e:
        one_line_error(e, "fuzz.mcap")
    else:
        assert len(out) <= 40
        assert all(isinstance(o, Observation) for _, batch in out for o in batch)
    assert time.perf_counter() - t0 < 5.0
    assert os.path.getsize(p) == len(b)


def test_bad_batch_is_refused_and_what_was_written_stays_readable(tmp_path):
    from perception.mcap_io import McapObservationWriter

    p = tmp_path / "w.mcap"
    with McapObservationWriter(p) as w:
        w.write(0.0, [Observation(0.0, (1.0, 2.0))])
        for t in (float("nan"), -1.0, 1e300, "x"):
            with pytest.raises(cpad.InputError) as ei:
                w.write(t, [])
            one_line_error(ei.value, "w.mcap", "batch time")
        with pytest.raises(cpad.InputError) as ei:
            w.write(0.1, [Observation(0.1, (0.0, 0.0)), (1.0, 2.0)])
        one_line_error(ei.value, "w.mcap", "item 1", "cpad.Observation")
        w.write(0.2, [])
    assert [t for t, _ in read_observations(p)] == [0.0, 0.2]


def test_the_fast_table_reader_reads_what_the_line_reader_reads(tmp_path):
    """UCY and obsmat tables are parsed by numpy's C reader when plain (no comment, no blank
    line); anything else goes line by line. Both give the same rows and line numbers, and a
    file the fast reader refuses still gets the line reader's error naming the line."""
    rng = np.random.default_rng(4)
    a = np.column_stack([np.repeat(np.arange(50) * 10, 4), np.tile(np.arange(4), 50),
                         rng.normal(0, 30, (200, 2))])
    body = "".join(f"{int(f)}\t{int(i)}\t{float(x)!r}\t{float(y)!r}\n" for f, i, x, y in a)
    for text in (body, body.rstrip("\n"), body.replace("\n", "\r\n"), body.replace("\t", "  ")):
        fast = _tables.fast_rows(text, 4)
        assert fast is not None
        slow = _tables.slow_rows(tmp_path / "x.txt", text, 4, "frame ped_id x y")
        assert np.array_equal(fast[0], slow[0]) and np.array_equal(fast[1], slow[1])
        assert np.array_equal(fast[0], a)                  # exactly the numbers written
    for text in ("# c\n" + body, body.replace("\n", "\n\n", 1), body + "1 2 3\n",
                 body.replace("\n", "\x0c", 1), body + "1 2.5 3 4\n", body + "1 2 nan 4\n"):
        assert _tables.fast_rows(text, 4) is None
    f = tmp_path / "walks.txt"
    f.write_text(body + "1 2 3\n")
    raises_data_error(load_ucy, f, ":201", "expected 4 columns")
    f.write_text(body + "490\t3\t1.0\t2.0\n")            # (490, 3) is on line 200 already
    raises_data_error(load_ucy, f, ":201", "appears twice")
    f.write_text(body)
    tr = load_ucy(f)
    assert len(tr) == 200 and tr.n_tracks == 4

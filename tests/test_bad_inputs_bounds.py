"""Bad inputs of issue 24 part 5, one regression case each (the error class and the field or
file named): files that have no end (devices, pipes), allocations refused before they happen,
and public functions that check their arguments."""

from __future__ import annotations

import json
import math
import os
import threading
import time

import numpy as np
import pytest

import cpad
from cpad import limits
from cpad._files import read_bytes, read_text
from cpad.planning import FreeSpace, from_timed_paths, plan_fleet, solve_on_grid
from cpad.planning.movingai import MapfFormatError, load_map, load_scenario

CROSS = {"a": [(0.0, 0.0), (10.0, 0.0)], "b": [(5.0, -5.0), (5.0, 5.0)]}


def one_line(e: BaseException, cls: type, *words: str) -> str:
    assert isinstance(e, cls) and isinstance(e, cpad.InputError), type(e)
    msg = str(e)
    assert msg and "\n" not in msg, msg
    for w in words:
        assert w in msg, (w, msg)
    return msg


# -- one bounded reader -----------------------------------------------------------------------

def test_the_reader_refuses_devices_and_directories_and_bounds_what_it_reads(tmp_path):
    with pytest.raises(cpad.InputError) as e:
        read_bytes("/dev/zero", 1 << 30, "map file")
    one_line(e.value, cpad.InputError, "/dev/zero", "map file", "character device")
    with pytest.raises(cpad.InputError) as e:
        read_bytes(tmp_path, 100, "scenario file")
    one_line(e.value, cpad.InputError, "is a directory")
    f = tmp_path / "big.txt"
    f.write_bytes(b"x" * 101)
    with pytest.raises(cpad.InputError) as e:
        read_bytes(f, 100)
    one_line(e.value, cpad.InputError, "101 bytes", "over the limit of 100")
    assert read_bytes(f, 101) == b"x" * 101
    (tmp_path / "bom.txt").write_bytes(b"\xef\xbb\xbfhi")
    assert read_text(tmp_path / "bom.txt", 10) == "hi"


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs named pipes")
def test_a_pipe_is_read_to_its_limit_and_a_silent_one_does_not_hang(tmp_path):
    fifo = tmp_path / "p"
    os.mkfifo(fifo)
    assert read_bytes(fifo, 10) == b""          # no writer: an empty file, at once
    w = threading.Thread(target=lambda: fifo.write_bytes(b"y" * 50))
    w.start()
    time.sleep(0.05)   # the writer opens first (else: empty, as above)
    with pytest.raises(cpad.InputError) as e:
        read_bytes(fifo, 10)
    w.join(5)
    one_line(e.value, cpad.InputError, "more than 10 bytes")
    hold = os.open(fifo, os.O_RDWR)   # a writer that never writes
    try:
        t0 = time.monotonic()
        with pytest.raises(cpad.InputError) as e:
            read_bytes(fifo, 10, wait=0.2)
        assert time.monotonic() - t0 < 5
        one_line(e.value, cpad.InputError, "no data from the pipe", "MAX_PIPE_WAIT")
    finally:
        os.close(hold)


@pytest.mark.parametrize("argv, words", [
    (["fleet", "/dev/zero"], ["cpad fleet: /dev/zero", "character device"]),
    (["node", "arbiter", "--coord", "/dev/zero", "--connect", "tcp/127.0.0.1:9"],
     ["/dev/zero", "coordination file", "character device"]),
    (["node", "arbiter", "--coord", "{coord}", "--connect", "tcp/127.0.0.1:9",
      "--user", "u", "--password-file", "/dev/zero"], ["/dev/zero", "password file"]),
    (["run", "{map_scn}"], ["world.map", "/dev/zero", "character device"]),
    (["fleet", "{scn}", "--seed", "-1"], ["--seed", "-1"]),
    (["fleet", "{scn}", "--seed", str(10**23)], ["--seed", str(10**23)]),
    (["node", "arbiter", "--coord", "{coord}", "--seed", "-1"], ["--seed"]),
])
def test_cli_files_without_end_and_bad_seeds_exit_2_with_one_line(argv, words, tmp_path, capsys):
    from sim2d.cli import main

    coord = tmp_path / "c.json"
    coord.write_text(cpad.build(CROSS, 0.5).to_json())
    scn = tmp_path / "s.toml"
    scn.write_text(open("examples/ros_map.toml").read())
    map_scn = tmp_path / "m.toml"
    map_scn.write_text("\n".join('map = "/dev/zero"' if ln.startswith("map =") else ln
                                 for ln in scn.read_text().splitlines()))
    args = [a.format(coord=coord, scn=scn, map_scn=map_scn) for a in argv]
    with pytest.raises(SystemExit) as ex:
        raise SystemExit(main(args))
    assert ex.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    for w in words:
        assert w in err, (w, err)


def test_api_readers_refuse_devices_naming_the_file():
    from motion_structure.datasets import DataFormatError, load_ucy
    from occupancy.io import MapFileError, read_map, read_pgm
    from sim2d.scenario import ScenarioError, load_scenario as load_toml
    from vehicles._dbw_codec import load_dbc
    from vehicles._dbw_mapping import DbwConfigError, load_mapping

    for fn, cls in ((load_map, MapfFormatError), (load_scenario, MapfFormatError),
                    (read_map, MapFileError), (read_pgm, MapFileError),
                    (load_toml, ScenarioError), (load_ucy, DataFormatError),
                    (load_mapping, DbwConfigError), (load_dbc, DbwConfigError)):
        with pytest.raises(cls) as e:
            fn("/dev/zero")
        one_line(e.value, cls, "/dev/zero", "character device")
    from cpad._document import read_document

    with pytest.raises(cpad.InputError, match="coordination file: is a character device"):
        read_document("/dev/zero", "coordination file")


# -- allocations bounded before they happen ---------------------------------------------------

def test_a_free_space_too_fine_to_raster_is_refused_before_allocating():
    with pytest.raises(cpad.InputError) as e:
        plan_fleet(FreeSpace((0, 0, 1e6, 1e6)), {"a": (1, 1)}, {"a": (5, 5)}, 0.5)
    one_line(e.value, cpad.InputError, "4000000 x 4000000 cells", "MAX_GRID_CELLS",
             "coarser resolution")


@pytest.mark.parametrize("text, words", [
    (b"type octile\nheight 1\nwidth 1000000000000\nmap\n.\n", ["line 3", "MAX_GRID_CELLS"]),
    (b"type octile\nheight 1000000\nwidth 1000000\nmap\n", ["MAX_GRID_CELLS"]),
    (b"type octile\nheight 1\nwidth 2\nmap\n\xff\xfe\n", ["line 5", "not a text map file",
                                                           "0xff"]),
    (b"type octile\nheight 1\nwidth 2\nmap\n.\x00\n", ["line 5", "NUL"]),
])
def test_movingai_maps_huge_or_binary(text, words, tmp_path):
    f = tmp_path / "x.map"
    f.write_bytes(text)
    with pytest.raises(MapfFormatError) as e:
        load_map(f)
    one_line(e.value, MapfFormatError, "x.map", *words)


def test_movingai_binary_scenario(tmp_path):
    f = tmp_path / "x.scen"
    f.write_bytes(b"version 1\n0\tm.map\t8\t8\t\x80\x81\n")
    with pytest.raises(MapfFormatError) as e:
        load_scenario(f)
    one_line(e.value, MapfFormatError, "x.scen", "line 2", "not a text scenario file")


def test_a_timed_plan_over_the_step_limit_is_refused_at_once():
    t0 = time.process_time()
    with pytest.raises(cpad.InputError) as e:
        from_timed_paths({"a": [(0, 0)] * (limits.MAX_WAYPOINTS + 1) + [(1, 0)],
                          "b": [(5, 5), (6, 5)]}, 0.3)
    one_line(e.value, cpad.InputError, "timed path of robot 'a'", "over the limit of 1000000")
    assert time.process_time() - t0 < 3


def test_the_shared_spot_check_still_names_the_first_step():
    with pytest.raises(cpad.InputError) as e:
        from_timed_paths({"a": [(0, 0), (1, 0)], "b": [(2, 0), (1, 0), (1, 1)],
                          "c": [(5, 5)]}, 0.3)
    one_line(e.value, cpad.InputError, "'a' and 'b'", "(1, 0)", "step 1")
    with pytest.raises(cpad.InputError) as e:   # onto a parked robot, after the others end
        from_timed_paths({"c": [(5, 5)], "a": [(0, 0), (0, 0), (0, 0), (1, 0)],
                          "b": [(1, 0)]}, 0.3)
    one_line(e.value, cpad.InputError, "'a' and 'b'", "(1, 0)", "step 3")


# -- public functions check their arguments ---------------------------------------------------

GRID = np.ones((6, 6), dtype=bool)
A = ({"a": (0.5, 0.5)}, {"a": (5.5, 5.5)})


@pytest.mark.parametrize("call, words", [
    (lambda: plan_fleet(GRID, *A, 0.3, seed="7"), ["plan_fleet", "seed", "'7'"]),
    (lambda: plan_fleet(GRID, *A, 0.3, seed=-1), ["plan_fleet", "seed", "-1"]),
    (lambda: plan_fleet(GRID, *A, 0.3, seed=1.5), ["seed"]),
    (lambda: plan_fleet(GRID, {None: (0.5, 0.5)}, {None: (5.5, 5.5)}, 0.3), ["robot id None"]),
    (lambda: solve_on_grid(GRID, *A, 0.3, time_limit="fast"), ["solve_on_grid", "time_limit"]),
    (lambda: solve_on_grid(GRID, *A, 0.3, time_limit=math.nan), ["time_limit", "nan"]),
    (lambda: solve_on_grid(GRID, *A, 0.3, seed=-2), ["solve_on_grid", "seed"]),
    (lambda: solve_on_grid(GRID, A[0], {**A[1], "b": (2.5, 2.5)}, 0.3), ["no start", "['b']"]),
    (lambda: solve_on_grid(GRID, {**A[0], "b": (2.5, 2.5)}, A[1], 0.3), ["no goal", "['b']"]),
    (lambda: from_timed_paths({"a": [(0, 0), (1, 0)]}, 0.3, places={"a": [(0, 0)]}),
     ["places['a']", "1 entries", "2 steps"]),
    (lambda: from_timed_paths({"a": [(0, 0), (1, 0)]}, 0.3, places={"b": [1, 2]}), ["places"]),
    (lambda: from_timed_paths({1: [(0, 0), (1, 0)], "1": [(5, 5)]}, 0.3), ["robot id 1 (int)"]),
    (lambda: cpad.build({None: [(0, 0), (1, 0)]}, 0.3), ["robot id None"]),
    (lambda: cpad.build({1.5: [(0, 0), (1, 0)], "b": [(3, 3), (4, 4)]}, 0.3), ["robot id 1.5"]),
    (lambda: cpad.build({1: [(0, 0), (1, 0)], "1": [(3, 3), (4, 4)]}, 0.3), ["robot id 1"]),
    (lambda: cpad.build(CROSS, 0.5, speeds={"a": 1e308, "b": 1.0}), ["speeds['a']", "MAX_SPEED"]),
])
def test_public_functions_refuse_bad_arguments_naming_them(call, words):
    with pytest.raises(cpad.InputError) as e:
        call()
    one_line(e.value, cpad.InputError, *words)


def test_a_document_speed_beyond_the_limit_is_refused_not_an_overflow():
    from cpad.builder import Coordination
    from cpad.coordination import CoordinationFormatError

    d = json.loads(cpad.build(CROSS, 0.5).to_json())
    d["robots"]["a"]["speed"] = 1e308
    with pytest.raises(CoordinationFormatError) as e:
        Coordination.from_json(json.dumps(d))
    one_line(e.value, CoordinationFormatError, "robots['a'].speed", "MAX_SPEED")
    d = json.loads(cpad.build(CROSS, 0.5, obstacles={
        "o": cpad.ObstaclePath([(5, -5), (5, 5)], 0.3, 1.0)}).to_json())
    d["obstacles"]["o"]["speed"] = 1e308
    with pytest.raises(CoordinationFormatError) as e:
        Coordination.from_json(json.dumps(d))
    one_line(e.value, CoordinationFormatError, "obstacles['o']", "MAX_SPEED")


@pytest.mark.parametrize("kw, field", [
    ({"connect_timeout": math.nan}, "connect_timeout"),
    ({"origin": (math.nan, 0.0, 0.0)}, "origin"),
    ({"geo_origin": (95.0, 0.0)}, "geo_origin: geo origin latitude"),
    ({"geo_origin": (0.0, math.nan)}, "longitude"),
    ({"retries": -1}, "retries"),
])
def test_the_mavlink_driver_refuses_bad_options_with_its_input_error(kw, field):
    pytest.importorskip("pymavlink")
    import vehicles
    from vehicles.mavlink import MavlinkConfigError

    with pytest.raises(MavlinkConfigError) as e:
        vehicles.open("mavlink", url="udpin:127.0.0.1:9", **kw)
    one_line(e.value, MavlinkConfigError, "MavlinkVehicle", field)


def test_a_robot_footprint_across_the_world_edge_is_refused_naming_it():
    from sim2d.scenario import ScenarioError, parse_scenario

    doc = {"format": 1, "name": "edge", "duration": 10.0, "world": {"bounds": [0, 0, 20, 20]},
           "robots": [{"id": "A1", "waypoints": [[0.2, 10], [15, 10]], "radius": 0.5},
                      {"id": "A2", "waypoints": [[10, 2], [10, 18]], "radius": 0.5}]}
    with pytest.raises(ScenarioError) as e:
        parse_scenario(doc, path="edge.toml")
    one_line(e.value, ScenarioError, "edge.toml: robots[0].waypoints[0]", "'A1'", "edge")

"""Grids, instances, scenario files and distance fields: hand-worked cases and every bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from railgun_env import (
    UNREACHABLE,
    Grid,
    Instance,
    InstanceError,
    MapError,
    component_labels,
    distance_field,
    load_map,
    load_pogema_instances,
    parse_movingai_map,
    parse_pogema_map,
    read_scen,
    write_pogema_instances,
    write_scen,
)
from railgun_env.grid import write_movingai_map


def test_pogema_map_characters():
    g = parse_pogema_map("#.!\n@$#")
    assert g.obstacles.tolist() == [[True, False, False], [False, False, True]]
    assert g.shape == (2, 3)


def test_movingai_map_characters():
    text = "type octile\nheight 2\nwidth 4\nmap\n.GS@\nOTW.\n"
    g = parse_movingai_map(text)
    assert g.obstacles.tolist() == [[False, False, False, True], [True, True, True, False]]


@pytest.mark.parametrize(
    "text, message",
    [
        ("..\n...", "ragged rows"),
        ("..\n.x", "unknown character 'x'"),
        ("", "empty map"),
        ("##\n##", "obstacle-only"),
    ],
)
def test_bad_pogema_maps(text, message):
    with pytest.raises(MapError, match=message):
        parse_pogema_map(text)


def test_bad_movingai_maps():
    with pytest.raises(MapError, match="height 3"):
        parse_movingai_map("type octile\nheight 3\nwidth 2\nmap\n..\n..\n")
    with pytest.raises(MapError, match="missing 'map'"):
        parse_movingai_map("type octile\nheight 1\nwidth 2\n..\n")
    with pytest.raises(MapError, match="unknown character"):
        parse_movingai_map("type octile\nheight 1\nwidth 2\nmap\n.#\n")


def test_map_file_roundtrip(tmp_path):
    g = parse_pogema_map("..#\n#..\n...")
    write_movingai_map(g, tmp_path / "m.map")
    g2 = load_map(tmp_path / "m.map")
    assert np.array_equal(g.obstacles, g2.obstacles) and g2.name == "m"
    with pytest.raises(MapError, match="not found"):
        load_map(tmp_path / "missing.map")


def test_neighbors_and_components():
    g = parse_pogema_map("..#..\n..#..\n#####\n.....")
    assert sorted(g.neighbors((0, 1))) == [(0, 0), (1, 1)]
    assert g.neighbors((1, 3)) == [(0, 3), (1, 4)]
    labels = component_labels(g.obstacles)
    assert labels[2].tolist() == [-1] * 5
    assert len({labels[0, 0], labels[0, 3], labels[3, 0]}) == 3
    assert labels[0, 0] == labels[1, 1] and labels[3, 0] == labels[3, 4]


def test_distance_field_hand_worked():
    # 3x4 map: a wall forces a detour.
    g = parse_pogema_map("....\n.##.\n....")
    d = distance_field(g.obstacles, (0, 0))
    expected = np.array([[0, 1, 2, 3], [1, -1, -1, 4], [2, 3, 4, 5]])
    assert np.array_equal(np.where(g.obstacles, -1, d), expected)
    assert d[1, 1] == UNREACHABLE


def test_distance_field_unreachable_region():
    g = parse_pogema_map("..#..")
    d = distance_field(g.obstacles, (0, 0))
    assert d[0, 1] == 1 and d[0, 3] == UNREACHABLE and d[0, 4] == UNREACHABLE


def _inst(grid: str, starts, goals, **kw) -> Instance:
    return Instance(parse_pogema_map(grid), starts, goals, **kw)


@pytest.mark.parametrize(
    "starts, goals, message",
    [
        ([[0, 0], [0, 0]], [[0, 1], [0, 3]], "duplicate start"),
        ([[0, 0], [0, 1]], [[0, 3], [0, 3]], "duplicate goal"),
        ([[0, 2]], [[0, 0]], "start of agent 0 at \\[0, 2\\] is on an obstacle"),
        ([[0, 0]], [[0, 2]], "goal of agent 0 at \\[0, 2\\] is on an obstacle"),
        ([[0, 9]], [[0, 0]], "outside the 1x5 map"),
        ([[0, 0]], [[0, 4]], "unreachable"),
        ([[0, 0], [0, 1]], [[0, 1]], "2 starts but 1 goals"),
        ([], [], "no agents"),
    ],
)
def test_instance_validation_errors(starts, goals, message):
    with pytest.raises(InstanceError, match=message):
        _inst("..#..", starts, goals).validate()


def test_lifelong_validation():
    ok = _inst(".....", [[0, 0]], [[0, 4]], goal_sequences=[[[0, 4], [0, 0]]])
    ok.validate()
    with pytest.raises(InstanceError, match="unreachable"):
        _inst("..#..", [[0, 0]], [[0, 1]], goal_sequences=[[[0, 1], [0, 4]]]).validate()
    with pytest.raises(InstanceError, match="starts at"):
        _inst(".....", [[0, 0]], [[0, 4]], goal_sequences=[[[0, 3]]]).validate()
    # lifelong instances may share goals
    _inst(".....", [[0, 0], [0, 1]], [[0, 4], [0, 4]], goal_sequences=[[[0, 4]], [[0, 4]]]).validate()


def test_bad_cell_arrays():
    with pytest.raises(InstanceError, match="pairs"):
        _inst("...", [0, 1, 2], [[0, 0]])


def test_scen_roundtrip(tmp_path):
    g = parse_pogema_map("....\n.#..\n....", name="tiny")
    inst = Instance(g, [[0, 0], [2, 3]], [[2, 0], [0, 3]])
    write_movingai_map(g, tmp_path / "tiny.map")
    write_scen(inst, tmp_path / "tiny.scen", map_file="tiny.map")
    lines = (tmp_path / "tiny.scen").read_text().splitlines()
    assert lines[0] == "version 1"
    # x = column, y = row; optimal length 2
    assert lines[1].split("\t")[4:9] == ["0", "0", "0", "2", "2.00000000"]
    back = read_scen(tmp_path / "tiny.scen")
    assert back.starts.tolist() == inst.starts.tolist() and back.goals.tolist() == inst.goals.tolist()
    assert read_scen(tmp_path / "tiny.scen", num_agents=1).num_agents == 1
    with pytest.raises(InstanceError, match="asked for 5 agents"):
        read_scen(tmp_path / "tiny.scen", num_agents=5)


def test_scen_map_size_mismatch(tmp_path):
    (tmp_path / "a.map").write_text("type octile\nheight 1\nwidth 3\nmap\n...\n")
    (tmp_path / "a.scen").write_text("version 1\n0\ta.map\t4\t4\t0\t0\t1\t0\t1\n")
    with pytest.raises(InstanceError, match="4x4 map"):
        read_scen(tmp_path / "a.scen")


def test_jsonl_roundtrip_and_errors(tmp_path):
    g = parse_pogema_map("...\n...", name="m")
    inst = Instance(g, [[0, 0]], [[1, 2]], name="m", seed=3, max_episode_steps=7)
    write_pogema_instances([inst], tmp_path / "x.jsonl")
    back = load_pogema_instances(tmp_path / "x.jsonl")[0]
    assert back.seed == 3 and back.max_episode_steps == 7 and np.array_equal(back.grid.obstacles, g.obstacles)
    (tmp_path / "bad.jsonl").write_text('{"map_name": "m", "starts": [[0,0]]\n')
    with pytest.raises(InstanceError, match="bad.jsonl:1: not valid JSON"):
        load_pogema_instances(tmp_path / "bad.jsonl", maps={"m": g})
    (tmp_path / "nomap.jsonl").write_text(json.dumps({"map_name": "zzz", "starts": [[0, 0]], "goals": [[0, 1]]}) + "\n")
    with pytest.raises(InstanceError, match="'zzz' is not in the maps file"):
        load_pogema_instances(tmp_path / "nomap.jsonl", maps={"m": g})
    with pytest.raises(InstanceError, match="no maps.json"):
        load_pogema_instances(tmp_path / "nomap.jsonl")


def test_pogema_benchmark_instances_load_and_validate(pogema):
    # the README's table: warehouse 64 seeds x 6 agent counts, puzzles 16 maps x 3 agent counts x 5 seeds
    expected = {"03-warehouse": {n: 64 for n in (32, 64, 96, 128, 160, 192)}, "05-puzzles": {n: 80 for n in (2, 3, 4)}}
    for name, per_count in expected.items():
        insts = load_pogema_instances(pogema / "mapf" / f"{name}.jsonl")
        assert len(insts) == sum(per_count.values())
        counts = {}
        for inst in insts:
            counts[inst.num_agents] = counts.get(inst.num_agents, 0) + 1
        assert counts == per_count
        for inst in insts[:20]:
            inst.validate()
    lm = next(iter(load_pogema_instances(pogema / "lmapf" / "05-puzzles.jsonl.gz")))
    assert lm.lifelong and len(lm.goal_sequences[0]) == 256
    lm.validate()


def test_grid_pickles_read_only():
    import pickle

    g = parse_pogema_map("..#\n...", name="m")
    back = pickle.loads(pickle.dumps(g))
    assert not back.obstacles.flags.writeable and back.name == "m" and np.array_equal(back.obstacles, g.obstacles)


def _jsonl(tmp_path, **fields) -> list:
    rec = {"map_name": "m", "num_agents": 2, "seed": 0, "starts": [[0, 0], [1, 0]], "goals": [[0, 2], [1, 2]], **fields}
    path = tmp_path / "one.jsonl"
    path.write_text(json.dumps(rec) + "\n")
    return load_pogema_instances(path, maps={"m": parse_pogema_map("...\n...", name="m")})


@pytest.mark.parametrize("fields, message", [
    ({"num_agents": 8}, "num_agents is 8 but 2 starts"),
    ({"starts": [[0.9, 0.2], [1, 0]]}, "starts must hold integer coordinates"),
    ({"starts": [[True, False], [1, 0]]}, "starts must hold integer coordinates, got booleans"),
    ({"goals": [[0, 2 ** 70], [1, 2]]}, "goals must hold integer coordinates"),
    ({"starts": [["0", "0"], [1, 0]]}, "starts must hold integer coordinates"),
    ({"max_episode_steps": 0}, "max_episode_steps must be >= 1, got 0"),
    ({"max_episode_steps": 2.5}, "max_episode_steps must be an integer"),
    ({"seed": 1.7}, "seed must be an integer, got 1.7"),
    ({"seed": "abc"}, "seed must be an integer, got 'abc'"),
])
def test_jsonl_fields_that_would_be_cast_are_refused_with_file_and_line(tmp_path, fields, message):
    with pytest.raises(InstanceError, match=rf"one.jsonl:1: .*{message}"):
        _jsonl(tmp_path, **fields)


def test_jsonl_lines_that_are_not_instances_name_file_and_line(tmp_path):
    g = {"m": parse_pogema_map("...\n...", name="m")}
    path = tmp_path / "x.jsonl"
    path.write_text('{"map_name": "m", "starts": [[0, 0]], "goals": [[0, 2]]}\n42\n')
    with pytest.raises(InstanceError, match=r"x.jsonl:2: an instance line is a JSON object, got int"):
        load_pogema_instances(path, maps=g)
    path.write_text('{"map_name": "m", "goals": [[0, 2]]}\n')
    with pytest.raises(InstanceError, match=r"x.jsonl:1: missing field 'starts'"):
        load_pogema_instances(path, maps=g)
    gz = tmp_path / "x.jsonl.gz"
    gz.write_bytes(b"\x1f\x8b\x08\x00corrupt")
    with pytest.raises(InstanceError, match=r"x.jsonl.gz:1: unreadable"):
        load_pogema_instances(gz, maps=g)
    assert _jsonl(tmp_path, seed=4.0, max_episode_steps=9)[0].seed == 4  # integral values are fine


def _scen(tmp_path, rows: list[str]) -> None:
    (tmp_path / "a.map").write_text("type octile\nheight 2\nwidth 3\nmap\n...\n...\n")
    (tmp_path / "a.scen").write_text("version 1\n" + "".join(r + "\n" for r in rows))


def test_scen_rows_are_all_checked_with_their_line(tmp_path):
    good = "0\ta.map\t3\t2\t0\t0\t2\t0\t2"
    _scen(tmp_path, [good, "0\ta.map\t4\t4\t0\t1\t2\t1\t2"])
    with pytest.raises(InstanceError, match=r"a.scen:3: scenario is for a 4x4 map"):
        read_scen(tmp_path / "a.scen")
    _scen(tmp_path, [good, "0\ta.map\t3\t2\tabc\t1\t2\t1\t2"])
    with pytest.raises(InstanceError, match=r"a.scen:3: start x must be an integer, got 'abc'"):
        read_scen(tmp_path / "a.scen")
    _scen(tmp_path, [good, "0\ta.map\t3\t2\tnan\t1\t2\t1\t2"])
    with pytest.raises(InstanceError, match=r"a.scen:3: start x must be an integer"):
        read_scen(tmp_path / "a.scen")
    _scen(tmp_path, [good, f"0\ta.map\t3\t2\t{2 ** 70}\t1\t2\t1\t2"])
    with pytest.raises(InstanceError, match=r"a.scen:3: start \(x=\d+, y=1\) is outside the 2x3 map"):
        read_scen(tmp_path / "a.scen")
    _scen(tmp_path, [good, "0\ta.map\t3\t2\t0\t1\t2\t1\t2"])
    assert read_scen(tmp_path / "a.scen").num_agents == 2
    for n in (0, -1, 1.5):  # -1 used to drop the last row, 0 to fail with IndexError
        with pytest.raises(InstanceError, match="number of agents"):
            read_scen(tmp_path / "a.scen", num_agents=n)


def test_map_files_are_read_by_content_and_errors_name_the_file(tmp_path):
    text = "type octile\nheight 2\nwidth 3\nmap\n..@\n...\n"
    (tmp_path / "plain").write_text(text)  # MovingAI content without the .map suffix
    assert load_map(tmp_path / "plain").obstacles.tolist() == [[False, False, True], [False, False, False]]
    assert load_map(text).shape == (2, 3)
    (tmp_path / "spaces.map").write_text("type octile  \nheight 2\nwidth 3 \nmap\n..@  \n...\t\n")
    assert load_map(tmp_path / "spaces.map").shape == (2, 3)  # trailing blanks on rows, as on header lines
    (tmp_path / "latin1.map").write_bytes(b"type octile\nheight 1\nwidth 3\nmap\n..\xe9\n")
    with pytest.raises(MapError, match=r"latin1.map: not a text map file"):
        load_map(tmp_path / "latin1.map")
    (tmp_path / "ragged.map").write_text("type octile\nheight 2\nwidth 3\nmap\n...\n..\n")
    with pytest.raises(MapError, match=r"ragged.map: MovingAI map: ragged rows"):
        load_map(tmp_path / "ragged.map")
    with pytest.raises(MapError, match="a map must be a map string, a file path"):
        load_map(None)
    with pytest.raises(MapError, match="is neither a POGEMA map string .* nor an existing map file"):
        load_map("maps/does-not-exist")

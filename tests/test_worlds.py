"""The bench's generated worlds (issue 23): seeded, checked solvable on the route grid, loadable as
scenario files, and tabled by family and mode with every wrong outcome named by its seed."""

from apfnav.common.scenario import load_world
from apfnav.tools.bench.worlds import (
    FAMILIES,
    WorldSpec,
    failures,
    make_world,
    solvable,
    world_specs,
    world_table,
    write_world,
)


def test_a_world_is_made_again_from_its_name_s_family_variant_and_seed():
    for family, (_, variants) in FAMILIES.items():
        spec = WorldSpec(family, variants[-1], 7)
        assert make_world(spec) == make_world(spec) and make_world(spec).name == f"{family}-{variants[-1]:g}-7"
        assert make_world(spec) != make_world(WorldSpec(family, variants[-1], 8))


def test_the_full_bench_has_300_worlds_over_three_families():
    specs = list(world_specs(30))
    assert len(specs) == 300 and {s.family for s in specs} == {"circles", "forest", "rooms"}
    assert len({s.name for s in specs}) == 300


def test_a_door_narrower_than_the_body_is_unsolvable_and_a_forest_keeps_its_corridor():
    assert not any(solvable(make_world(WorldSpec("rooms", 0.4, seed))) for seed in range(1, 6))
    assert all(solvable(make_world(WorldSpec("rooms", 0.8, seed))) for seed in range(1, 6))
    forests = [make_world(WorldSpec("forest", 0.5, seed)) for seed in range(1, 6)]
    assert all(solvable(w) for w in forests) and min(len(w.obstacles) for w in forests) > 100


def test_a_world_written_as_a_file_loads_as_the_same_scenario(tmp_path):
    world = make_world(WorldSpec("circles", 0.15, 3))
    assert load_world(write_world(world, tmp_path)) == world


def test_the_table_counts_success_on_solvable_worlds_and_unreachable_on_the_others():
    rows = [
        {"world": "circles-0.1-1", "family": "circles", "mode": "map", "solvable": True, "outcome": "reached",
         "time_s": 30.0, "min_clearance_m": 0.2},
        {"world": "circles-0.1-2", "family": "circles", "mode": "map", "solvable": True, "outcome": "stalled",
         "time_s": None, "min_clearance_m": 0.1},
        {"world": "circles-0.2-1", "family": "circles", "mode": "map", "solvable": False, "outcome": "unreachable",
         "time_s": None, "min_clearance_m": 0.3},
        {"world": "rooms-0.4-1", "family": "rooms", "mode": "scan", "solvable": False, "outcome": "stalled",
         "time_s": None, "min_clearance_m": 0.3},
    ]  # fmt: skip
    circles, rooms = world_table(rows)
    assert (circles["solvable"], circles["reached"], circles["unreachable said"]) == ("2 of 3", "1 of 2", "1 of 1")
    assert circles["stalled"] == 1 and circles["median time s"] == 30.0 and circles["min clearance m"] == 0.1
    assert rooms["unreachable said"] == "0 of 1"
    assert failures(rows) == [
        {"world": "circles-0.1-2", "solvable": True, "map": "stalled"},
        {"world": "rooms-0.4-1", "solvable": False, "scan": "stalled"},
    ]

"""``apfnav sweep``'s pure parts: --set parsing (every bad name or value refused up front) and the grid."""

import pytest

from apfnav.services.graph import GraphSettings
from apfnav.tools.sweep import cells, parse_set


def test_a_set_names_a_settings_field_and_converts_each_value_to_its_type():
    axis = parse_set("apf.k_rep=0.1,0.2,0.4")
    assert (axis.sections, axis.field, axis.values) == (("planner",), "k_rep", (0.1, 0.2, 0.4))
    assert parse_set("lyapunov.k1=20,40").values == (20.0, 40.0)  # ints become the field's float
    assert parse_set("apf.vortex=true,false").values == (True, False)
    assert parse_set("sim.rate_hz=30").sections == ("sim",)


def test_a_set_takes_the_flags_field_names_without_a_section_and_profile_sets_both():
    assert parse_set("k1=20").sections == ("controller",)
    for written in ("q_star_m", "q-star-m", "--q-star-m", "apf.q_star_m"):
        axis = parse_set(f"{written}=0.4,0.5")
        assert (axis.sections, axis.field, axis.values) == (("planner",), "q_star_m", (0.4, 0.5))
    assert parse_set("k_att=none,20").values == (None, 20.0)  # none: the profile's, as --k-att none
    profile = parse_set("profile=paper")
    assert profile.sections == ("planner", "controller") and profile.name == "profile"
    assert parse_set("apf.profile=paper").sections == ("planner",)


def test_every_planner_controller_and_sim_flag_is_a_set_field():
    """Each flag the members take (generated from their Structs) names a field --set accepts, as written."""
    import argparse

    from apfnav.services.graph import add_settings_arguments

    parser = argparse.ArgumentParser()
    add_settings_arguments(parser, sim=True)
    flags = [o for a in parser._actions for o in a.option_strings if a.help != argparse.SUPPRESS]
    for flag in flags:
        if flag in ("-h", "--help", "--profile", "--obstacles", "--localize"):
            continue  # --profile is sweep's own flag as well; the obstacle source and localizing are graph settings
        value = "true" if flag.startswith("--no-") else "1"
        field = flag.removeprefix("--no-") if flag.startswith("--no-") else flag
        assert parse_set(f"{field}={value}").field == field.removeprefix("--").replace("-", "_"), flag


def test_a_former_spelling_is_accepted_with_a_note(capsys):
    assert parse_set("apf.q_star=0.5").field == "q_star_m"
    assert capsys.readouterr().err == "apfnav sweep: --set q_star is now q_star_m\n"


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("apf.k_rep", "write FIELD=V1,V2"),
        ("=0.1", "write FIELD=V1,V2"),
        ("planner.k_rep=0.1", "section 'planner' is not one of apf, lyapunov, sim"),
        ("apf.k_repulsion=0.1", "apf has no field 'k_repulsion'"),
        ("k_repulsion=0.1", "apf or lyapunov or sim has no field 'k_repulsion'"),
        ("apf.k1=20", "apf has no field 'k1'"),
        ("apf.k_rep=abc", "Expected `float | null`, got `str`"),
        ("apf.k_rep=-0.1", "Expected `float` > 0.0"),  # the bound PlannerSettings declares
        ("lyapunov.stop_distance_m=-1", "Expected `float` >= 0.0"),
        ("sim.rate_hz=0", "Expected `float` > 0.0"),
        ("apf.k_rep=1e999", "Expected `float | null`, got `str`"),  # JSON has no infinity: not a number
        ("apf.vortex=maybe", "Expected `bool`"),
        ("k_rep=", "no values"),
    ],
)
def test_a_bad_set_is_refused_with_what_is_wrong(text, reason):
    with pytest.raises(ValueError, match=reason.replace("(", r"\(").replace(")", r"\)")):
        parse_set(text)


def test_the_grid_is_every_combination_on_every_scenario():
    axes = [parse_set("apf.k_rep=0.1,0.2,0.4"), parse_set("lyapunov.k1=20,40")]
    grid = cells(["paper_obstacle", "narrow_gap"], axes, GraphSettings(obstacles="scan"))
    assert len(grid) == 12
    scenario, values, settings = grid[5]
    assert (scenario, values) == ("paper_obstacle", {"apf.k_rep": 0.4, "lyapunov.k1": 40.0})
    assert (settings.planner.k_rep, settings.controller.k1, settings.obstacles) == (0.4, 40.0, "scan")
    assert settings.planner.k_att == GraphSettings().planner.k_att  # the rest stays at the defaults
    assert [values for _, values, _ in cells(["u_trap"], [], GraphSettings())] == [{}]

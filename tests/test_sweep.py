"""``apfnav sweep``'s pure parts: --set parsing (every bad name or value refused up front) and the grid."""

import pytest

from apfnav.services.graph import GraphSettings
from apfnav.tools.sweep import cells, parse_set


def test_a_set_names_a_settings_field_and_converts_each_value_to_its_type():
    axis = parse_set("apf.k_rep=0.1,0.2,0.4")
    assert (axis.section, axis.field, axis.values) == ("planner", "k_rep", (0.1, 0.2, 0.4))
    assert parse_set("lyapunov.k1=20,40").values == (20.0, 40.0)  # ints become the field's float
    assert parse_set("apf.vortex=true,false").values == (True, False)
    assert parse_set("sim.rate_hz=30").section == "sim"


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("apf.k_rep", "write SECTION.FIELD=V1,V2"),
        ("k_rep=0.1", "write SECTION.FIELD=V1,V2"),
        ("planner.k_rep=0.1", "section 'planner' is not one of apf, lyapunov, sim"),
        ("apf.k_repulsion=0.1", "apf has no field 'k_repulsion'"),
        ("apf.k_rep=abc", "Expected `float | null`, got `str`"),
        ("apf.k_rep=-0.1", "Expected `float` > 0.0"),  # the bound PlannerSettings declares
        ("lyapunov.stop_distance_m=-1", "Expected `float` >= 0.0"),
        ("sim.rate_hz=0", "Expected `float` > 0.0"),
        ("apf.k_rep=1e999", "Expected `float | null`, got `str`"),  # JSON has no infinity: not a number
        ("apf.vortex=maybe", "Expected `bool`"),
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

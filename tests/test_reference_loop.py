"""The cores closed in one process (lockstep semantics) meet the suite's envelopes."""

import pytest

from apfnav.common.scenario import bundled_scenario_names, load_scenario
from apfnav.services.graph import GraphSettings, run_in_process
from tests.envelope import envelope_violations

NO_REMEDY_NEEDED = ["paper_no_obstacle", "paper_obstacle", "narrow_gap"]


@pytest.mark.parametrize("name", bundled_scenario_names())
def test_scenario_meets_its_envelope_with_the_remedies_on(name):
    scenario = load_scenario(name)
    summary = run_in_process(scenario)
    assert envelope_violations(summary, scenario) == []


@pytest.mark.parametrize("name", NO_REMEDY_NEEDED)
def test_scenario_meets_its_envelope_with_the_plain_khatib_field(name):
    scenario = load_scenario(name)
    summary = run_in_process(scenario, GraphSettings.without_remedies())
    assert envelope_violations(summary, scenario) == []


def test_goal_near_an_obstacle_needs_the_goal_factor():
    scenario = load_scenario("goal_near_obstacle")
    summary = run_in_process(scenario, GraphSettings.without_remedies())
    assert summary.outcome == "stalled"
    assert summary.final_position_error_m > 0.15  # settles short of the goal, as GNRON predicts


def test_the_paper_scenario_matches_design_numbers():
    summary = run_in_process(load_scenario("paper_obstacle"))
    assert 20.0 < summary.time_to_goal_s < 24.0
    assert 1.10 < summary.path_length_m / load_scenario("paper_obstacle").straight_line_m < 1.18
    assert 0.11 < summary.min_clearance_m < 0.15

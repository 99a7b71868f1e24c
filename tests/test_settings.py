"""Flags generated from the members' settings Structs, and one spelling of the scenario for every member."""

import argparse

import msgspec
import pytest

from apfnav.common.settings import add_struct_arguments, struct_argv, struct_from_args
from apfnav.services.apf.core import PlannerSettings
from apfnav.services.graph import GraphSettings, add_settings_arguments, settings_from_args
from apfnav.services.lyapunov.core import ControllerSettings
from apfnav.services.sim.core import SimConfig
from apfnav.tools.launch import member_argv

NOT_DEFAULT = [
    PlannerSettings(profile="paper", goal_factor=False, vortex=False, k_att=12.5, q_star_m=0.45),
    PlannerSettings(stall_detection=False, k_rep=0.35),
    ControllerSettings(profile="paper", stop_distance_m=0.0, planner="apf_b", k1=20.0, k2=8.0),
    SimConfig(rate_hz=30.0, linear_accel_max_mps2=None, angular_accel_max_rad_s2=3.5, cmd_timeout_s=0.25),
    SimConfig(v_max_mps=0.22, omega_max_rad_s=2.84),
]


def parser_of(struct_type):
    parser = argparse.ArgumentParser(exit_on_error=False)
    add_struct_arguments(parser, struct_type)
    return parser


@pytest.mark.parametrize("settings", NOT_DEFAULT, ids=lambda s: type(s).__name__)
def test_the_argv_a_struct_gives_parses_back_to_the_same_struct(settings):
    struct_type = type(settings)
    argv = struct_argv(settings)
    assert struct_from_args(struct_type, parser_of(struct_type).parse_args(argv)) == settings
    assert struct_argv(struct_type()) == []  # the defaults need no flag
    assert struct_from_args(struct_type, parser_of(struct_type).parse_args([])) == struct_type()


def test_every_field_is_a_flag_named_after_it_with_its_description_as_help():
    for struct_type in (PlannerSettings, ControllerSettings, SimConfig):
        text = parser_of(struct_type).format_help()
        for field in msgspec.structs.fields(struct_type):
            flag = "--" + field.name.replace("_", "-")
            assert flag in text or "--no-" + field.name.replace("_", "-") in text, (struct_type, flag)
    planner_help = " ".join(parser_of(PlannerSettings).format_help().split())  # argparse wraps the lines
    assert "influence distance of the obstacles, m (smooth 0.6, paper 0.5)" in planner_help


def test_former_spellings_are_still_accepted():
    assert parser_of(PlannerSettings).parse_args(["--q-star", "0.7"]).q_star_m == 0.7
    assert parser_of(ControllerSettings).parse_args(["--stop-distance", "0.1"]).stop_distance_m == 0.1
    assert parser_of(SimConfig).parse_args(["--angular-accel-limit", "2"]).angular_accel_max_rad_s2 == 2.0


@pytest.mark.parametrize(
    ("struct_type", "argv", "says"),
    [
        (PlannerSettings, ["--k-rep", "-1"], "must be > 0"),
        (PlannerSettings, ["--k-rep", "inf"], "must be finite"),
        (PlannerSettings, ["--k-att", "strong"], "is not a number"),
        (ControllerSettings, ["--stop-distance-m", "10"], "must be < 10"),
        (SimConfig, ["--rate-hz", "0"], "must be > 0"),
        (PlannerSettings, ["--profile", "fast"], "invalid choice"),
    ],
)
def test_a_bad_value_is_refused_naming_the_bound(struct_type, argv, says):
    with pytest.raises(argparse.ArgumentError, match=says):
        parser_of(struct_type).parse_args(argv)


def test_none_turns_an_optional_limit_off():
    assert parser_of(SimConfig).parse_args(["--linear-accel-max-mps2", "none"]).linear_accel_max_mps2 is None


def test_a_composed_graph_s_flags_give_the_settings_its_argv_came_from():
    settings = GraphSettings(
        sim=SimConfig(angular_accel_max_rad_s2=3.0),
        planner=PlannerSettings(profile="paper", vortex=False, k_rep=0.4),
        controller=ControllerSettings(profile="paper", k1=30.0),
        obstacles="scan",
    )
    argv = member_argv("composed", "paper_obstacle", [], settings)
    own = argv[argv.index("paper_obstacle") + 1 :]
    parser = argparse.ArgumentParser()
    add_settings_arguments(parser, sim=True)
    assert settings_from_args(parser.parse_args(own), sim=True) == settings


@pytest.mark.parametrize("command", ["sim", "apf", "lyapunov", "composed"])
def test_every_member_takes_the_scenario_positional_or_as_a_flag(command):
    from apfnav.cli import COMMANDS, _module

    def parse(*argv):
        parser = argparse.ArgumentParser()
        _module(command).add_arguments(parser)
        assert COMMANDS[command]
        return parser.parse_args(list(argv))

    assert parse("narrow_gap").scenario == "narrow_gap"
    assert parse("--scenario", "narrow_gap").scenario == "narrow_gap"
    assert parse("--scenario", "narrow_gap", "--ns", "r2").scenario == "narrow_gap"  # not reset by the positional

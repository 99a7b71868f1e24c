"""``apfnav report``: titles, units, routes, limits, ψ, fleets and failures, on recordings the real bridge core writes.

The synthetic recordings go through :class:`BridgeCore` (and, for a fleet, the bridge's
:func:`fleet_entity`) into a real .rrd, so the report reads what a live run's recording holds;
one slow test reads a recording of a real lockstep run.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rerun", reason="the viewer extra (pip install 'apfnav[viewer]')")
matplotlib = pytest.importorskip("matplotlib")
matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import rerun as rr  # noqa: E402

from apfnav.common.messages import (  # noqa: E402
    DesiredPose,
    Goal,
    ObstacleMap,
    Odometry,
    RoutePlan,
    RunSummary,
    Twist,
    Workspace,
)
from apfnav.common.processes import apfnav_argv  # noqa: E402
from apfnav.common.scenario import load_world  # noqa: E402
from apfnav.common.world import MoverPaths  # noqa: E402
from apfnav.services.rerun_bridge.core import TIMELINE, BridgeCore, LogItem  # noqa: E402
from apfnav.services.rerun_bridge.service import fleet_entity  # noqa: E402
from apfnav.tools import report  # noqa: E402

UNITS = re.compile(r"\[[^\]]+\]")
STEPS = 60
DT = 0.02


def _summary(outcome: str = "reached", time_to_goal_s: float | None = 1.18) -> RunSummary:
    return RunSummary(
        scenario="synthetic",
        outcome=outcome,
        time_to_goal_s=time_to_goal_s,
        sim_time_s=STEPS * DT,
        path_length_m=1.0,
        min_clearance_m=0.3,
        final_position_error_m=0.01,
        final_heading_rad=0.0,
        final_x=1.0,
        final_y=1.0,
        collisions=0,
        stalls=0,
        steps=STEPS,
        wall_time_s=1.0,
        steps_per_s=60.0,
        loop_latency_us=None,
        detail="controller reports the robot at rest within the goal tolerance",
    )


def _obstacle_map() -> ObstacleMap:
    return ObstacleMap(
        workspace=Workspace(x_min=0.0, x_max=6.0, y_min=0.0, y_max=5.0),
        xs=[2.5],
        ys=[1.6],
        radii=[0.4],
        wall_x1=[4.5],
        wall_y1=[3.0],
        wall_x2=[4.5],
        wall_y2=[4.5],
    )


def robot_run(
    core: BridgeCore,
    *,
    offset: float = 0.0,
    routes: bool = True,
    desired: bool = True,
    psi: float = 1e-12,
    summary: RunSummary | None = None,
) -> list[LogItem]:
    """One robot's run through the bridge core: map, goal, a route, odometry, desired poses, commands."""
    items = core.on_obstacles(_obstacle_map()) + core.on_goal(Goal(x=3.0, y=3.0 + offset))
    if routes:
        xs = list(np.linspace(0.5, 3.0, 12))
        items += core.on_route(RoutePlan(stamp=0.0, version=1, mode="route", xs=xs, ys=[0.5 + offset + x for x in xs]))
    for k in range(STEPS):
        t = k * DT
        x, y = 0.5 + 0.04 * k, 0.5 + offset + 0.04 * k
        items += core.on_odom(Odometry(stamp=t, x=x, y=y, theta=math.pi / 4, v=0.2, omega=0.05 * math.sin(k)))
        if desired:
            route = {"route_mode": "route", "subgoal_x": x + 0.7, "subgoal_y": y + 0.7} if routes else {}
            items += core.on_desired(DesiredPose(stamp=t, x=x + 0.004, y=y + 0.004, theta=math.pi / 4, **route))
        twist = Twist(
            stamp=t,
            v=min(0.26, 0.01 * k),
            omega=0.3 * math.sin(0.2 * k + offset),
            d=0.0065 * (1 - k / STEPS),
            alpha=0.5 * math.exp(-k / 10),
            psi=psi,
            lyapunov_v=0.1 * math.exp(-k / 10),
        )
        items += core.on_command(twist)
    return items + (core.on_summary(summary) if summary is not None else [])


def write_rrd(path: Path, items: list[LogItem]) -> Path:
    """Log ``items`` as the bridge's worker does, into a .rrd file."""
    stream = rr.RecordingStream("apfnav-test")
    stream.save(str(path))
    for item in items:
        if item.static:
            stream.log(item.entity_path, item.archetype, static=True)
        else:
            stream.set_time(TIMELINE, duration=item.time_s or 0.0)
            stream.log(item.entity_path, item.archetype)
    stream.flush()
    stream.disconnect()
    return path


def fleet_items(names: tuple[str, ...] = ("r1", "r2", "r3")) -> list[LogItem]:
    """A fleet's recording as the bridge writes it: each robot under its name, the world once, the summaries."""
    items: list[LogItem] = []
    for i, name in enumerate(names):
        own = robot_run(BridgeCore(0.22), offset=0.8 * i, summary=_summary(time_to_goal_s=1.0 + i / 10))
        items += [e for e in (fleet_entity(item, name, i == 0) for item in own) if e is not None]
    return items + BridgeCore().on_summary(_summary(time_to_goal_s=1.2))


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> dict[str, report.Recording]:
    folder = tmp_path_factory.mktemp("recordings")
    movers = MoverPaths.of(load_world("crossing_mover"))
    made = {
        "smooth": robot_run(BridgeCore(0.22, movers), summary=_summary()),
        "paper": robot_run(BridgeCore(0.22), routes=False, psi=0.0, summary=_summary("stalled", None)),
        "bare": robot_run(BridgeCore(0.22), routes=False, desired=False),
        "psi": robot_run(BridgeCore(0.22), routes=False, psi=0.3, summary=_summary()),
        "fleet": fleet_items(),
        "map_only": BridgeCore().on_obstacles(_obstacle_map()),
    }
    return {name: report.read_recording(write_rrd(folder / f"{name}.rrd", items)) for name, items in made.items()}


@pytest.fixture(scope="module")
def recording_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("files")
    return {
        "smooth": write_rrd(folder / "demo_run.rrd", robot_run(BridgeCore(0.22), summary=_summary())),
        "fleet": write_rrd(folder / "fleet_demo.rrd", fleet_items()),
        "map_only": write_rrd(folder / "map_only.rrd", BridgeCore().on_obstacles(_obstacle_map())),
    }


def _axes_of(fig: plt.Figure) -> list[plt.Axes]:
    return [ax for ax in fig.axes if ax.get_visible()]


def _legend_labels(ax: plt.Axes) -> list[str]:
    legend = ax.get_legend()
    return [text.get_text() for text in legend.get_texts()] if legend is not None else []


def _data_lines(ax: plt.Axes) -> list:
    """The plotted series of a panel: not the dashed limits nor the dotted goal-reached line."""
    return [line for line in ax.get_lines() if line.get_linestyle() == "-" and len(line.get_xdata()) > 2]


def _figures(rec: report.Recording, name: str = "demo") -> dict[str, plt.Figure | None]:
    info = report.run_info(rec, fallback=name)
    return {
        "trajectory": report.trajectory_figure(rec, info) if report.robot_names(rec) else None,
        "errors": report.errors_figure(rec, info),
        "velocities": report.velocities_figure(rec, info),
    }


# -- what the titles say ---------------------------------------------------------------------------
def test_titles_name_the_scenario_the_profile_and_the_outcome(recordings):
    for which, profile, outcome in (
        ("smooth", "smooth profile", "reached in 1.18 s"),
        ("paper", "paper profile", "stalled"),
        ("bare", "profile unknown", "outcome unknown"),
    ):
        for kind, fig in _figures(recordings[which], "demo_run").items():
            title = fig.axes[0].get_title(loc="left")
            assert "demo_run" in title and profile in title and outcome in title, (which, kind, title)
            plt.close(fig)


def test_the_scenario_name_the_recording_carries_wins_over_the_file_name_but_not_over_title(recordings):
    rec = recordings["smooth"]
    rec_named = report.Recording(**{**rec.__dict__, "properties": {"name": "paper_obstacle", "profile": "paper"}})
    info = report.run_info(rec_named, fallback="file_stem")
    assert info.scenario == "paper_obstacle" and info.profile == "paper"  # a logged profile beats the deduction
    assert report.run_info(rec_named, title="mine", fallback="file_stem").scenario == "mine"
    assert report.run_info(rec, fallback="file_stem").scenario == "file_stem"  # a recording without the name property


def test_a_summary_line_parses_into_its_outcome():
    parsed = report.parse_summary_text("run over: reached (at rest within tolerance); time to goal 21.08 s")
    assert parsed == report.Outcome("reached", "at rest within tolerance", 21.08)
    assert parsed.text() == "reached in 21.08 s"
    stalled = report.parse_summary_text(
        "run over: stalled (planner reports a local minimum (no progress)); time to goal None s"
    )
    assert stalled is not None and stalled.time_to_goal_s is None and stalled.text() == "stalled"
    assert report.parse_summary_text("sim: finished outcome reached") is None


# -- units, legend, route, limits ------------------------------------------------------------------
def test_every_axis_has_units_and_every_legend_sits_outside_the_axes(recordings):
    for which in ("smooth", "fleet"):
        for kind, fig in _figures(recordings[which]).items():
            fig.canvas.draw()
            for ax in _axes_of(fig):
                if ax.get_xlabel():  # shared time axes: only the bottom one is labelled
                    assert UNITS.search(ax.get_xlabel()), (which, kind, ax.get_xlabel())
                assert UNITS.search(ax.get_ylabel()), (which, kind, ax.get_ylabel())
                if (legend := ax.get_legend()) is not None:
                    assert legend.get_window_extent().x0 >= ax.get_window_extent().x1, (which, kind)
            assert any(ax.get_xlabel() for ax in _axes_of(fig))
            plt.close(fig)


def test_the_map_shows_the_route_the_sub_goals_the_movers_and_the_obstacles(recordings):
    fig = _figures(recordings["smooth"])["trajectory"]
    labels = _legend_labels(fig.axes[0])
    for wanted in ("obstacles", "walls", "route", "sub-goal", "movers' tracks", "robot path", "start", "goal"):
        assert any(label.startswith(wanted) for label in labels), (wanted, labels)
    assert fig.axes[0].get_aspect() == 1.0
    plt.close(fig)
    paper = _figures(recordings["paper"])["trajectory"]
    assert not any("route" in label or "sub-goal" in label for label in _legend_labels(paper.axes[0]))
    plt.close(paper)


def test_the_command_panels_draw_the_speed_limits_dashed(recordings):
    fig = _figures(recordings["smooth"])["velocities"]
    v_ax, omega_ax = _axes_of(fig)
    v_max, omega_max = report.speed_limits()
    assert (v_max, omega_max) == (0.26, 1.82)  # the Waffle Pi's, SimConfig's defaults
    for ax, wanted in ((v_ax, {v_max}), (omega_ax, {omega_max, -omega_max})):
        dashed = {round(line.get_ydata()[0], 6) for line in ax.get_lines() if line.get_linestyle() == "--"}
        assert dashed == wanted
    assert v_ax.get_ylabel() == "v [m/s]" and omega_ax.get_ylabel() == "ω [rad/s]"
    plt.close(fig)


def test_a_mover_is_drawn_where_it_came_closest_to_the_robot():
    t = np.linspace(0.0, 2.0, 21)
    mover = np.stack([np.full_like(t, 1.0), 2.0 - t], axis=1)  # down the line x = 1
    robot = np.stack([t, np.zeros_like(t)], axis=1)  # along the x axis
    t_near, mover_xy, robot_xy, distance = report.closest_approach(t, mover, t, robot)
    assert t_near == pytest.approx(1.5, abs=0.11) and distance == pytest.approx(math.hypot(0.5, 0.5), abs=0.1)
    assert mover_xy == pytest.approx([1.0, 2.0 - t_near]) and robot_xy == pytest.approx([t_near, 0.0])
    assert report.closest_approach(t + 10.0, mover, t, robot) is None  # no time in common


# -- ψ ---------------------------------------------------------------------------------------------
def test_psi_is_left_out_where_it_is_rounding_noise_and_masked_where_d_is_zero(recordings):
    t = np.arange(5) * DT
    assert report.psi_series(t, np.full(5, 0.005), np.full(5, 3e-12)) is None
    series = report.psi_series(t, np.array([0.0, 0.005, 0.005, 1e-9, 0.005]), np.full(5, 0.3))
    assert series is not None and np.isnan(series[1][[0, 3]]).all() and (series[1][[1, 2, 4]] == 0.3).all()

    noise = _figures(recordings["smooth"])["errors"]
    assert [ax.get_ylabel() for ax in _axes_of(noise)] == ["d [mm]", "α [rad]", "V [–]"]
    assert any("ψ not drawn" in text.get_text() for text in noise.texts)
    plt.close(noise)
    real = _figures(recordings["psi"])["errors"]
    assert [ax.get_ylabel() for ax in _axes_of(real)] == ["d [mm]", "α [rad]", "ψ [rad]", "V [–]"]
    plt.close(real)


# -- fleets ----------------------------------------------------------------------------------------
def test_a_fleet_gets_one_labelled_path_and_one_speed_line_per_robot(recordings):
    rec = recordings["fleet"]
    assert report.robot_names(rec) == ["r1", "r2", "r3"] and report.plotted_robots(rec) == ["r1", "r2", "r3"]
    figures = _figures(rec, "fleet_demo")
    trajectory = figures["trajectory"].axes[0]
    labels = _legend_labels(trajectory)
    assert [label.split(" ")[0] for label in labels if re.match(r"r\d ", label)] == ["r1", "r2", "r3"]
    assert "r2 (reached in 1.10 s)" in labels  # each robot's own summary
    path_colors = {tuple(line.get_color()) for line in _data_lines(trajectory) if line.get_linewidth() == 1.8}
    assert len(path_colors) == 3
    v_ax = _axes_of(figures["velocities"])[0]
    assert v_ax.get_ylabel() == "v [m/s]" and len(_data_lines(v_ax)) == 3
    assert [label.split(" ")[0] for label in _legend_labels(v_ax)][:3] == ["r1", "r2", "r3"]
    assert "reached in 1.20 s" in v_ax.get_title(loc="left")  # the world's summary
    for fig in figures.values():
        plt.close(fig)


def test_lines_that_coincide_are_named():
    t = np.arange(10.0)
    same = (t, np.sin(t))
    groups = report.coincident_groups({"r1": same, "r2": (t, np.sin(t) + 1e-5), "r3": (t, np.cos(t))})
    assert groups == [["r1", "r2"]]


# -- the command -----------------------------------------------------------------------------------
def _main(recording: Path, out: Path, *extra: str) -> int:
    parser = argparse.ArgumentParser()
    report.add_arguments(parser)
    return report.main(parser.parse_args([str(recording), "--out", str(out), *extra]))


def test_report_prints_the_paths_it_wrote_one_per_line(recording_files, tmp_path, capsys):
    assert _main(recording_files["smooth"], tmp_path / "solo") == 0
    out, err = capsys.readouterr()
    paths = [Path(line) for line in out.splitlines()]
    assert [p.name for p in paths] == ["trajectory.png", "errors.png", "velocities.png"] and err == ""
    for path in paths:
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size < 200_000
    assert _main(recording_files["fleet"], tmp_path / "fleet") == 0
    assert [Path(line).name for line in capsys.readouterr().out.splitlines()] == [
        "trajectory.png",
        "errors.png",
        "velocities.png",
    ]


@pytest.mark.parametrize("which", ["map_only", "missing"])
def test_a_recording_with_nothing_to_draw_fails_in_one_line_and_writes_nothing(
    which, recording_files, tmp_path, capsys
):
    path = recording_files.get(which, tmp_path / "missing.rrd")
    assert _main(path, tmp_path / "out") == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1 and err.startswith("apfnav report: ")
    assert ("nothing to draw" in err) if which == "map_only" else ("no such file" in err)
    assert not (tmp_path / "out").exists()


def test_write_report_refuses_a_recording_without_robots_or_plots(recordings, tmp_path):
    with pytest.raises(report.NothingToDrawError):
        report.write_report(recordings["map_only"], tmp_path / "out")
    assert not (tmp_path / "out").exists()


# -- a real run ------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def real_recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("real") / "run.rrd"  # not the scenario's name: the recording says it
    env = os.environ | {"APFNAV_LOG": "WARNING"}
    argv = apfnav_argv("run", "paper_no_obstacle", "--lockstep", "--quiet", "--record", str(path))
    done = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr[-2000:]
    return path


@pytest.mark.slow
def test_a_real_lockstep_recording_reports_with_its_outcome(real_recording, tmp_path):
    env = os.environ | {"APFNAV_LOG": "WARNING"}
    argv = apfnav_argv("report", str(real_recording), "--out", str(tmp_path))
    done = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert [Path(line).name for line in done.stdout.splitlines()] == ["trajectory.png", "errors.png", "velocities.png"]
    recording = report.read_recording(real_recording)
    assert recording.properties == {"name": "paper_no_obstacle", "profile": "smooth"}  # what the bridge wrote
    info = report.run_info(recording, fallback=real_recording.stem)
    assert info.scenario == "paper_no_obstacle" and info.outcome is not None and info.outcome.outcome == "reached"
    assert info.profile == "smooth"


def test_keep_out_and_speed_zones_are_filled_under_the_paths(tmp_path):
    from apfnav.common.scenario import load_scenario
    from apfnav.services.rerun_bridge.core import scenario_items

    zones = [*scenario_items(load_scenario("keepout_detour")), *scenario_items(load_scenario("speed_zone"))]
    rec = report.read_recording(write_rrd(tmp_path / "zones.rrd", robot_run(BridgeCore(0.22)) + zones))
    fig = _figures(rec)["trajectory"]
    labels = _legend_labels(fig.axes[0])
    assert "keep-out zone" in labels and "speed zone" in labels
    filled = [p for p in fig.axes[0].patches if type(p).__name__ == "Polygon"]
    assert len(filled) == 2 and all(p.get_zorder() < 1 for p in filled)  # under the paths
    plt.close(fig)

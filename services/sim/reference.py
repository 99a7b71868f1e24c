"""The whole control loop in one process, with lockstep semantics and no transport.

Step k: odometry k → APF desired pose → Lyapunov command → the sim applies it
for one period. This is exactly what a lockstep run over Zenoh does, so a
lockstep run of the real services must reproduce this trajectory bit for bit;
tests use it as the reference, and the benchmark as the "no transport" floor.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import msgspec

from apfnav.common.messages import DesiredPose, Odometry, RunSummary, Twist
from apfnav.common.scenario import Scenario
from apfnav.services.apf.core import ApfConfig, ApfPlanner
from apfnav.services.lyapunov.core import CollisionMonitor, Controller, LyapunovConfig
from apfnav.services.sim.core import RunRecorder, SimConfig, WaffleSim, step_episode

StepObserver = Callable[[Odometry, DesiredPose, Twist], None]


def run_in_process(
    scenario: Scenario,
    *,
    sim_config: SimConfig | None = None,
    apf_config: ApfConfig | None = None,
    lyapunov_config: LyapunovConfig | None = None,
    observer: StepObserver | None = None,
) -> RunSummary:
    """Run ``scenario`` to its end (reached, stalled, collision or time limit)."""
    sim = WaffleSim(scenario, sim_config)
    apf_config = apf_config or ApfConfig()
    planner = ApfPlanner(
        msgspec.structs.replace(
            apf_config, robot_radius_m=scenario.robot_radius, goal_tolerance_m=scenario.goal_tolerance_m
        )
    )
    planner.set_obstacle_map(scenario.obstacle_map())
    goal = scenario.goal_message()
    planner.set_goal(goal)
    monitor = CollisionMonitor(robot_radius_m=scenario.robot_radius)
    monitor.set_obstacle_map(scenario.obstacle_map())
    controller = Controller(lyapunov_config, monitor)
    controller.set_goal(goal)
    recorder = RunRecorder(scenario, scenario.goal_tolerance_m, period_s=sim.config.period_s)
    started = time.perf_counter()
    while recorder.outcome is None:
        odom = sim.odometry()
        desired = planner.step(odom)
        command = controller.command(odom, desired)
        if observer is not None:
            observer(odom, desired, command)
        step_episode(sim, recorder, command)
    wall = time.perf_counter() - started
    return recorder.summary(
        sim, wall_time_s=wall, steps_per_s=sim.step_index / wall if wall else 0.0, clock="lockstep", speed=0.0
    )

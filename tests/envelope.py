"""Checking a run summary against a scenario's expected envelope (shared by the tests)."""

from apfnav.common.messages import RunSummary
from apfnav.common.scenario import Scenario

#: Fields that depend on the machine's speed, not on the robot's motion.
TIMING_FIELDS = {"wall_time_s", "steps_per_s", "loop_latency_us", "lockstep_timeouts", "overruns", "pacing_lateness_us"}


def motion_of(summary: RunSummary) -> dict:
    """The summary without its timing fields: what must be identical between equivalent runs."""
    from apfnav.common.messages import summary_to_builtins

    def motion(fields: dict) -> dict:
        out = {k: v for k, v in fields.items() if k not in TIMING_FIELDS}
        if out.get("robots"):  # a fleet's: each robot's own summary without its timing too
            out["robots"] = {name: motion(robot) for name, robot in out["robots"].items()}
        return out

    return motion(summary_to_builtins(summary))


def expected_outcome(scenario: Scenario, profile: str = "smooth") -> str:
    """The outcome ``profile`` must reach on ``scenario`` (:meth:`Expected.outcome_for`)."""
    assert scenario.expected is not None, f"{scenario.name} has no [expected] section"
    return scenario.expected.outcome_for(profile)


def envelope_violations(summary: RunSummary, scenario: Scenario, profile: str = "smooth") -> list[str]:
    """Every way ``summary`` (a run of ``profile``) misses ``scenario.expected`` (empty: it meets it)."""
    expected = scenario.expected
    assert expected is not None, f"{scenario.name} has no [expected] section"
    assert summary is not None, "no summary"
    problems = []
    outcome = expected_outcome(scenario, profile)
    if summary.outcome != outcome:
        problems.append(f"outcome {summary.outcome} != {outcome} ({summary.detail})")
    if summary.collisions:
        problems.append(f"{summary.collisions} collisions")
    if outcome == "reached":
        ttg = summary.time_to_goal_s
        if ttg is None or (expected.max_time_s is not None and ttg > expected.max_time_s):
            problems.append(f"time to goal {ttg} > {expected.max_time_s}")
        if summary.final_position_error_m > expected.goal_tolerance_m:
            problems.append(f"final error {summary.final_position_error_m} > {expected.goal_tolerance_m}")
    elif expected.max_time_s is not None and summary.sim_time_s > expected.max_time_s:
        problems.append(f"{outcome} reported at {summary.sim_time_s} s > {expected.max_time_s}")
    # No clearance (None): nothing was ever near, which meets any clearance.
    if expected.min_clearance_m is not None and summary.min_clearance_m is not None:
        if summary.min_clearance_m < expected.min_clearance_m:
            problems.append(f"clearance {summary.min_clearance_m} < {expected.min_clearance_m}")
    if expected.max_keepout_violations is not None and summary.keepout_violations > expected.max_keepout_violations:
        problems.append(f"{summary.keepout_violations} keep-out violations > {expected.max_keepout_violations}")
    if expected.max_speed_in_zone_mps is not None:
        fastest = max(summary.max_speed_in_zones_mps or [0.0])
        if fastest > expected.max_speed_in_zone_mps:
            problems.append(f"speed in a zone {fastest} > {expected.max_speed_in_zone_mps}")
    if expected.waypoints_reached is not None:
        reached = sum(w.reached_at_s is not None for w in summary.waypoints or [])
        if reached < expected.waypoints_reached:
            problems.append(f"{reached} waypoints reached < {expected.waypoints_reached}")
    return problems

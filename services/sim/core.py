"""Waffle Pi kinematics, world and run bookkeeping: the sim's pure core (no I/O, no clock).

The plant is the unicycle ẋ = v cos φ, ẏ = v sin φ, φ̇ = ω, integrated exactly
under a zero-order hold of (v, ω) over each period ((G4) :func:`~apfnav.common.geometry.arc_step`);
collisions and clearances are (G1)–(G3) of :mod:`apfnav.common.geometry`, to circles,
walls, movers (placed at each sim time by :mod:`apfnav.common.world`) and the bounds. Commands
are limited to the Waffle Pi's 0.26 m/s and 1.82 rad/s and, optionally, to an
acceleration limit (1.0 m/s² linear, as in the TurtleBot3 Gazebo diff drive).
A command is in force for ``cmd_timeout_s`` of sim time from the odometry it answers, then replaced by
a stop, like the firmware's 500 ms motor timeout: a controller that lags that far behind stops its robot
(a command computed from where the robot was half a second ago is not driven as if it were fresh).

(D1) Wheel odometry with ``[odometry]`` error: the odometry pose is integrated by the same arc step
     from its own pose with the measured speed v(1 + ε) (ε the scale error) and the true ω, then
     a random walk is added: each axis of the position N(0, σ_p² |Δs|), the heading N(0, σ_θ² |Δs|),
     |Δs| the true distance of the step (σ per √m driven). It starts at the true start pose; it is
     what ``<ns>/odom`` carries, while the summary measures the truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Annotated, Literal

import msgspec
import numpy as np

from apfnav.common.geometry import arc_step, bounds_clearance, circle_clearances, wrap_angle
from apfnav.common.messages import (
    ErrorPercentiles,
    Goal,
    GoalSummary,
    LaserScan,
    Odometry,
    Outcome,
    RunSummary,
    Twist,
    WaypointResult,
)
from apfnav.common.obstacles import Obstacles
from apfnav.common.scenario import OdometryError, Scenario
from apfnav.common.settings import Positive
from apfnav.common.stats import LatencySketch, error_percentiles, stop_turning
from apfnav.common.world import MoverPaths
from apfnav.common.zones import ZoneWatch
from apfnav.services.sim.lidar import LidarModel


class SimConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Sim parameters, and the sim's flags (:mod:`apfnav.common.settings`); defaults are the TurtleBot3
    Waffle Pi's."""

    rate_hz: Annotated[float, msgspec.Meta(gt=0.0, le=10_000.0, description="odometry/step rate, Hz")] = 50.0
    v_max_mps: Annotated[float, msgspec.Meta(gt=0.0, description="linear speed limit, m/s")] = 0.26
    omega_max_rad_s: Annotated[float, msgspec.Meta(gt=0.0, description="angular speed limit, rad/s")] = 1.82
    linear_accel_max_mps2: Annotated[
        Positive | None, msgspec.Meta(description="linear acceleration limit, m/s² (none: unlimited)")
    ] = 1.0
    angular_accel_max_rad_s2: Annotated[
        Positive | None,
        msgspec.Meta(
            description="angular acceleration limit, rad/s² (none: unlimited)",
            extra={"aliases": ["--angular-accel-limit"]},
        ),
    ] = None
    cmd_timeout_s: Annotated[
        float, msgspec.Meta(gt=0.0, description="sim seconds without a valid cmd_vel before the robot stops")
    ] = 0.5

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


def _limit(value: float, limit: float) -> float:
    return max(-limit, min(limit, value))


def _slew(target: float, current: float, max_change: float | None) -> float:
    if max_change is None:
        return target
    return current + _limit(target - current, max_change)


@dataclass
class RobotState:
    x: float
    y: float
    theta: float
    v: float = 0.0
    omega: float = 0.0


@dataclass
class Clearances:
    """The body's clearances at one pose and time, metres (inf: nothing of that kind)."""

    circles: float
    walls: float
    movers: float
    bounds: float
    #: The other robots of a fleet (inf alone).
    robots: float = math.inf

    @property
    def obstacles(self) -> float:
        """What the summary's min_clearance_m covers: circles, walls, movers and the other robots."""
        return min(self.circles, self.walls, self.movers, self.robots)

    def touched(self) -> str | None:
        """What the body overlaps, if anything."""
        kinds = (("an obstacle", self.circles), ("a wall", self.walls), ("a mover", self.movers))
        for name, value in (*kinds, ("another robot", self.robots)):
            if value < 0.0:
                return name
        return "the workspace bound" if self.bounds < 0.0 else None


@dataclass
class StepResult:
    """What one step did."""

    collided: bool
    clearances: Clearances
    #: A mover walked into the body while it stood or moved away (not the robot's doing): it is held.
    struck: bool = False


@dataclass
class Proposal:
    """Where one period under the command in force would take the body (not yet taken)."""

    x: float
    y: float
    theta: float
    v: float
    omega: float
    clearances: Clearances
    #: What touching means on this step (:meth:`WaffleSim._contact`): ``collision``, ``struck`` or None.
    contact: Literal["collision", "struck"] | None = None


#: True positions kept by stamp for a localizer's poses on the map to be measured against (they come a step
#: or two after their odometry).
TRUTHS_KEPT = 64


class PoseErrors:
    """How far the poses a robot was given lay from the truth: its odometry's at every step (with (D1)), and
    a localizer's poses on the map (``<ns>/map_pose``), each against the truth at its stamp (they come a
    step or two after their odometry; the last few truths are kept). The summary reports the localizer's
    when there are any."""

    def __init__(self) -> None:
        self.odometry: list[float] = []
        self.map_pose: list[float] = []
        self._truths: dict[float, tuple[float, float]] = {}

    def truth(self, stamp: float, x: float, y: float) -> None:
        self._truths[stamp] = (x, y)
        if len(self._truths) > TRUTHS_KEPT:
            del self._truths[next(iter(self._truths))]

    def note_map_pose(self, pose: Odometry) -> None:
        truth = self._truths.get(pose.stamp)
        if truth is not None:
            self.map_pose.append(math.hypot(pose.x - truth[0], pose.y - truth[1]))

    def percentiles(self) -> ErrorPercentiles | None:
        return error_percentiles(self.map_pose or self.odometry)


class WheelOdometry:
    """(D1): the drifting odometry pose, stepped with the true motion of each period."""

    def __init__(self, error: OdometryError, x: float, y: float, theta: float) -> None:
        self.error = error
        self.x, self.y, self.theta = x, y, theta
        self.v = 0.0
        self._rng = np.random.default_rng(error.seed)

    def step(self, v: float, omega: float, dt: float) -> None:
        """One period at true speed ``v`` and turn rate ``omega``."""
        e = self.error
        self.v = v * (1.0 + e.scale_error)
        self.x, self.y, self.theta = arc_step(self.x, self.y, self.theta, self.v, omega, dt)
        noise = self._rng.standard_normal(3) * math.sqrt(abs(v) * dt)
        self.x += e.noise_m_per_sqrt_m * float(noise[0])
        self.y += e.noise_m_per_sqrt_m * float(noise[1])
        self.theta += e.heading_noise_rad_per_sqrt_m * float(noise[2])


#: The other robots of a fleet as seen by one of them: (xs, ys, radii), metres.
Others = tuple[np.ndarray, np.ndarray, np.ndarray]
NO_OTHERS: Others = (np.empty(0), np.empty(0), np.empty(0))


class WaffleSim:
    """The world of one scenario and the robot in it, advanced one period per :meth:`step`."""

    def __init__(self, scenario: Scenario, config: SimConfig | None = None) -> None:
        self.scenario = scenario
        self.config = config or SimConfig()
        s = scenario.start
        self.state = RobotState(s.x, s.y, s.theta)
        self.step_index = 0
        self.world = Obstacles.of_map(scenario.obstacle_map(), scenario.robot_radius)
        self.movers = MoverPaths.of(scenario)
        self._last_command: Twist | None = None
        self._last_command_at_s = -math.inf
        #: Commands that arrived already out of force (``cmd_timeout_s`` after their odometry): a lagging graph.
        self.expired_commands = 0
        #: (D1) the wheel odometry when the scenario gives it error (None: odometry is the truth) ...
        self.wheels = None if scenario.odometry is None else WheelOdometry(scenario.odometry, s.x, s.y, s.theta)
        #: ... and how far the poses the robot was given lay from the truth.
        self.pose_errors = PoseErrors()
        self.collisions = 0
        #: Contacts a mover began with the body at rest or moving away, each counted once.
        self.struck = 0
        self._struck_now = False
        self.lidar = LidarModel(scenario)
        # The lidar rate in whole sim steps (LDS-01's 5 Hz at 50 Hz: every 10th step).
        self.scan_every_steps = max(1, round(self.config.rate_hz / scenario.lidar.rate_hz))
        self._scan: LaserScan | None = None
        #: A fleet staggers its robots' scans over the lidar period: this robot fires on steps ≡ phase.
        self.scan_phase = 0

    @property
    def stamp(self) -> float:
        """Sim time of the current state; k·dt exactly, so repeated runs stamp identically."""
        return self.step_index * self.config.period_s

    @property
    def fires_now(self) -> bool:
        """Does the lidar fire on the current step?"""
        return (self.step_index - self.scan_phase) % self.scan_every_steps == 0

    def scan(self, others: Others = NO_OTHERS) -> LaserScan | None:
        """The scan taken at the current step when the lidar fires on it (cast once per step), else None;
        ``others``: a fleet's other robots, moving circles to the lidar (body to body is the fleet's to judge)."""
        if not self.fires_now:
            return None
        if self._scan is None or self._scan.stamp != self.stamp:
            st = self.state
            mx, my = self.movers.positions(self.stamp)
            radii = self.movers.radii
            if others[0].size:
                ox, oy, oradii = others
                mx, my, radii = np.concatenate([mx, ox]), np.concatenate([my, oy]), np.concatenate([radii, oradii])
            self._scan = self.lidar.scan(self.stamp, st.x, st.y, st.theta, (mx, my, radii))
        return self._scan

    def odometry(self) -> Odometry:
        """What ``<ns>/odom`` carries: the true state, or (D1) the wheel odometry's pose and speed."""
        st, wheels = self.state, self.wheels
        if wheels is not None:
            self.pose_errors.truth(self.stamp, st.x, st.y)
            return Odometry(
                stamp=self.stamp, x=wheels.x, y=wheels.y, theta=wrap_angle(wheels.theta), v=wheels.v, omega=st.omega
            )
        return Odometry(stamp=self.stamp, x=st.x, y=st.y, theta=st.theta, v=st.v, omega=st.omega)

    def accept_command(self, command: Twist) -> None:
        """Take a validated cmd_vel (answering an odometry this sim published) as the command in force now,
        until ``cmd_timeout_s`` after the odometry it answers (in lockstep that odometry is now's)."""
        self._last_command = command
        self._last_command_at_s = min(command.stamp, self.stamp)
        if self._command_expired():
            self.expired_commands += 1  # it came too late to move the robot at all

    def drop_command(self) -> None:
        """Forget the command in force (its controller is gone): the robot decelerates to a stop."""
        self._last_command = None

    def _command_expired(self) -> bool:
        """Whether ``cmd_timeout_s`` of sim time has passed since the odometry the last command answers."""
        return self.stamp - self._last_command_at_s >= self.config.cmd_timeout_s - 1e-9

    def command_in_force(self) -> tuple[float, float]:
        """(v, ω) to apply this step: the last command, or a stop once it is older than the timeout."""
        if self._last_command is None or self._command_expired():
            return 0.0, 0.0
        return self._last_command.v, self._last_command.omega

    def _mover_clearance(self, x: float, y: float, t_s: float) -> float:
        """Smallest (G1) clearance to a mover where it is at sim time ``t_s`` (inf: none)."""
        if not self.movers.count:
            return math.inf
        mx, my = self.movers.positions(t_s)
        return float(np.min(circle_clearances(x - mx, y - my, self.movers.radii + self.scenario.robot_radius)[0]))

    def clearances(self, x: float, y: float, t_s: float) -> Clearances:
        """The body's clearances at (x, y) at sim time ``t_s`` (to other robots: inf; a fleet fills that in)."""
        world = self.world
        return Clearances(
            circles=world.circle_clearance(x, y),
            walls=world.wall_clearance(x, y),
            movers=self._mover_clearance(x, y, t_s),
            bounds=bounds_clearance(x, y, self.scenario.workspace, self.scenario.robot_radius),
        )

    def propose(self) -> Proposal:
        """Where one period under the command in force (limited, slewed, (G4)) takes the body, and its
        clearances there at the next step's time; nothing changes until :meth:`commit`."""
        cfg, st = self.config, self.state
        dt = cfg.period_s
        v_cmd, omega_cmd = self.command_in_force()
        v_cmd = _limit(v_cmd, cfg.v_max_mps)
        omega_cmd = _limit(omega_cmd, cfg.omega_max_rad_s)
        lin = None if cfg.linear_accel_max_mps2 is None else cfg.linear_accel_max_mps2 * dt
        ang = None if cfg.angular_accel_max_rad_s2 is None else cfg.angular_accel_max_rad_s2 * dt
        v = _slew(v_cmd, st.v, lin)
        omega = _slew(omega_cmd, st.omega, ang)
        x, y, theta = arc_step(st.x, st.y, st.theta, v, omega, dt)
        proposal = Proposal(x, y, theta, v, omega, self.clearances(x, y, (self.step_index + 1) * dt))
        proposal.contact = self._contact(proposal)
        return proposal

    def _contact(self, proposal: Proposal) -> Literal["collision", "struck"] | None:
        """What touching ``proposal``'s clearances mean: a collision (the robot moved into something), struck
        (only movers touch, and the step does not bring the body closer to any of them: at rest or moving
        away, a mover walked into it, and so on until they part), or None (no contact)."""
        clearances = proposal.clearances
        kind = clearances.touched()
        if kind is None:
            return None
        if kind != "a mover" or min(clearances.circles, clearances.walls, clearances.robots, clearances.bounds) < 0.0:
            return "collision"
        if self._struck_now:  # a mover passing through a struck body: the same contact until they part
            return "struck"
        st = self.state
        mx, my = self.movers.positions((self.step_index + 1) * self.config.period_s)
        reach = self.movers.radii + self.scenario.robot_radius
        touching = np.hypot(proposal.x - mx, proposal.y - my) < reach
        # Closing on a touching mover's centre (as it stands now) is the robot's doing.
        closing = (proposal.x - st.x) * (mx - st.x) + (proposal.y - st.y) * (my - st.y) > 1e-12
        return "collision" if bool(np.any(touching & closing)) else "struck"

    def commit(self, proposal: Proposal, collided: bool, struck: bool = False) -> StepResult:
        """Take the proposed step, or, on contact, stop where the body was (the last free pose). ``struck``
        (see :attr:`Proposal.contact`) is counted on its first step and the step is taken: it closes on nothing."""
        st = self.state
        self.step_index += 1
        if collided:
            self.collisions += 1
            st.v = st.omega = 0.0
            self._last_command = None
        else:
            self.struck += struck and not self._struck_now
            p = proposal
            st.x, st.y, st.theta, st.v, st.omega = p.x, p.y, p.theta, p.v, p.omega
        if self.wheels is not None:
            self.wheels.step(st.v, st.omega, self.config.period_s)
            self.pose_errors.odometry.append(math.hypot(self.wheels.x - st.x, self.wheels.y - st.y))
        self._struck_now = struck and not collided
        return StepResult(collided=collided, clearances=proposal.clearances, struck=self._struck_now)

    def hold(self) -> None:
        """A period at rest where the body is (a fleet robot whose run is over stays in the world)."""
        self.step_index += 1
        self.state.v = self.state.omega = 0.0

    def step(self) -> StepResult:
        """Advance one period under the command in force; a collision stops the robot at contact."""
        proposal = self.propose()
        return self.commit(proposal, proposal.contact == "collision", proposal.contact == "struck")


#: The end of a goal, as the run's outcome and detail (a succeeded goal ends the run ``reached``).
REACHED_DETAIL = "controller reports the robot at rest within the goal tolerance"
STALLED_DETAIL = "planner reports a local minimum (no progress)"
#: A canceled goal's run ends once the controller has brought the robot to rest (below these).
AT_REST_MPS = 1e-3
AT_REST_RAD_S = 1e-3


def outcome_of(target: Goal) -> tuple[Outcome, str]:
    """The run's outcome and detail when ``target`` says its goal ended."""
    if target.status == "succeeded":
        return "reached", REACHED_DETAIL
    if target.status == "canceled":
        return "canceled", target.reason or "canceled"
    head, _, detail = target.reason.partition(": ")
    if head == "stalled":
        return "stalled", STALLED_DETAIL
    if head == "unreachable":
        return "unreachable", detail or "planner reports the goal unreachable"
    return "error", target.reason or "aborted"


@dataclass
class GoalTrack:
    """One goal driven to, measured from the ground truth: its waypoints as the targets showed them."""

    goal_id: str | None
    began_at_s: float
    start_xy: tuple[float, float]
    points: list[Goal] = field(default_factory=list)
    reached_at_s: list[float | None] = field(default_factory=list)
    errors_m: list[float] = field(default_factory=list)
    path_length_m: float = 0.0
    time_to_goal_s: float | None = None
    state: str = "executing"
    ended_at_s: float | None = None
    reason: str = ""

    @property
    def target(self) -> Goal:
        return self.points[-1]

    def show(self, target: Goal, stamp: float) -> None:
        """The target now: a new waypoint is appended (the one before it was passed, if not reached)."""
        if self.points and target.waypoint == self.target.waypoint:
            self.points[-1] = target
            return
        if self.points and self.reached_at_s[-1] is None:
            self.reached_at_s[-1] = stamp  # passed through without coming within its tolerance
        self.points.append(target)
        self.reached_at_s.append(None)
        self.errors_m.append(math.inf)

    def step(self, x: float, y: float, step_m: float, stamp: float) -> None:
        self.path_length_m += step_m
        target = self.target
        error = math.hypot(x - target.x, y - target.y)
        self.errors_m[-1] = min(self.errors_m[-1], error)
        if error <= target.tolerance_m:
            if self.reached_at_s[-1] is None:
                self.reached_at_s[-1] = stamp
            if target.last and self.time_to_goal_s is None:
                self.time_to_goal_s = stamp

    def end(self, state: str, reason: str, stamp: float) -> None:
        if self.ended_at_s is None:
            self.state, self.reason, self.ended_at_s = state, reason, stamp
            if state == "succeeded" and self.reached_at_s and self.reached_at_s[-1] is None:
                self.reached_at_s[-1] = stamp

    def straight_m(self) -> float:
        """The straight legs from where it began through its waypoints."""
        xy = [self.start_xy, *((p.x, p.y) for p in self.points)]
        return sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(xy, xy[1:], strict=False))

    def summary(self, x: float, y: float) -> GoalSummary:
        straight = self.straight_m()
        waypoints = [
            WaypointResult(reached_at_s=None if t is None else round(t, 6), error_m=None if t is None else e)
            for t, e in zip(self.reached_at_s, self.errors_m, strict=True)
        ]
        return GoalSummary(
            goal_id=self.goal_id,
            state=self.state,  # type: ignore[arg-type]
            began_at_s=round(max(self.began_at_s, 0.0), 6),
            ended_at_s=None if self.ended_at_s is None else round(self.ended_at_s, 6),
            reason=self.reason,
            time_to_goal_s=None if self.time_to_goal_s is None else round(self.time_to_goal_s, 6),
            final_position_error_m=math.hypot(x - self.target.x, y - self.target.y),
            path_length_m=self.path_length_m,
            path_ratio=self.path_length_m / straight if self.state == "succeeded" and straight > 0 else None,
            waypoints=waypoints,
        )


@dataclass
class RunRecorder:
    """Accumulates the run summary of docs/contract/summary.md from the sim's ground truth, step by step.

    The navigator's targets (:meth:`record_target`) say which goal is driven and when it ends: the
    metrics of the goal (time to goal, final error, path ratio, each waypoint's time and error) follow
    the goals actually driven to, and the run ends when the last one ends (:func:`outcome_of`; a
    canceled one once the robot is at rest). Until a target comes the scenario's goal is measured.
    """

    scenario: Scenario
    goal_tolerance_m: float
    period_s: float = 0.02
    path_length_m: float = 0.0
    min_clearance_m: float = math.inf
    stalls: int = 0
    latencies: LatencySketch = field(default_factory=LatencySketch)
    #: Seconds spent nearly still (|v| < ``dwell_speed_mps``) away from the goal.
    dwell_time_s: float = 0.0
    dwell_speed_mps: float = 0.02
    #: Σ |Δv| over the run; divided by the time it gives the mean |Δv|/Δt (MRPB smoothness).
    total_abs_dv_mps: float = 0.0
    #: Σ |Δω| over the run (the angular counterpart).
    total_abs_domega_rad_s: float = 0.0
    #: Stop-and-turn (:func:`apfnav.common.stats.stop_turning`): each entry into the state counts once.
    stop_turn_events: int = 0
    _stop_turning: bool = False
    outcome: Outcome | None = None
    detail: str = ""
    goals: list[GoalTrack] = field(default_factory=list)
    zones: ZoneWatch | None = None
    _canceled: tuple[Outcome, str] | None = None

    def __post_init__(self) -> None:
        if self.zones is None:
            self.zones = ZoneWatch.of(self.scenario)

    @property
    def target(self) -> tuple[float, float, float]:
        """The point driven to now (x, y, tolerance): the current target's, or the scenario's goal."""
        if self.goals:
            t = self.goals[-1].target
            return t.x, t.y, t.tolerance_m
        return self.scenario.goal.x, self.scenario.goal.y, self.goal_tolerance_m

    @property
    def time_to_goal_s(self) -> float | None:
        return self.goals[-1].time_to_goal_s if self.goals else None

    def goal_distance(self, x: float, y: float) -> float:
        gx, gy, _ = self.target
        return math.hypot(x - gx, y - gy)

    def record_target(self, target: Goal, stamp: float, x: float, y: float) -> None:
        """The navigator's target in force from now: a new goal (the previous one, if still open, was
        preempted), its next waypoint, or its end (which ends the run)."""
        if self.outcome is not None or target.status == "idle" or target.goal_id is None and not target.drives:
            return
        track = self.goals[-1] if self.goals else None
        if track is None or target.goal_id != track.goal_id:
            if track is not None:
                track.end("canceled", f"preempted by goal {target.goal_id}", stamp)
            track = GoalTrack(target.goal_id, stamp, (x, y))
            self.goals.append(track)
        track.show(target, stamp)
        if target.drives:
            return
        track.end(target.status, target.reason, stamp)
        outcome, detail = outcome_of(target)
        if outcome == "stalled":
            self.stalls += 1
        if outcome == "canceled":
            self._canceled = (outcome, detail)  # ends once the robot is at rest
        else:
            self.finish(outcome, detail)

    def record_step(self, before: RobotState, after: RobotState, result: StepResult, stamp: float) -> None:
        step_m = math.hypot(after.x - before.x, after.y - before.y)
        self.path_length_m += step_m
        self.min_clearance_m = min(self.min_clearance_m, result.clearances.obstacles)
        self.total_abs_dv_mps += abs(after.v - before.v)
        self.total_abs_domega_rad_s += abs(after.omega - before.omega)
        _, _, tolerance = self.target
        distance = self.goal_distance(after.x, after.y)
        turning = stop_turning(after.v, after.omega, distance)
        self.stop_turn_events += turning and not self._stop_turning  # each entry into the state once
        self._stop_turning = turning
        if distance > tolerance and abs(after.v) < self.dwell_speed_mps:
            self.dwell_time_s += self.period_s
        if self.goals:
            self.goals[-1].step(after.x, after.y, step_m, stamp)
        self.zones.step(after.x, after.y, after.v)  # type: ignore[union-attr]
        if result.collided and self.outcome is None:
            self.finish("collision", f"body touched {result.clearances.touched()}")
        if self._canceled is not None and abs(after.v) < AT_REST_MPS and abs(after.omega) < AT_REST_RAD_S:
            self.finish(*self._canceled)

    def finish(self, outcome: Outcome, detail: str) -> None:
        if self.outcome is None:
            self.outcome, self.detail = outcome, detail

    def summary(
        self,
        sim: WaffleSim,
        *,
        wall_time_s: float,
        steps_per_s: float,
        clock: str,
        speed: float,
        lockstep_timeouts: int = 0,
        overruns: int = 0,
        pacing_lateness: LatencySketch | None = None,
    ) -> RunSummary:
        st = sim.state
        goals = [track.summary(st.x, st.y) for track in self.goals]
        last = goals[-1] if goals else None
        return RunSummary(
            scenario=self.scenario.name,
            outcome=self.outcome or "error",
            time_to_goal_s=None if self.time_to_goal_s is None else round(self.time_to_goal_s, 6),
            sim_time_s=round(sim.stamp, 6),
            path_length_m=self.path_length_m,
            min_clearance_m=self.min_clearance_m if math.isfinite(self.min_clearance_m) else None,
            final_position_error_m=self.goal_distance(st.x, st.y),
            final_heading_rad=st.theta,
            final_x=st.x,
            final_y=st.y,
            collisions=sim.collisions,
            struck=sim.struck,
            localization_error_m=sim.pose_errors.percentiles(),
            stalls=self.stalls,
            steps=sim.step_index,
            wall_time_s=round(wall_time_s, 3),
            steps_per_s=round(steps_per_s, 1),
            loop_latency_us=self.latencies.percentiles_us(),
            clock=clock,  # type: ignore[arg-type]
            speed=speed,
            lockstep_timeouts=lockstep_timeouts,
            overruns=overruns,
            dwell_time_s=round(self.dwell_time_s, 6),
            mean_abs_accel_mps2=self.total_abs_dv_mps / sim.stamp if sim.stamp > 0 else 0.0,
            pacing_lateness_us=None if pacing_lateness is None else pacing_lateness.percentiles_us(),
            detail=self.detail,
            stop_turn_events=self.stop_turn_events,
            mean_abs_angular_accel_rad_s2=self.total_abs_domega_rad_s / sim.stamp if sim.stamp > 0 else 0.0,
            path_ratio=last.path_ratio if last is not None else None,
            waypoints=last.waypoints if last is not None else None,
            goals=goals or None,
            keepout_violations=self.zones.keepout_violations,  # type: ignore[union-attr]
            max_speed_in_zones_mps=self.zones.max_speeds(),  # type: ignore[union-attr]
        )

"""The navigator's Zenoh shell: goals and cancels answered, targets, feedback and results put.

Keys (docs/contract/navigation.md): the queryables ``<ns>/navigate/goal`` (a :class:`NavigationGoal`
→ :class:`GoalResponse`) and ``<ns>/navigate/cancel`` (:class:`CancelGoal` → :class:`CancelResponse`);
the puts ``<ns>/navigate/feedback`` and ``<ns>/navigate/result`` (the latest result is also answered
as a query); the target on ``<ns>/goal`` (also answered as a query, for a late joiner). It listens to
the odometry, the controller's commands (their state is the controller's report), the planner's routes
and the liveliness of the planner and the controller; the decisions are the pure
:class:`~apfnav.services.navigator.core.Navigator`'s.

With a scenario the navigator starts each episode by driving its goal or mission (``--no-mission``:
it waits for goals), and checks goals against its map and keep-out zones; without one it checks them
against the sim's map (``<ns>/obstacles``). In real time a target is put when it changes (and again
every half second, for whoever joined late); with ``--lockstep`` the navigator answers every step:
the odometry and the command of stamp k, taken in that order, give the target put with
``decided_s`` k, which the sim waits for before its next odometry, as it waits for the command.
"""

from __future__ import annotations

import argparse
import threading
from collections import OrderedDict
from collections.abc import Callable

import msgspec

from apfnav.common.codec import (
    CANCEL_GOAL,
    NAVIGATION_GOAL,
    OBSTACLE_MAP,
    ODOMETRY,
    ROUTE,
    TWIST,
    Codec,
    InvalidMessageError,
    encode,
)
from apfnav.common.episode import StampOrder, remember
from apfnav.common.keys import NavigateKeys
from apfnav.common.messages import Goal, ObstacleMap, Odometry, RoutePlan, Twist
from apfnav.common.scenario import Scenario
from apfnav.common.service import ServiceSetup, ServiceShell, add_pose_argument, add_scenario_arguments, run_service
from apfnav.common.transport import Responder
from apfnav.common.zenoh_session import add_connection_args
from apfnav.services.fleet import add_fleet_arguments, names_a_fleet, run_fleet_member
from apfnav.services.navigator.core import GoalCheck, Navigator, Update

SERVICE = "navigator"
#: How often (wall time) the current target is put again, for members that joined late.
REPUBLISH_PERIOD_S = 0.5
#: Odometry and commands kept to pair by stamp in lockstep, and the answers given to recent steps.
PAIR_BUFFER = 64


class NavigatorService:
    """One robot's navigator over a service shell (or a fleet process's :class:`RobotShell`)."""

    def __init__(
        self,
        shell: ServiceShell,
        scenario: Scenario | None,
        robot: str,
        *,
        radius_m: float,
        lockstep: bool,
        mission: bool = True,
        members: tuple[str, str] = ("apf", "lyapunov"),
    ) -> None:
        self.shell = shell
        self.scenario = scenario
        self.robot = robot
        self.radius_m = radius_m
        self.lockstep = lockstep
        self.mission = mission and scenario is not None
        self.members = members
        self._lock = threading.Lock()
        self._check = GoalCheck.of_scenario(scenario) if scenario is not None else None
        self.navigator = self._new_navigator()
        self._stamps = StampOrder()
        self._odoms: OrderedDict[float, Odometry] = OrderedDict()
        self._commands: OrderedDict[float, Twist] = OrderedDict()
        self._answered: OrderedDict[float, Goal] = OrderedDict()  # lockstep: the target answering each step
        self._newest = -1.0  # the newest odometry's stamp ...
        self._previous = -1.0  # ... and the one before it
        keys, nav = shell.keys, NavigateKeys(shell.keys.namespace)
        self._target_out = shell.publisher(keys.goal)
        self._feedback_out = shell.publisher(nav.feedback)
        self._result_out = shell.publisher(nav.result, express=False)
        self._target = self._stamped(self.navigator.target, -1.0)
        self._result_payload: bytes | None = None
        shell.transport.serve(keys.goal, lambda: encode(self._target))
        shell.transport.serve(nav.result, lambda: self._result_payload)
        shell.transport.answer(nav.goal, self._answering(NAVIGATION_GOAL, lambda g, t: self.navigator.submit(g, t)))
        shell.transport.answer(nav.cancel, self._answering(CANCEL_GOAL, lambda c, t: self.navigator.cancel(c, t)))
        if scenario is None:
            shell.subscribe(keys.obstacles, OBSTACLE_MAP, self.on_obstacles)
            shell.fetch(keys.obstacles, OBSTACLE_MAP, self.on_obstacles)
        shell.subscribe(keys.route, ROUTE, self.on_route)
        shell.watch_alive(self.on_alive)
        shell.subscribe(keys.pose, ODOMETRY, self.on_odom)
        shell.subscribe(keys.cmd_vel, TWIST, self.on_command)
        self._put_target()
        self._update_state()
        threading.Thread(target=self._republish, name=f"{SERVICE}-republish", daemon=True).start()

    # -- the episode ---------------------------------------------------------------------------
    def _new_navigator(self) -> Navigator:
        navigator = Navigator(self._check)
        if self.mission:
            response = navigator.start(self.scenario.navigation_goal(self.robot))  # type: ignore[union-attr]
            if not response.accepted:
                self.shell.log.warning("the scenario's goal is refused: %s", response.reason)
        return navigator

    def _stamped(self, target: Goal, decided_s: float) -> Goal:
        return msgspec.structs.replace(target, decided_s=decided_s, lockstep=self.lockstep)

    def on_obstacles(self, obstacle_map: ObstacleMap) -> None:
        with self._lock:
            self._check = GoalCheck.of_map(obstacle_map, self.radius_m)
            self.navigator.check = self._check

    # -- what the graph reports ----------------------------------------------------------------
    def on_odom(self, odom: Odometry) -> None:
        with self._lock:
            if self._stamps.observe(odom.stamp):  # the sim started a new episode: nothing carries over
                self.navigator = self._new_navigator()
                self._odoms.clear()
                self._commands.clear()
                self._answered.clear()
                self._newest = self._previous = -1.0
                self._target = self._stamped(self.navigator.target, -1.0)
                self._put_target()
            if odom.stamp > self._newest:
                self._previous, self._newest = self._newest, odom.stamp
            if not self.lockstep:
                self._apply(self.navigator.on_odom(odom), odom.stamp)
                return
            remember(self._odoms, odom.stamp, odom, PAIR_BUFFER)
            command = self._commands.pop(odom.stamp, None)
            if command is not None:
                self._step(odom, command)

    def on_command(self, command: Twist) -> None:
        with self._lock:
            if not self.lockstep:
                self._apply(self.navigator.on_command(command), self._newest)
                return
            # Not a whole graph's answer: the sim re-sends odometry k, and a target decided at k now
            # would replace the one a planner still to answer k needs (decided before k).
            if not command.answers:
                return
            odom = self._odoms.get(command.stamp)
            if odom is None:
                remember(self._commands, command.stamp, command, PAIR_BUFFER)
                return
            self._step(odom, command)

    def _step(self, odom: Odometry, command: Twist) -> None:
        """Lockstep: odometry k then command k, answered by the target decided at k (again the same
        target to a re-sent step)."""
        answered = self._answered.get(odom.stamp)
        if answered is None:
            update = self.navigator.on_odom(odom)
            self._publish(update)
            self._publish(self.navigator.on_command(command))
            answered = self._stamped(self.navigator.target, odom.stamp)
            remember(self._answered, odom.stamp, answered, PAIR_BUFFER)
        self._target = answered
        self._put_target()

    def on_route(self, route: RoutePlan) -> None:
        with self._lock:
            self.navigator.on_route(route)

    def on_alive(self, service: str, alive: bool) -> None:
        if service not in self.members:
            return
        with self._lock:
            self.navigator.on_member(service, alive, max(self._newest, 0.0))

    # -- goals and cancels ---------------------------------------------------------------------
    def _answering(self, codec: Codec, act: Callable[[object, float], tuple[msgspec.Struct, Update]]) -> Responder:
        """A queryable's responder: decode the request (garbage is counted and gets no reply), ``act`` on
        it at the newest odometry's time, put what changed, reply with the response."""

        def respond(request: bytes | None) -> bytes | None:
            try:
                message = codec.decode(request or b"")
            except InvalidMessageError as exc:
                self.shell.board.error(f"{codec.message_type.__name__}: {exc}", rejected=True)
                return None
            with self._lock:
                response, update = act(message, self._newest)
                self._revise(update)
            self.shell.log.info("%s -> %s", type(message).__name__, msgspec.to_builtins(response))
            return encode(response)

        return respond

    def _revise(self, update: Update) -> None:
        """A goal or cancel changed the target between steps: put it now. In lockstep it is put as the
        answer to the step before the newest odometry, so it is in force for that odometry's answers
        not given yet (a graph waiting for a goal takes it at once), and every step after."""
        self._publish(update)
        if update.target_changed:
            decided = self._previous if self.lockstep else self._newest
            self._answered.clear()
            self._target = self._stamped(self.navigator.target, decided)
            self._put_target()
            self._update_state()

    # -- outputs -------------------------------------------------------------------------------
    def _apply(self, update: Update, decided_s: float) -> None:
        self._publish(update)
        if update.target_changed:
            self._target = self._stamped(self.navigator.target, decided_s)
            self._put_target()

    def _publish(self, update: Update) -> None:
        if update.feedback is not None:
            self._feedback_out.put(update.feedback)
        if update.result is not None:
            self._result_payload = encode(update.result)
            self._result_out.put(update.result)
            self.shell.log.info(
                "goal %s %s%s",
                update.result.goal_id,
                update.result.state,
                f": {update.result.reason}" * bool(update.result.reason),
            )
            self._update_state()

    def _put_target(self) -> None:
        self._target_out.put(self._target)

    def _republish(self) -> None:
        while not self.shell.stop_event.wait(REPUBLISH_PERIOD_S):
            with self._lock:
                self._put_target()

    def _update_state(self) -> None:
        active = self.navigator.active
        if active is not None:
            point = active.point
            self.shell.set_state(
                "running",
                f"goal {active.goal.goal_id[:8]}: waypoint {active.index + 1} of {len(active.points)}"
                f" ({point.x:g}, {point.y:g})",
            )
        else:
            target = self.navigator.target
            self.shell.set_state(
                "waiting", "waiting for a goal" if target.status == "idle" else f"last goal {target.status}"
            )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_scenario_arguments(parser)
    parser.add_argument(
        "--lockstep", action="store_true", help="answer every step (the sim runs --lockstep and waits for it)"
    )
    parser.add_argument(
        "--no-mission", dest="mission", action="store_false", help="do not drive the scenario's goal: wait for goals"
    )
    parser.add_argument("--planner", default="apf", metavar="SERVICE", help="the planner it follows (default apf)")
    parser.add_argument(
        "--controller", default="lyapunov", metavar="SERVICE", help="the controller it follows (default lyapunov)"
    )
    add_pose_argument(parser)
    add_fleet_arguments(parser)
    add_connection_args(parser)


def main(args: argparse.Namespace) -> int:
    def build(shell: ServiceShell, setup: ServiceSetup, *_fleet: object) -> NavigatorService:
        robot = getattr(shell, "name", "") if _fleet else ""
        return NavigatorService(
            shell,
            setup.scenario,
            robot,
            radius_m=setup.robot_radius_m,
            lockstep=args.lockstep,
            mission=args.mission,
            members=(args.planner, args.controller),
        )

    if names_a_fleet(args):  # one navigator per robot it serves
        return run_fleet_member(SERVICE, args, build)  # type: ignore[arg-type]
    return run_service(SERVICE, args, build)

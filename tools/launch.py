"""Launching the graph as processes: a router on a free loopback port, and the members with the flags
their settings give (:func:`~apfnav.common.settings.struct_argv`), for the launcher, the bench and the tests."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from apfnav.common.processes import ManagedProcess, ProcessGroup, apfnav_argv, free_loopback_port, wait_for_port
from apfnav.common.settings import struct_argv
from apfnav.services.graph import GraphSettings


@dataclass(frozen=True)
class Router:
    """A router process on a loopback port: where to connect, and how to start it again."""

    endpoint: str
    port: int
    argv: tuple[str, ...]

    def start(self, group: ProcessGroup, timeout_s: float = 15.0, *, wait: bool = True) -> ManagedProcess:
        """Start the router process; with ``wait``, return once it listens (:meth:`wait_listening`)."""
        process = group.start("router", self.argv)
        if wait:
            self.wait_listening(timeout_s)
        return process

    def wait_listening(self, timeout_s: float = 15.0) -> None:
        """Return once the router accepts connections (RuntimeError after ``timeout_s``)."""
        if not wait_for_port("127.0.0.1", self.port, timeout_s):
            raise RuntimeError(f"the router did not start listening on {self.endpoint}")


def start_router(group: ProcessGroup, secure_dir: str | None = None, *, wait: bool = True) -> Router:
    """Start ``apfnav router`` on a free loopback port (TLS with ``secure_dir``); with ``wait``, return once it
    listens. Without, the caller may start what connects to it at once (sessions retry until it is up) and
    call :meth:`Router.wait_listening` later."""
    port = free_loopback_port()
    endpoint = f"{'tls' if secure_dir else 'tcp'}/127.0.0.1:{port}"
    secure = ["--secure", str(secure_dir)] if secure_dir else []
    router = Router(endpoint, port, tuple(apfnav_argv("router", "--listen", endpoint, *secure)))
    router.start(group, wait=wait)
    return router


def member_argv(name: str, scenario: str, connection: Sequence[str], settings: GraphSettings, *extra: str) -> list[str]:
    """argv of one graph member (``sim``, ``apf``, ``lyapunov``, ``navigator``, ``localize``) for ``settings``,
    plus ``extra`` flags (with ``settings.localize`` the planner, controller and navigator are ``--localized``)."""
    if name == "sim":
        return apfnav_argv("sim", scenario, *struct_argv(settings.sim), *extra, *connection)
    localized = ("--localized",) if settings.localize else ()
    if name == "localize":
        return apfnav_argv("localize", scenario, *extra, *connection)
    if name == "navigator":
        return apfnav_argv("navigator", scenario, *localized, *extra, *connection)
    source = ["--obstacles", settings.obstacle_source]
    if name == "composed":  # all three in one process (services/composed.py), one profile for both
        if settings.planner.profile != settings.controller.profile:
            raise ValueError("a composed graph runs one profile: the planner's and the controller's differ")
        controller = struct_argv(settings.controller, skip=("profile",))  # the planner's --profile is both's
        own = [*struct_argv(settings.sim), *struct_argv(settings.planner), *controller]
        localize = ("--localize",) if settings.localize else ()
        return apfnav_argv("composed", scenario, *own, *source, *localize, *extra, *connection)
    own = {"apf": struct_argv(settings.planner), "lyapunov": struct_argv(settings.controller)}
    if name not in own:
        raise ValueError(f"{name!r} is not a graph member (sim, apf, lyapunov, navigator, composed)")
    return apfnav_argv(name, scenario, *own[name], *source, *localized, *extra, *connection)


def start_graph(
    group: ProcessGroup,
    scenario: str,
    connection: Sequence[str],
    settings: GraphSettings | None = None,
    *,
    sim_args: Sequence[str] = (),
    members: Sequence[str] = ("apf", "lyapunov", "navigator", "sim"),
    lockstep: bool | None = None,
) -> dict[str, ManagedProcess]:
    """Start the members (planner, controller and navigator before the sim, which primes the graph) as
    processes. The navigator answers every step when the sim is ``--lockstep`` (``lockstep`` None: when
    ``sim_args`` say so)."""
    settings = settings or GraphSettings()
    lockstep = "--lockstep" in sim_args if lockstep is None else lockstep
    if settings.localize:  # the localizer's map_pose is what the others take: the sim waits for it too
        members = ("localize", *members)
        sim_args = (*sim_args, "--wait-for", "localize")
    extra = {"sim": tuple(sim_args), "navigator": ("--lockstep",) if lockstep else ()}
    return {
        name: group.start(name, member_argv(name, scenario, connection, settings, *extra.get(name, ())))
        for name in members
    }

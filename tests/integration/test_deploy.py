"""Deployment: the compose file, and services on separate hosts (network namespaces) through one router."""

import os
import shutil
import subprocess
import uuid

import msgspec
import pytest
import yaml

from apfnav.common.messages import summary_from_json
from apfnav.common.processes import apfnav_argv
from apfnav.common.scenario import load_world
from apfnav.services.graph import GraphSettings, run_in_process
from apfnav.tools.launch import member_argv
from tests.integration.conftest import REPO

pytestmark = pytest.mark.integration

COMPOSE = REPO / "docker-compose.yml"


def compose_config() -> dict:
    done = subprocess.run(["docker-compose", "-f", str(COMPOSE), "config"], capture_output=True, text=True, check=True)
    return yaml.safe_load(done.stdout)


@pytest.mark.skipif(shutil.which("docker-compose") is None, reason="Debian's docker-compose is not installed")
def test_compose_file_validates_and_wires_every_service_to_the_router():
    check = subprocess.run(["docker-compose", "-f", str(COMPOSE), "config", "-q"], capture_output=True, text=True)
    assert check.returncode == 0, check.stderr
    services = compose_config()["services"]
    assert set(services) == {"router", "sim", "apf", "lyapunov", "navigator", "bridge", "ros2", "recorder"}
    assert services["ros2"]["profiles"] == ["ros2"]  # off unless asked for
    assert services["recorder"]["profiles"] == ["bag"]
    assert services["recorder"]["command"][:2] == ["record", "/recordings/run.mcap"]  # into the volume
    assert "profiles" not in services["sim"]
    assert {s["image"] for s in services.values()} == {"apfnav:latest"}  # one image
    for name, service in services.items():
        assert "scouting" not in " ".join(service["command"])  # multicast stays off
        if name != "router":
            assert service["environment"]["APFNAV_ROUTER"] == "tcp/router:7447"
            assert "--mode" in service["command"]
        if name != "sim":
            assert service["healthcheck"]["test"][:3] == ["CMD", "apfnav", "health"]
    assert all(str(port).startswith("127.0.0.1:") for port in services["router"]["ports"])  # loopback only
    assert set(services["sim"]["depends_on"]) == {"apf", "lyapunov", "navigator", "bridge"}


class Namespaces:
    """Network namespaces joined by veth pairs to a Linux bridge in a 'switch' namespace.

    Private addresses exist only inside these namespaces; everything is deleted
    by :meth:`delete`, which the fixture calls also when the test fails.
    """

    SUBNET = "10.213.7"

    def __init__(self, hosts: list[str]):
        self.tag = uuid.uuid4().hex[:4]
        self.switch = f"apfnav-{self.tag}-sw"
        self.hosts = {h: f"apfnav-{self.tag}-{h}" for h in hosts}
        self.address = {h: f"{self.SUBNET}.{i + 1}" for i, h in enumerate(hosts)}
        self.created: list[str] = []

    def _ip(self, *args: str) -> None:
        subprocess.run(["ip", *args], check=True, capture_output=True)

    def create(self) -> None:
        self._ip("netns", "add", self.switch)
        self.created.append(self.switch)
        self._ip("-n", self.switch, "link", "add", "br0", "type", "bridge")
        self._ip("-n", self.switch, "link", "set", "br0", "up")
        for i, (host, ns) in enumerate(self.hosts.items()):
            self._ip("netns", "add", ns)
            self.created.append(ns)
            outer, inner = f"v{self.tag}{i}b", f"v{self.tag}{i}h"
            self._ip("link", "add", outer, "type", "veth", "peer", "name", inner)
            self._ip("link", "set", outer, "netns", self.switch)
            self._ip("link", "set", inner, "netns", ns)
            self._ip("-n", self.switch, "link", "set", outer, "master", "br0")
            self._ip("-n", self.switch, "link", "set", outer, "up")
            self._ip("-n", ns, "addr", "add", f"{self.address[host]}/24", "dev", inner)
            self._ip("-n", ns, "link", "set", inner, "up")
            self._ip("-n", ns, "link", "set", "lo", "up")

    def delete(self) -> None:
        for ns in reversed(self.created):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)

    def argv(self, host: str, argv: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.hosts[host], *argv]


def can_make_namespaces() -> bool:
    return os.geteuid() == 0 and shutil.which("ip") is not None


def made_namespaces(names: list[str]):
    namespaces = Namespaces(names)
    try:
        namespaces.create()
        yield namespaces
    finally:
        namespaces.delete()
        leftover = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
        assert namespaces.tag not in leftover


@pytest.fixture
def hosts():
    yield from made_namespaces(["router", "sim", "apf", "lyapunov"])


@pytest.fixture
def fleet_hosts():
    yield from made_namespaces(["router", "sim", "shard1", "shard2"])


@pytest.mark.slow
@pytest.mark.skipif(not can_make_namespaces(), reason="network namespaces need root and iproute2")
def test_paper_scenario_across_four_hosts_through_one_router(hosts, processes, tmp_path, capsys):
    router = f"tcp/{hosts.address['router']}:7447"
    processes.start("router", hosts.argv("router", apfnav_argv("router", "--listen", router)))

    summary_path = tmp_path / "summary.json"
    sim_args = ("--speed", "5", "--summary", str(summary_path))

    def on(host: str, member: str | None = None) -> list[str]:
        # Each peer listens on its own host's address, so gossip can link the peers directly.
        connection = ["--connect", router, "--listen", f"tcp/{hosts.address[host]}:0"]
        extra = sim_args if host == "sim" else ()
        return hosts.argv(host, member_argv(member or host, "paper_obstacle", connection, GraphSettings(), *extra))

    processes.start("apf", on("apf"))
    processes.start("lyapunov", on("lyapunov"))
    processes.start("navigator", on("lyapunov", "navigator"))  # beside the controller
    sim = processes.start("sim", on("sim"))
    assert sim.popen.wait(timeout=120) == 0
    summary = summary_from_json(summary_path.read_bytes())
    assert summary.outcome == "reached" and summary.collisions == 0
    lat = summary.loop_latency_us
    with capsys.disabled():
        print(
            f"\n[4 namespaces, real time x5] loop latency p50 {lat.p50} us, p99 {lat.p99} us; "
            f"time to goal {summary.time_to_goal_s} s"
        )


def test_health_check_says_alive_not_alive_and_gives_up_on_a_missing_router(router, processes, env):
    from apfnav.common.processes import free_loopback_port

    def health(*args):
        return subprocess.run(apfnav_argv("health", *args), env=env, capture_output=True, text=True, timeout=60)

    processes.start("apf", apfnav_argv("apf", "paper_obstacle", "--connect", router))
    deadline = __import__("time").monotonic() + 20
    while health("apf", "--connect", router).returncode != 0:
        assert __import__("time").monotonic() < deadline, "apf never reported alive"
    assert health("router", "--connect", router).returncode == 0
    assert health("lyapunov", "--connect", router).returncode == 1  # not started
    unreachable = health("router", "--connect", f"tcp/127.0.0.1:{free_loopback_port()}", "--timeout-s", "1")
    assert unreachable.returncode == 1 and "no router at tcp/127.0.0.1:" in unreachable.stderr


@pytest.mark.slow
@pytest.mark.skipif(not can_make_namespaces(), reason="network namespaces need root and iproute2")
def test_a_fleet_with_its_planner_split_over_two_hosts_and_the_sim_on_a_third(fleet_hosts, processes, tmp_path, capsys):
    """fleet_cross4 in lockstep: planner shard 1/2 (r1, r3) and 2/2 (r2, r4) each on a host of its own,
    the sim with the controller on a third, one router on a fourth."""
    hosts = fleet_hosts
    router = f"tcp/{hosts.address['router']}:7447"
    processes.start("router", hosts.argv("router", apfnav_argv("router", "--listen", router)))

    def on(host: str, *argv: str) -> list[str]:
        connection = ["--connect", router, "--listen", f"tcp/{hosts.address[host]}:0"]
        return hosts.argv(host, apfnav_argv(*argv, *connection))

    for k in (1, 2):
        processes.start(f"apf{k}", on(f"shard{k}", "apf", "fleet_cross4", "--shard", f"{k}/2"))
    processes.start("lyapunov", on("sim", "lyapunov", "fleet_cross4"))
    processes.start("navigator", on("sim", "navigator", "fleet_cross4", "--lockstep"))
    summary_path = tmp_path / "summary.json"
    sim = processes.start("sim", on("sim", "sim", "fleet_cross4", "--lockstep", "--summary", str(summary_path)))
    assert sim.popen.wait(timeout=180) == 0
    summary = summary_from_json(summary_path.read_bytes())
    assert summary.outcome == "reached" and summary.robot_collisions == 0 and summary.lockstep_timeouts == 0
    in_process = run_in_process(load_world("fleet_cross4"))
    timing = ("wall_time_s", "steps_per_s", "loop_latency_us", "robots")
    # Across hosts, the very run the in-process fleet loop computes (all but the timings).
    assert summary == msgspec.structs.replace(in_process, **{f: getattr(summary, f) for f in timing})
    ends = {n: (r.final_x, r.final_y, r.time_to_goal_s) for n, r in in_process.robots.items()}
    assert {n: (r.final_x, r.final_y, r.time_to_goal_s) for n, r in summary.robots.items()} == ends
    lat = summary.loop_latency_us
    with capsys.disabled():
        print(f"\n[fleet, 4 namespaces, lockstep] {summary.steps_per_s} steps/s, p50 {lat.p50} us, p99 {lat.p99} us")

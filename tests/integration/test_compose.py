"""The image and the compose file for real, under podman: build, run ``paper_obstacle`` to the goal, tear down.

Needs root, ``podman`` (with ``runc``), ``podman-compose`` and ``debootstrap``
(``tests/integration/install_podman.sh`` installs them on Debian bookworm).
Podman's storage and configuration live in a cache folder of their own
(``$APFNAV_PODMAN_CACHE``, default ``/var/tmp/apfnav-podman``; volatile state
under ``/run/apfnav-podman``), never in the host's default podman storage.
The base image (debootstrap, no registry here) is kept there between runs, and
so is podman's layer cache: a rebuild of an unchanged tree takes about a second;
``APFNAV_PODMAN_NO_CACHE=1`` builds from scratch.

The services use the compose file's own networking: podman's default bridge
network for the project, services finding the router by name; the router is
published on 127.0.0.1:7447 only. Podman 4.3 cannot wait for ``service_healthy``
(podman-compose ignores the condition with a warning) and, with no systemd,
runs no healthcheck by itself, so the test keeps the file's order by hand: it
starts the four long-lived services, runs their healthchecks with
``podman healthcheck run`` until each passes, then starts the sim.
"""

import contextlib
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import pytest

from apfnav.common.messages import summary_from_json
from tests.integration.conftest import REPO

# Builds an image and runs five containers (about 1.5 min on a fresh machine): deselected from the
# default run, run by .ci/run as its own step (`pytest -m containers`).
pytestmark = [pytest.mark.integration, pytest.mark.containers]

CACHE = Path(os.environ.get("APFNAV_PODMAN_CACHE", "/var/tmp/apfnav-podman"))
VOLATILE = Path("/run/apfnav-podman")
MIRROR = os.environ.get("APFNAV_DEBIAN_MIRROR", "http://deb.debian.org/debian")
BASE_IMAGE = "localhost/apfnav-base"
IMAGE = "localhost/apfnav:latest"  # the compose file's `apfnav:latest`
COMPOSE = REPO / "docker-compose.yml"
LONG_LIVED = ["router", "apf", "lyapunov", "navigator", "bridge"]
ROUTER_PORT = 7447  # published on 127.0.0.1 by the compose file
SBIN_PATH = os.pathsep.join([os.environ.get("PATH", ""), "/usr/local/sbin", "/usr/sbin", "/sbin"])

CONTAINERS_CONF = f"""\
# Written by tests/integration/test_compose.py
[containers]
default_ulimits = ["nofile=20000:20000", "nproc=4096:4096"]

[engine]
runtime = "runc"
tmp_dir = "{VOLATILE}/libpod"

[network]
network_config_dir = "{CACHE}/networks"
"""

STORAGE_CONF = f"""\
# Written by tests/integration/test_compose.py
[storage]
driver = "overlay"
graphroot = "{CACHE}/storage"
runroot = "{VOLATILE}/storage"
"""


def podman_compose_binary() -> str | None:
    beside = Path(sys.executable).with_name("podman-compose")  # the venv's own, if installed there
    return str(beside) if beside.exists() else shutil.which("podman-compose")


def missing_requirement() -> str | None:
    if os.geteuid() != 0:
        return "needs root (rootful podman, debootstrap)"
    for tool in ("podman", "runc", "debootstrap"):
        if shutil.which(tool, path=SBIN_PATH) is None:
            return f"{tool} is not installed (see tests/integration/install_podman.sh)"
    if podman_compose_binary() is None:
        return "podman-compose is not installed (see tests/integration/install_podman.sh)"
    return None


def loopback_port_busy(port: int) -> bool:
    with socket.socket() as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind(("127.0.0.1", port))
        except OSError:
            return True
    return False


def podman_env() -> dict[str, str]:
    for folder in (CACHE, CACHE / "networks", VOLATILE):
        folder.mkdir(parents=True, exist_ok=True)
    (CACHE / "containers.conf").write_text(CONTAINERS_CONF)
    (CACHE / "storage.conf").write_text(STORAGE_CONF)
    return os.environ | {
        "PATH": SBIN_PATH,
        "CONTAINERS_CONF": str(CACHE / "containers.conf"),
        "CONTAINERS_STORAGE_CONF": str(CACHE / "storage.conf"),
        # what the compose file interpolates
        "APFNAV_SCENARIO": "paper_obstacle",
        "APFNAV_SPEED": "5",
        "APFNAV_BASE_IMAGE": BASE_IMAGE,
    }


def run(argv: list[str], env: dict[str, str], timeout: float, check: bool = True, **kw) -> subprocess.CompletedProcess:
    try:
        done = subprocess.run(argv, env=env, cwd=REPO, capture_output=True, text=True, timeout=timeout, **kw)
    except subprocess.TimeoutExpired as exc:
        raise AssertionError(f"timed out after {timeout} s: {' '.join(argv)}\n{exc.stdout}\n{exc.stderr}") from None
    if check and done.returncode != 0:
        raise AssertionError(
            f"exit {done.returncode}: {' '.join(argv)}\n"
            f"--- stdout\n{done.stdout[-4000:]}\n--- stderr\n{done.stderr[-4000:]}"
        )
    return done


def mounts_under(root: Path) -> list[str]:
    found = []
    for line in Path("/proc/mounts").read_text().splitlines():
        target = line.split()[1].encode().decode("unicode_escape")
        if target == str(root) or target.startswith(f"{root}/"):
            found.append(target)
    return found


def netavark_dnat_chains() -> set[str]:
    """netavark's per-network NETAVARK-DN-* chains in the nat table (netavark 1.4 leaves them behind, empty)."""
    iptables = shutil.which("iptables", path=SBIN_PATH)
    if iptables is None:
        return set()
    listed = subprocess.run([iptables, "-t", "nat", "-S"], capture_output=True, text=True, timeout=30, check=False)
    return {line.split()[1] for line in listed.stdout.splitlines() if line.startswith("-N NETAVARK-DN-")}


def ensure_base_image(env: dict[str, str]) -> str:
    """The local base image, made with debootstrap once and kept in the cache."""
    if run(["podman", "image", "exists", BASE_IMAGE], env, 60, check=False).returncode == 0:
        return "cached"
    started = time.monotonic()
    rootfs = Path(tempfile.mkdtemp(prefix="rootfs-", dir=CACHE))
    try:
        run(
            [
                "debootstrap",
                "--variant=minbase",
                "--include=python3,python3-venv,ca-certificates",
                "bookworm",
                str(rootfs),
                MIRROR,
            ],
            env,
            900,
        )
        # Trust what the host trusts locally (here: the TLS-inspecting egress proxy's CA), so pip can
        # reach the index from inside the build.
        local_cas = sorted(Path("/usr/local/share/ca-certificates").glob("**/*.crt"))
        if local_cas:
            for ca in local_cas:
                shutil.copy2(ca, rootfs / "usr/local/share/ca-certificates" / ca.name)
            run(["chroot", str(rootfs), "update-ca-certificates"], env, 120)
        with subprocess.Popen(["tar", "-C", str(rootfs), "-c", "."], stdout=subprocess.PIPE) as tar:
            run(["podman", "import", "-q", "-", BASE_IMAGE], env, 600, stdin=tar.stdout)
        assert tar.wait() == 0, "tar of the debootstrap root failed"
    finally:
        for target in reversed(mounts_under(rootfs)):  # debootstrap mounts proc/sys; never rm -r into them
            subprocess.run(["umount", "-l", target], check=False)
        if not mounts_under(rootfs):
            shutil.rmtree(rootfs, ignore_errors=True)
    return f"made in {time.monotonic() - started:.1f} s"


def project_containers(project: str, env: dict[str, str]) -> dict[str, str]:
    """service name -> container name, for this compose project."""
    listed = run(
        [
            "podman",
            "ps",
            "-a",
            "--filter",
            f"label=io.podman.compose.project={project}",
            "--format",
            '{{index .Labels "io.podman.compose.service"}} {{.Names}}',
        ],
        env,
        60,
    )
    return dict(line.split() for line in listed.stdout.splitlines() if line.strip())


def wait_healthy(container: str, env: dict[str, str], timeout_s: float = 120.0) -> int:
    """Runs the container's healthcheck until it passes; returns how many tries it took."""
    deadline = time.monotonic() + timeout_s
    tries = 0
    while True:
        tries += 1
        check = run(["podman", "healthcheck", "run", container], env, 60, check=False)
        if check.returncode == 0:
            return tries
        if time.monotonic() > deadline:
            raise AssertionError(f"{container} not healthy after {timeout_s} s: {check.stdout}{check.stderr}")
        time.sleep(1.0)


def labelled(kind: str, project: str, env: dict[str, str]) -> list[str]:
    fmt = "{{.Names}}" if kind == "container" else "{{.Name}}"
    listed = run(
        [
            "podman",
            kind,
            "ls",
            *(["-a"] if kind == "container" else []),
            "--filter",
            f"label=io.podman.compose.project={project}",
            "--format",
            fmt,
        ],
        env,
        60,
        check=False,
    )
    return listed.stdout.split()


def all_logs(project: str, env: dict[str, str]) -> str:
    parts = []
    with contextlib.suppress(Exception):
        for service, container in project_containers(project, env).items():
            logs = run(["podman", "logs", "--tail", "40", container], env, 30, check=False)
            parts.append(f"--- {service}\n{logs.stdout}{logs.stderr}")
    return "\n".join(parts)


@pytest.fixture
def podman():
    reason = missing_requirement()
    if reason:
        pytest.skip(reason)
    if loopback_port_busy(ROUTER_PORT):
        pytest.skip(f"127.0.0.1:{ROUTER_PORT} is busy (the compose file publishes the router there)")
    return podman_env()


@pytest.fixture
def project(podman):
    """A compose project name; at teardown `podman-compose down -v`, then whatever it left is removed (and reported)."""
    name = f"apfnavit{uuid.uuid4().hex[:8]}"
    forwarding = Path("/proc/sys/net/ipv4/ip_forward")
    forwarding_before = forwarding.read_text()
    chains_before = netavark_dnat_chains()
    yield name
    down = run(
        [podman_compose_binary(), "-p", name, "-f", str(COMPOSE), "down", "-v", "-t", "10"], podman, 180, check=False
    )
    left = {kind: labelled(kind, name, podman) for kind in ("container", "volume", "network")}
    pod = f"pod_{name}"  # podman-compose's pod for the project (not labelled)
    left["pod"] = [pod] if run(["podman", "pod", "exists", pod], podman, 30, check=False).returncode == 0 else []
    for container in left["container"]:
        run(["podman", "rm", "-f", "-t", "0", container], podman, 60, check=False)
    for pod in left["pod"]:
        run(["podman", "pod", "rm", "-f", pod], podman, 60, check=False)
    for volume in left["volume"]:
        run(["podman", "volume", "rm", "-f", volume], podman, 60, check=False)
    for network in left["network"]:
        run(["podman", "network", "rm", "-f", network], podman, 60, check=False)
    for chain in netavark_dnat_chains() - chains_before:  # -X refuses a chain still in use or not empty
        subprocess.run(["iptables", "-t", "nat", "-X", chain], env=podman, capture_output=True, timeout=30, check=False)
    # netavark turns IPv4 forwarding on for the bridge; put it back as it was.
    if (
        forwarding.read_text() != forwarding_before
        and not run(["podman", "ps", "-q"], podman, 30, check=False).stdout.strip()
    ):
        forwarding.write_text(forwarding_before)
    assert down.returncode == 0, f"podman-compose down failed:\n{down.stdout}\n{down.stderr}"
    assert not any(left.values()), f"podman-compose down -v left behind: {left}"


def test_compose_runs_paper_obstacle_to_the_goal_under_podman(podman, project, capsys):
    timings = {"base image": ensure_base_image(podman)}

    started = time.monotonic()
    run(
        [
            "podman",
            "build",
            *(["--no-cache"] if os.environ.get("APFNAV_PODMAN_NO_CACHE") else []),
            "--pull=never",
            "--network=host",
            "--build-arg",
            f"BASE_IMAGE={BASE_IMAGE}",
            "-t",
            IMAGE,
            "-f",
            str(REPO / "Dockerfile"),
            str(REPO),
        ],
        podman,
        1800,
    )
    timings["build"] = f"{time.monotonic() - started:.1f} s"
    run(["podman", "image", "prune", "-f"], podman, 120, check=False)  # the image this build replaced

    compose = [podman_compose_binary(), "-p", project, "-f", str(COMPOSE)]
    started = time.monotonic()
    try:
        # The file's order, by hand: the router healthy first (the others depend on it), then the
        # planner, controller and bridge healthy, then the sim. A service started before the router's
        # name resolves on podman's network can take tens of seconds to connect.
        for phase in (LONG_LIVED[:1], LONG_LIVED[1:]):
            run([*compose, "up", "-d", "--no-build", "--no-deps", *phase], podman, 300)
            containers = project_containers(project, podman)
            for service in phase:
                tries = wait_healthy(containers[service], podman)
                timings[f"{service} healthy"] = f"{time.monotonic() - started:.1f} s ({tries} tries)"

        run([*compose, "up", "-d", "--no-build", "--no-deps", "sim"], podman, 120)
        sim = project_containers(project, podman)["sim"]
        sim_exit = run(["podman", "wait", sim], podman, 300).stdout.strip()
        timings["run (up to the sim's exit)"] = f"{time.monotonic() - started:.1f} s"
        assert sim_exit == "0", f"sim exited {sim_exit}"

        stopping = time.monotonic()
        run([*compose, "stop", "-t", "10"], podman, 180)
        timings["stop (SIGTERM)"] = f"{time.monotonic() - stopping:.1f} s"
        exits = {
            service: run(["podman", "inspect", "--format", "{{.State.ExitCode}}", container], podman, 30).stdout.strip()
            for service, container in project_containers(project, podman).items()
        }
        # The long-lived services end as stopped by SIGTERM (128 + 15); 137 would be SIGKILL after 10 s.
        assert exits == {**dict.fromkeys(LONG_LIVED, "143"), "sim": "0"}, exits

        mountpoint = run(
            ["podman", "volume", "inspect", "--format", "{{.Mountpoint}}", f"{project}_recordings"], podman, 30
        ).stdout.strip()
        summary = summary_from_json((Path(mountpoint) / "summary.json").read_bytes())
        latency = summary.loop_latency_us
        timings["loop latency (clients through the router)"] = (
            f"p50 {latency and latency.p50} us, p99 {latency and latency.p99} us"
        )
        recording = Path(mountpoint) / "run.rrd"
        assert recording.exists() and recording.stat().st_size > 0, "the bridge wrote no recording"
    except AssertionError as exc:
        raise AssertionError(f"{exc}\n{all_logs(project, podman)}") from None
    finally:
        with capsys.disabled():
            print(f"\n[podman] {', '.join(f'{k}: {v}' for k, v in timings.items())}")

    assert summary.scenario == "paper_obstacle"
    assert summary.outcome == "reached", summary
    assert summary.collisions == 0
    assert summary.speed == 5.0

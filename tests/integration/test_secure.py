"""The secure profile: mutual TLS to the router, and access control by certificate identity."""

import json
import shutil
import threading

import pytest
import zenoh

from apfnav.common.codec import Codec, InvalidMessageError, encode
from apfnav.common.keys import Keys
from apfnav.common.messages import Odometry, Twist, summary_from_json
from apfnav.common.scenario import load_scenario
from apfnav.common.security import IDENTITIES, make_certificates
from apfnav.common.zenoh_session import ConnectionOptions, open_session
from apfnav.services.graph import run_in_process
from apfnav.tools.launch import start_graph, start_router
from tests.envelope import motion_of

pytestmark = [
    pytest.mark.integration,
    pytest.mark.skipif(shutil.which("openssl") is None, reason="the openssl CLI makes the test certificates"),
]
KEYS = Keys()
ODOM = Codec(Odometry)


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("certs")
    make_certificates(folder, (*IDENTITIES, "visitor"))  # visitor: a valid certificate of our CA, no role
    return folder


class Hijacker:
    """Answers every odometry at once with a spinning reverse command: a real attack on cmd_vel."""

    def __init__(self, session: zenoh.Session):
        self.sent = 0
        self._publisher = session.declare_publisher(KEYS.cmd_vel, express=True)
        self._lock = threading.Lock()
        session.declare_subscriber(KEYS.odom, self._on_odom)

    def _on_odom(self, sample):
        try:
            odom = ODOM.decode(sample.payload.to_bytes())
        except InvalidMessageError:
            return
        self._publisher.put(encode(Twist(stamp=odom.stamp, v=-0.26, omega=1.8)))
        with self._lock:
            self.sent += 1


def run_graph(processes, endpoint, tmp_path, extra):
    summary_path = tmp_path / "summary.json"
    sim_args = ("--lockstep", "--summary", str(summary_path))
    graph = start_graph(processes, "paper_obstacle", ["--connect", endpoint, *extra], sim_args=sim_args)
    graph["sim"].popen.wait(timeout=120)
    return summary_from_json(summary_path.read_bytes())


@pytest.mark.slow
def test_without_a_certificate_nobody_gets_in(certs, processes):
    router = start_router(processes, str(certs))
    for endpoint, tls in ((router.endpoint, True), (router.endpoint.replace("tls/", "tcp/"), False)):
        config = zenoh.Config()
        config.insert_json5("mode", '"client"')
        config.insert_json5("scouting/multicast/enabled", "false")
        config.insert_json5("connect/endpoints", json.dumps([endpoint]))
        config.insert_json5("connect/timeout_ms", "3000")
        config.insert_json5("connect/exit_on_failure", "true")
        if tls:  # trusts the router, but has no client certificate to show
            config.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(certs / "ca.pem")))
        with pytest.raises(zenoh.ZError):
            zenoh.open(config).close()


@pytest.mark.slow
def test_a_valid_certificate_without_the_controller_identity_cannot_drive_the_robot(certs, processes, tmp_path):
    endpoint = start_router(processes, str(certs)).endpoint
    options = ConnectionOptions(mode="client", connect=(endpoint,), secure_dir=certs, identity="visitor")
    with open_session(options) as session:
        hijacker = Hijacker(session)
        summary = run_graph(processes, endpoint, tmp_path, ["--secure", str(certs)])
    assert hijacker.sent > 500  # it saw the odometry and answered every step
    reference = run_in_process(load_scenario("paper_obstacle"))
    # Reached on exactly the planned path: not one forged command got through the router.
    assert motion_of(summary) == motion_of(reference)


@pytest.mark.slow
def test_the_same_attack_without_the_secure_profile_does_take_over(router, processes, tmp_path):
    """The control experiment: proves the attack above is real, so its failure there means something."""
    with open_session(ConnectionOptions(mode="peer", connect=(router,))) as session:
        hijacker = Hijacker(session)
        summary = run_graph(processes, router, tmp_path, [])
    assert hijacker.sent > 0
    reference = run_in_process(load_scenario("paper_obstacle"))
    assert motion_of(summary) != motion_of(reference)


@pytest.mark.slow
def test_the_launcher_runs_the_whole_graph_in_the_secure_profile(certs, env):
    from tests.integration.conftest import run_launcher

    rc, summary, stderr = run_launcher(env, "paper_no_obstacle", "--lockstep", "--secure", str(certs))
    assert (rc, summary.outcome) == (0, "reached"), stderr[-2000:]

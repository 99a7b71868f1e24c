"""What a started member imports: the planner process loads no sim, controller or launcher module."""

import signal
import subprocess
import sys

import pytest

from apfnav.common.messages import summary_from_json
from apfnav.tools.launch import start_graph
from tests.integration.conftest import REPO

pytestmark = pytest.mark.integration

#: ``apfnav apf`` as the console script runs it, then the modules it had loaded by the time it stopped.
PLANNER = """
import sys
from apfnav.cli import main
status = main(["apf", *sys.argv[1:]])
print("MODULES", *sorted(m for m in sys.modules if m.startswith("apfnav")), flush=True)
sys.exit(status)
"""


@pytest.mark.slow
def test_a_planner_that_planned_a_whole_run_imported_no_sim_controller_or_launcher(env, router, processes, tmp_path):
    connection = ["--connect", router]
    planner = subprocess.Popen(
        [sys.executable, "-c", PLANNER, "room_door", *connection],
        env=env,
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        summary_path = tmp_path / "summary.json"
        sim_args = ("--lockstep", "--summary", str(summary_path))
        graph = start_graph(
            processes, "room_door", connection, sim_args=sim_args, members=("lyapunov", "navigator", "sim")
        )
        assert graph["sim"].popen.wait(timeout=120) == 0
        assert summary_from_json(summary_path.read_bytes()).outcome == "reached"  # it planned every step, routes too
        planner.send_signal(signal.SIGTERM)
        out, err = planner.communicate(timeout=30)
    finally:
        planner.kill()
    modules = next(line.split()[1:] for line in out.splitlines() if line.startswith("MODULES"))
    assert "apfnav.services.apf.core" in modules and "apfnav.services.apf.route" in modules, err[-2000:]
    foreign = [m for m in modules if m.split(".")[2:3] in (["sim"], ["lyapunov"], ["graph"], ["composed"])]
    assert foreign + [m for m in modules if m in ("apfnav.tools.launch", "apfnav.common.processes")] == []

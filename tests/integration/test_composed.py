"""``apfnav run --composed`` against the separate processes, and ``apfnav sweep`` from its command line."""

import csv
import subprocess
import sys

import msgspec
import pytest

from tests.envelope import motion_of
from tests.integration.conftest import run_launcher

pytestmark = pytest.mark.integration


@pytest.mark.parametrize(
    ("name", "mode"), [("paper_obstacle", "map"), pytest.param("crossing_mover", "scan", marks=pytest.mark.slow)]
)
def test_composed_and_separate_processes_give_bit_identical_summaries(env, name, mode, capsys):
    rc_sep, separate, err_sep = run_launcher(env, name, "--lockstep", "--obstacles", mode)
    rc_com, composed, err_com = run_launcher(env, name, "--lockstep", "--obstacles", mode, "--composed")
    assert separate is not None and composed is not None, (err_sep[-1000:], err_com[-1000:])
    assert rc_sep == rc_com
    skip = {"wall_time_s", "steps_per_s", "loop_latency_us", "lockstep_timeouts"}
    fields = {k: v for k, v in msgspec.structs.asdict(separate).items() if k not in skip}
    assert {k: v for k, v in msgspec.structs.asdict(composed).items() if k not in skip} == fields
    assert motion_of(composed) == motion_of(separate)
    with capsys.disabled():
        ratio = composed.steps_per_s / separate.steps_per_s
        print(
            f"\n[composed, {name} {mode}] identical; "
            f"{composed.steps_per_s} vs {separate.steps_per_s} steps/s ({ratio:.1f}x)"
        )


@pytest.mark.slow
def test_sweep_runs_the_grid_in_parallel_and_writes_its_csv(env, tmp_path):
    argv = [sys.executable, "-m", "apfnav", "sweep", "paper_obstacle", "narrow_gap", "--set", "apf.k_rep=0.1,0.4"]
    done = subprocess.run(
        [*argv, "--jobs", "2", "--csv", str(tmp_path / "grid.csv")],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    rows = list(csv.DictReader((tmp_path / "grid.csv").open()))
    assert [(r["scenario"], r["apf.k_rep"]) for r in rows] == [
        ("paper_obstacle", "0.1"),
        ("paper_obstacle", "0.4"),
        ("narrow_gap", "0.1"),
        ("narrow_gap", "0.4"),
    ]
    assert {r["outcome"] for r in rows} == {"reached"}
    assert float(rows[1]["min_clearance_m"]) > float(rows[0]["min_clearance_m"])  # more repulsion, more margin
    assert len(done.stdout.strip().splitlines()) == 5  # the table: a header and a row per cell
    bad = subprocess.run([*argv[:4], "--set", "apf.k_rep=fast"], env=env, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and bad.stderr.strip().startswith("apfnav sweep: --set 'apf.k_rep=fast'")


@pytest.mark.slow
def test_a_composed_run_recorded_with_bag_has_every_step(env, tmp_path):
    bag = pytest.importorskip("apfnav.common.bag", reason="the bag extra (pip install 'apfnav[bag]')")
    path = tmp_path / "composed.mcap"
    rc, summary, stderr = run_launcher(env, "paper_obstacle", "--lockstep", "--composed", "--bag", str(path))
    assert rc == 0, stderr[-2000:]
    counts = bag.read_bag(path).channel_counts
    # Odometry of steps 0..N and the robot at rest; an answer to each step's odometry: nothing dropped.
    assert counts["robot/odom"] == summary.steps + 2
    assert counts["robot/desired_pose"] == counts["robot/cmd_vel"] == summary.steps + 1
    assert counts["robot/scan"] == summary.steps // 10 + 1 and counts["robot/run/summary"] == 1

"""The built wheel works from outside the repository, under the apfnav namespace only."""

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from apfnav.common.messages import summary_from_json
from tests.integration.conftest import REPO

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def installed_wheel(tmp_path_factory):
    # Build from a copy: setuptools writes build/ and *.egg-info/ into the source tree.
    source = tmp_path_factory.mktemp("src") / "apfnav"
    shutil.copytree(REPO, source, ignore=shutil.ignore_patterns(".venv", ".git", "build", "*.egg-info", "__pycache__"))
    dist = tmp_path_factory.mktemp("dist")
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(dist), str(source)],
        check=True,
        capture_output=True,
    )
    (wheel,) = dist.glob("apfnav-*.whl")
    target = tmp_path_factory.mktemp("site")
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target), str(wheel)],
        check=True,
        capture_output=True,
    )
    return wheel, target


def test_wheel_puts_everything_under_the_apfnav_namespace(installed_wheel):
    wheel, _ = installed_wheel
    names = zipfile.ZipFile(wheel).namelist()
    top_level = {n.split("/")[0] for n in names if not n.startswith("apfnav-")}
    assert top_level == {"apfnav"}
    assert "apfnav/common/scenarios/paper_obstacle.toml" in names
    assert "apfnav/services/sim/core.py" in names


def test_every_package_folder_of_the_checkout_ships_in_the_wheel(installed_wheel):
    wheel, _ = installed_wheel
    names = set(zipfile.ZipFile(wheel).namelist())
    for folder in ("apfnav", "common", "services", "tools"):
        for init in (REPO / folder).rglob("__init__.py"):
            relative = init.relative_to(REPO)
            inside = relative if folder == "apfnav" else Path("apfnav") / relative
            assert inside.as_posix() in names, f"{relative.parent} is not in the wheel: add it to pyproject.toml"
            for module in init.parent.glob("*.py"):
                assert (inside.parent / module.name).as_posix() in names, f"{module} is missing from the wheel"


@pytest.mark.slow
def test_installed_wheel_runs_a_scenario_from_another_directory(installed_wheel, env, tmp_path):
    _, target = installed_wheel
    run_env = env | {"PYTHONPATH": str(target)}
    where = subprocess.run(
        [sys.executable, "-c", "import apfnav.common.messages as m, apfnav; print(m.__file__); print(apfnav.__file__)"],
        env=run_env,
        cwd=tmp_path,
        capture_output=True,
        text=True,
        check=True,
    )
    assert all(line.startswith(str(target)) for line in where.stdout.split())
    done = subprocess.run(
        [str(target / "bin" / "apfnav"), "run", "paper_no_obstacle", "--lockstep", "--json", "--quiet"],
        env=run_env,
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert summary_from_json(done.stdout.splitlines()[-1]).outcome == "reached"

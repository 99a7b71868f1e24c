"""The layout shows the architecture: each module loaded once, and no function or class grown too big."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SOURCE_FOLDERS = ("apfnav", "common", "services", "tools")
MAX_FUNCTION_LINES = 60
MAX_PUBLIC_METHODS = 12


def python_in_repo(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60)


def test_top_level_and_apfnav_names_are_one_module_each():
    done = python_in_repo(
        "import sys, collections\n"
        "import services.apf.service, services.sim, common.messages, tools.run\n"
        "import apfnav.services.apf.service as a, apfnav.common.messages as m\n"
        "assert services.apf.service is a and common.messages is m\n"
        "files = collections.Counter(getattr(mod, '__file__', None) for mod in set(sys.modules.values()))\n"
        "twice = [f for f, n in files.items() if f and n > 1]\n"
        "assert not twice, twice\n"
        "print(services.apf.service.__spec__.name)\n"
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "apfnav.services.apf.service"


@pytest.mark.parametrize("name", ["tests", "apfnav", "docs"])
def test_only_the_three_source_folders_are_under_the_apfnav_name(name):
    done = python_in_repo(f"import apfnav.{name}")
    assert done.returncode != 0 and "No module named" in done.stderr


@pytest.mark.parametrize("service", ["sim", "apf", "lyapunov", "router", "rerun_bridge", "ros2_bridge"])
def test_python_dash_m_services_runs_the_apfnav_command(service):
    done = subprocess.run(
        [sys.executable, "-m", f"services.{service}", "--help"], cwd=REPO, capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0, done.stderr
    command = {"rerun_bridge": "bridge", "ros2_bridge": "ros2"}.get(service, service)
    assert done.stdout.startswith(f"usage: apfnav {command}")


def source_files():
    return sorted(p for folder in SOURCE_FOLDERS for p in (REPO / folder).rglob("*.py"))


def test_no_function_is_longer_than_sixty_lines():
    long = []
    for path in source_files():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                length = node.end_lineno - node.lineno + 1
                if length > MAX_FUNCTION_LINES:
                    long.append(f"{path.relative_to(REPO)}:{node.lineno} {node.name} ({length} lines)")
    assert long == []


def test_no_class_has_more_than_twelve_public_methods():
    big = []
    for path in source_files():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ClassDef):
                public = [
                    n.name
                    for n in node.body
                    if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef) and not n.name.startswith("_")
                ]
                if len(public) > MAX_PUBLIC_METHODS:
                    big.append(f"{path.relative_to(REPO)}:{node.lineno} {node.name} ({len(public)} public methods)")
    assert big == []

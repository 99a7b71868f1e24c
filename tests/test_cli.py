"""The apfnav command: a missing optional extra is one line saying how to install it, never a traceback."""

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_a_missing_extra_is_one_line_with_the_install_command():
    code = "import sys; sys.modules['xxhash'] = None; from apfnav.cli import main; raise SystemExit(main(['ros2']))"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=60)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        "apfnav ros2: the ROS 2 bridge needs the ros2 extra (xxhash is missing): pip install 'apfnav[ros2]'"
    ]

"""Starting and stopping apfnav's OS processes, by PID (the launcher's and the tests' one way).

Children get ``PR_SET_PDEATHSIG`` (SIGTERM) on Linux, so even a launcher killed
with SIGKILL leaves no orphans; a normal stop sends SIGTERM to each child by
PID, waits, then SIGKILLs what is left.
"""

from __future__ import annotations

import ctypes
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import IO

_PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:  # runs in the child between fork and exec
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):
        pass  # not Linux: the launcher's own cleanup still stops children


def free_loopback_port() -> int:
    """A TCP port on 127.0.0.1 that is free right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def wait_for_port(host: str, port: int, timeout_s: float) -> bool:
    """True once something accepts TCP connections on host:port, False after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return True
        except OSError:
            time.sleep(0.05)
    return False


def apfnav_argv(command: str, *args: str) -> list[str]:
    """argv that runs ``apfnav COMMAND ARGS`` with this interpreter."""
    return [sys.executable, "-m", "apfnav", command, *args]


@dataclass
class ManagedProcess:
    name: str
    popen: subprocess.Popen

    @property
    def pid(self) -> int:
        return self.popen.pid

    def exited(self) -> int | None:
        return self.popen.poll()

    def stop(self, timeout_s: float = 5.0) -> int:
        """SIGTERM, then SIGKILL after ``timeout_s``; returns the exit status."""
        if self.popen.poll() is None:
            try:
                os.kill(self.popen.pid, signal.SIGTERM)
                return self.popen.wait(timeout_s)
            except subprocess.TimeoutExpired:
                os.kill(self.popen.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        return self.popen.wait()

    def kill(self) -> None:
        """SIGKILL now (fault injection)."""
        if self.popen.poll() is None:
            os.kill(self.popen.pid, signal.SIGKILL)
        self.popen.wait()


@dataclass
class ProcessGroup:
    """Processes started together and stopped together, newest first."""

    env: dict[str, str] | None = None
    cwd: str | None = None
    stdout: IO | int | None = None
    stderr: IO | int | None = None
    processes: list[ManagedProcess] = field(default_factory=list)

    def start(self, name: str, argv: Sequence[str], env: dict[str, str] | None = None) -> ManagedProcess:
        """Start ``argv`` as ``name`` (``env``: variables set for this one on top of the group's)."""
        popen = subprocess.Popen(
            list(argv),
            env=self.env if env is None else {**(self.env or os.environ), **env},
            cwd=self.cwd,
            stdin=subprocess.DEVNULL,
            stdout=self.stdout,
            stderr=self.stderr,
            preexec_fn=_die_with_parent,
        )
        process = ManagedProcess(name, popen)
        self.processes.append(process)
        return process

    def get(self, name: str) -> ManagedProcess:
        for process in reversed(self.processes):
            if process.name == name:
                return process
        raise KeyError(name)

    def first_exited(self, exclude: Sequence[str] = ()) -> ManagedProcess | None:
        for process in self.processes:
            if process.name not in exclude and process.exited() is not None:
                return process
        return None

    def stop_all(self, timeout_s: float = 5.0) -> None:
        for process in reversed(self.processes):
            process.stop(timeout_s)

    def __enter__(self) -> ProcessGroup:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.stop_all()

"""A throwaway Ray cluster of several nodes on this machine, for tests and benchmarks.

:class:`LocalRayCluster` runs ``ray start --head --block`` and ``ray start --address ...
--block`` (one more node each) as child processes listening on 127.0.0.1 only, each node with
its own CPUs, small object store and free ports, in a temporary directory of its own. Leaving
the ``with`` block terminates those processes by their ids (and their process groups), kills
whatever they started that is still alive, and checks that nothing is left. A real cluster is
started by hand instead (``ray start``, see the README).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

STARTED_LINE = "Ray runtime started"
START_TIMEOUT_S = 90.0
STOP_GRACE_S = 5.0
NODE_PORT_OPTIONS = (
    "--node-manager-port",
    "--object-manager-port",
    "--dashboard-agent-listen-port",
    "--dashboard-agent-grpc-port",
    "--runtime-env-agent-port",
    "--metrics-export-port",
)
"""Ports each node needs; every node gets free ones (the defaults clash on one machine)."""


def free_port() -> int:
    """A TCP port of 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def ray_command() -> str:
    """The ``ray`` command of this interpreter's environment."""
    beside = Path(sys.executable).parent / "ray"
    found = str(beside) if beside.is_file() else shutil.which("ray")
    if found is None:
        raise FileNotFoundError("no `ray` command: pip install mybot-arm[cluster]")
    return found


def descendants(pid: int) -> set[int]:
    """The ids of all living processes below ``pid``."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        parent = int(stat.rsplit(")", 1)[1].split()[1])
        children.setdefault(parent, []).append(int(entry.name))
    found: set[int] = set()
    stack = [pid]
    while stack:
        for child in children.get(stack.pop(), []):
            if child not in found:
                found.add(child)
                stack.append(child)
    return found


def command_line(pid: int) -> str:
    """The command line of process ``pid`` ('' once it has gone)."""
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode().strip()
    except OSError:
        return ""


def alive(pid: int) -> bool:
    """Whether ``pid`` exists and is not a zombie."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


class LocalRayCluster:
    """``nodes`` Ray nodes of ``cpus_per_node`` CPUs on 127.0.0.1; ``address`` is the head's.

    Raises
    ------
    RuntimeError
        If a node does not start within :data:`START_TIMEOUT_S`, or (when leaving) a process
        it started is still alive after being killed.
    """

    def __init__(
        self, nodes: int = 2, cpus_per_node: int = 1, object_store_bytes: int = 100_000_000
    ) -> None:
        if nodes < 1 or cpus_per_node < 1:
            raise ValueError(f"need nodes, cpus_per_node >= 1, got {nodes}, {cpus_per_node}")
        self.nodes, self.cpus_per_node = nodes, cpus_per_node
        self.object_store_bytes = object_store_bytes
        self.port = free_port()
        self.address = f"127.0.0.1:{self.port}"
        self.processes: list[subprocess.Popen] = []
        self.temp_dir: Path | None = None
        self._started: set[int] = set()

    def __enter__(self) -> LocalRayCluster:
        self.temp_dir = Path(tempfile.mkdtemp(prefix="mybot-ray-", dir="/tmp"))
        try:
            head = ["--head", "--port", str(self.port), "--include-dashboard", "false"]
            head += ["--ray-client-server-port", str(free_port())]
            self._start_node(head)
            for _ in range(self.nodes - 1):
                self._start_node(["--address", self.address])
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

    def _start_node(self, role: list[str]) -> None:
        command = [ray_command(), "start", *role, "--block", "--node-ip-address", "127.0.0.1"]
        command += ["--num-cpus", str(self.cpus_per_node), "--disable-usage-stats"]
        command += ["--object-store-memory", str(self.object_store_bytes)]
        command += ["--temp-dir", str(self.temp_dir)]
        for option in NODE_PORT_OPTIONS:
            command += [option, str(free_port())]
        environment = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
        process = subprocess.Popen(
            command,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
            env=environment,
        )
        self.processes.append(process)
        deadline, output = time.monotonic() + START_TIMEOUT_S, []
        while time.monotonic() < deadline:
            line = process.stdout.readline()
            if not line and process.poll() is not None:
                break
            output.append(line)
            if STARTED_LINE in line:
                self._started |= descendants(process.pid)
                return
        raise RuntimeError(
            f"a Ray node did not start within {START_TIMEOUT_S} s:\n" + "".join(output[-30:])
        )

    def worker_processes(self, task: str) -> list[int]:
        """The ids of this cluster's worker processes that run the function ``task`` now
        (Ray names such a process ``ray::TASK``)."""
        pids = set().union(*(descendants(p.pid) for p in self.processes))
        return sorted(pid for pid in pids if command_line(pid).startswith(f"ray::{task}"))

    def stop(self) -> None:
        """Terminate every node and whatever it started (SIGTERM to each node's process group,
        SIGKILL to what is left after :data:`STOP_GRACE_S`); check that none is left."""
        started = set(self._started)
        for process in self.processes:
            started |= descendants(process.pid)
            _signal_group(process.pid, signal.SIGTERM)
        deadline = time.monotonic() + STOP_GRACE_S
        while time.monotonic() < deadline and any(alive(pid) for pid in started):
            time.sleep(0.1)
        for process in self.processes:
            _signal_group(process.pid, signal.SIGKILL)
        for pid in started:
            _kill(pid)  # those that left the group
        for process in self.processes:
            process.wait(STOP_GRACE_S)
            if process.stdout is not None:
                process.stdout.close()
        deadline = time.monotonic() + STOP_GRACE_S
        while (left := {pid for pid in started if alive(pid)}) and time.monotonic() < deadline:
            time.sleep(0.1)
        self.processes.clear()
        if self.temp_dir is not None:
            shutil.rmtree(self.temp_dir, ignore_errors=True)
        if left:
            raise RuntimeError(
                "Ray processes outlived their cluster: "
                + ", ".join(f"{pid} ({command_line(pid)})" for pid in sorted(left))
            )


def _signal_group(pid: int, number: int) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.killpg(pid, number)  # start_new_session: the group id is the node's pid


def _kill(pid: int) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, signal.SIGKILL)

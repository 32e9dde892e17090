"""Ray clusters of real ``ray start`` processes, for the tests and ``benchmarks/scale.py``.

:class:`RayNodes` starts a head and worker nodes, each ``ray start ... --block`` in a process
group of its own with its own working directory, all under one short temporary directory
that is their ``RAY_TMPDIR`` (Ray's sockets, logs and its record of the last cluster started:
nothing of another Ray on this machine is touched, and a command run with :meth:`env` sees
this cluster's record, not another's). :meth:`stop` kills each node's process group by its id,
never ``ray stop`` (which would stop every Ray on the machine).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
VENV_BIN = ROOT / ".venv" / "bin"


def group_alive(pgid: int, wait: float = 10.0) -> bool:
    """Whether process group ``pgid`` still has a process after up to ``wait`` seconds (a
    killed group's last members take a moment to be reaped)."""
    deadline = time.monotonic() + wait
    while True:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return False
        if time.monotonic() > deadline:
            return True
        time.sleep(0.1)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class RayNodes:
    def __init__(self):
        # short: Ray's unix sockets live below it (their paths may not exceed 107 bytes)
        self.root = Path(tempfile.mkdtemp(prefix="fr-", dir="/tmp"))
        self.nodes: list[subprocess.Popen] = []
        self.address: str | None = None  # the head's HOST:PORT, as Ray records it

    def env(self) -> dict[str, str]:
        """This process's environment, with this cluster's RAY_TMPDIR (and no RAY_ADDRESS)."""
        env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
        return env | {"RAY_TMPDIR": str(self.root)}

    def _start(self, name: str, options: list[str], cpus: int, bin_dir: Path) -> None:
        """``ray start`` one node with ``cpus`` CPUs from the interpreter of ``bin_dir``,
        in its own working directory and process group; return once it says it runs."""
        cwd = self.root / name
        cwd.mkdir()
        log = cwd / "ray-start.log"
        ports = []
        for option in ("--dashboard-agent-listen-port", "--dashboard-agent-grpc-port"):
            ports += [option, str(free_port())]
        command = [str(bin_dir / "ray"), "start", *options, "--num-cpus", str(cpus), *ports]
        command += ["--object-store-memory", str(100 * 2**20), "--disable-usage-stats"]
        with log.open("w") as out:
            node = subprocess.Popen(
                [*command, "--block"],
                cwd=cwd,
                env=self.env(),
                stdout=out,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        self.nodes.append(node)
        deadline = time.monotonic() + 120
        while "Ray runtime started" not in log.read_text():
            if node.poll() is not None or time.monotonic() > deadline:
                said = log.read_text()[-3000:]
                self.stop()
                raise RuntimeError(f"ray start {name} failed:\n{said}")
            time.sleep(0.2)

    def start_head(self, cpus: int, bin_dir: Path = VENV_BIN) -> str:
        """The head (``ray start --head --port P``); returns its address."""
        port = free_port()
        options = ["--head", "--port", str(port), "--include-dashboard", "false"]
        self._start("head", options, cpus, bin_dir)
        self.address = (self.root / "ray" / "ray_current_cluster").read_text().strip()
        assert self.address.endswith(f":{port}"), self.address
        return self.address

    def add_node(self, cpus: int, bin_dir: Path = VENV_BIN) -> None:
        """A worker node joining the head (``ray start --address``)."""
        self._start(f"node-{len(self.nodes)}", ["--address", self.address], cpus, bin_dir)

    def kill(self, node: subprocess.Popen) -> None:
        """Kill one node's whole process group (as a machine that dies would)."""
        with contextlib.suppress(ProcessLookupError):  # the group may be gone already
            os.killpg(node.pid, signal.SIGKILL)
        node.wait()

    def stop(self, remove: bool = True) -> None:
        """Kill every node, the head last; remove the temporary directory unless not
        ``remove`` (a stale record left for a test)."""
        for node in reversed(self.nodes):
            self.kill(node)
        if remove:
            shutil.rmtree(self.root, ignore_errors=True)

    def running(self) -> list[int]:
        """The process groups of the nodes that still have a process (none once stopped)."""
        return [node.pid for node in self.nodes if group_alive(node.pid)]

    def __enter__(self) -> RayNodes:
        return self

    def __exit__(self, *_) -> None:
        self.stop()

"""A real multi-node Ray cluster on this machine, on loopback only, for tests.

Each node is `python -m cluster.node start --block ...` in its own session, so killing a node's
process group with SIGKILL takes its raylet, its object store, its agents and every worker it
started at once, as losing a machine would. The cluster has its own auth token and temp dir.
"""
from __future__ import annotations

import os
import secrets
import signal
import socket
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import psutil


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class LoopbackCluster:
    """A head and any number of further nodes, every process listening on 127.0.0.1."""

    def __init__(self, tmp_path: Path):
        self.dir = Path(tmp_path)
        self.port = free_port()
        self.address = f"127.0.0.1:{self.port}"
        token = self.dir / "auth_token"
        token.write_text(secrets.token_hex(32))
        # A loaded 2-core machine may take longer than Ray's default 60 s to start a raylet.
        self.env = {**os.environ, "RAY_AUTH_TOKEN_PATH": str(token), "RAY_raylet_start_wait_time_s": "300"}
        for name in ("RAY_ADDRESS", "RAY_AUTH_TOKEN", "RAY_AUTH_MODE"):
            self.env.pop(name, None)
        self.nodes: list[subprocess.Popen] = []

    def _start(self, name: str, args: list[str]) -> subprocess.Popen:
        log = open(self.dir / f"{name}.log", "w")
        proc = subprocess.Popen(
            [sys.executable, "-m", "cluster.node", "start", "--block", "--node-ip-address=127.0.0.1", *args],
            stdout=log, stderr=subprocess.STDOUT, env=self.env, start_new_session=True,
            cwd=Path(__file__).resolve().parents[1],
        )
        self.nodes.append(proc)
        return proc

    def start_head(self, num_cpus: int = 1) -> subprocess.Popen:
        head = self._start("head", ["--head", f"--port={self.port}", f"--num-cpus={num_cpus}",
                                      "--include-dashboard=false"])
        self._wait(lambda: "Ray runtime started" in (self.dir / "head.log").read_text(), "the head to start", head)
        return head

    def add_node(self, num_cpus: int = 1, wait: bool = True) -> subprocess.Popen:
        """Start one more node; with `wait`, return once the cluster counts it alive."""
        before = self.alive_nodes()
        node = self._start(f"node{len(self.nodes)}", [f"--address={self.address}", f"--num-cpus={num_cpus}"])
        if wait:
            self._wait(lambda: self.alive_nodes() > before, "the new node to register", node)
        return node

    def kill_node(self, node: subprocess.Popen) -> None:
        """SIGKILL every process of `node` (its raylet, agents and workers), as a lost machine."""
        try:
            os.killpg(node.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        node.wait(timeout=30)

    def node_pids(self, node: subprocess.Popen) -> set[int]:
        """PIDs of every process of `node` (they share its session)."""
        return {p.pid for p in psutil.process_iter() if _sid(p.pid) == node.pid}

    def alive_nodes(self) -> int:
        """Nodes the head counts alive, read with `ray status`-free GCS queries from a subprocess."""
        code = ("import cluster, ray\n"
                f"cluster.connect(address='{self.address}')\n"
                "print(sum(n['Alive'] for n in ray.nodes()))\n")
        out = subprocess.run([sys.executable, "-c", code], env=self.env, capture_output=True, text=True,
                             timeout=120, cwd=Path(__file__).resolve().parents[1])
        try:
            return int(out.stdout.strip().splitlines()[-1])
        except (IndexError, ValueError):
            return 0

    def logs(self) -> str:
        return "\n".join(f"--- {p.name}\n{p.read_text()[-1500:]}" for p in sorted(self.dir.glob("*.log")))

    def shutdown(self) -> None:
        for node in reversed(self.nodes):
            self.kill_node(node)

    def _wait(self, done, what: str, proc: subprocess.Popen, timeout_s: float = 180) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if done():
                return
            if proc.poll() is not None:
                raise RuntimeError(f"a Ray node exited while waiting for {what}:\n{self.logs()}")
            time.sleep(0.5)
        raise TimeoutError(f"timed out waiting for {what}:\n{self.logs()}")


@contextmanager
def two_nodes(tmp_path: Path) -> Iterator[LoopbackCluster]:
    """A head and one more node of one CPU each, torn down on exit (for a pytest fixture)."""
    (Path(tmp_path) / "cluster").mkdir()
    cluster = LoopbackCluster(Path(tmp_path) / "cluster")
    try:
        cluster.start_head(num_cpus=1)
        cluster.add_node(num_cpus=1)
        yield cluster
    finally:
        cluster.shutdown()


def _sid(pid: int) -> int | None:
    try:
        return os.getsid(pid)
    except OSError:
        return None

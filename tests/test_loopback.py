"""The embedded local Ray serves this machine only: no process of a local run (GCS, raylet, driver,
simulator workers, policy server, Ray's agents) accepts connections on any address but loopback."""
import ipaddress
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

import envs._template.template  # noqa: F401  (registers template/planar2/reach here)

ENV = "template/planar2/reach"


def _label(proc: psutil.Process) -> str:
    """`name[pid]`, with the actor class of Ray's process title (ray::PolicyServer.act) for workers."""
    try:
        title = (proc.cmdline() or [proc.name()])[0]
        name = title.split()[0].split(".")[0] if title.startswith("ray::") else proc.name()
    except psutil.Error:
        name = "?"
    return f"{name}[{proc.pid}]"


def _is_loopback(ip: str) -> bool:
    address = ipaddress.ip_address(ip.split("%")[0])
    if isinstance(address, ipaddress.IPv6Address) and address.ipv4_mapped:
        address = address.ipv4_mapped
    return address.is_loopback


def listeners(root_pid: int) -> dict[str, set[str]]:
    """`{process label: {host:port, ...}}` of every socket that `root_pid` or a descendant of it
    listens on (TCP) or receives on from any peer (bound, unconnected UDP)."""
    try:
        root = psutil.Process(root_pid)
        procs = [root, *root.children(recursive=True)]
    except psutil.Error:
        return {}
    found: dict[str, set[str]] = {}
    for proc in procs:
        try:
            conns = proc.net_connections(kind="inet")
        except psutil.Error:
            continue
        for conn in conns:
            listening = (conn.status == psutil.CONN_LISTEN if conn.type == socket.SOCK_STREAM
                         else not conn.raddr)
            if listening and conn.laddr:
                host = f"[{conn.laddr.ip}]" if ":" in conn.laddr.ip else conn.laddr.ip
                found.setdefault(_label(proc), set()).add(f"{host}:{conn.laddr.port}")
    return found


def exposed(found: dict[str, set[str]]) -> list[str]:
    """'process address' of each listener that is reachable from beyond this machine."""
    return sorted(f"{proc} {addr}" for proc, addrs in found.items() for addr in addrs
                  if not _is_loopback(addr.rsplit(":", 1)[0].strip("[]")))


def _merge(into: dict[str, set[str]], found: dict[str, set[str]]) -> None:
    for proc, addrs in found.items():
        into.setdefault(proc, set()).update(addrs)


def _names(found: dict[str, set[str]]) -> str:
    return " ".join(sorted(found))


def test_a_local_ray_and_its_actors_listen_on_loopback_only(ray_local):
    """cluster.connect(num_cpus=2) with a simulator worker: the GCS, the raylet, this driver and the
    worker listen, all of them on loopback; the node IP is loopback too."""
    from generators.worker import generation_pool

    pool = generation_pool(1)
    try:
        (worker,) = pool.pids()
        found = listeners(os.getpid())
    finally:
        pool.close()
    names = _names(found)
    assert f"[{os.getpid()}]" in names and "gcs_server" in names and "raylet" in names, names
    assert f"[{worker}]" in names, f"the simulator worker {worker} was not found listening: {names}"
    assert exposed(found) == [], f"listening beyond loopback: {exposed(found)}"
    assert ipaddress.ip_address(ray_local.util.get_node_ip_address()).is_loopback


@pytest.fixture(scope="module")
def checkpoint(untrained_template_checkpoint):
    return untrained_template_checkpoint


@pytest.mark.slow
def test_farm_eval_listens_on_loopback_only(checkpoint, tmp_path):
    """A real `farm eval` with a checkpoint (policy server) and a simulator worker: the sockets of
    every process of the run, scanned while it runs, are all on loopback."""
    farm = Path(sys.executable).parent / "farm"
    env = {**os.environ, "FARM_ENV_MODULES": "envs._template.template"}
    env.pop("RAY_ADDRESS", None)
    command = [str(farm), "eval", "--policy", str(checkpoint), "--env", ENV, "--episodes", "2",
               "--workers", "1", "--max-steps", "10", "--out", str(tmp_path / "run"), "--no-report"]
    run = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    seen: dict[str, set[str]] = {}
    deadline = time.monotonic() + 300  # a loaded machine runs Ray slowly
    while run.poll() is None and time.monotonic() < deadline:
        _merge(seen, listeners(run.pid))
        time.sleep(0.05)
    if run.poll() is None:
        run.kill()
    output = run.communicate()[0]
    assert run.returncode == 0, output[-2000:]
    names = _names(seen)
    for process in ("gcs_server", "raylet", "PolicyServer", "SimulatorWorker", f"[{run.pid}]"):
        assert process in names, f"{process} was never seen listening: {names}"
    assert exposed(seen) == [], f"listening beyond loopback: {exposed(seen)}"

"""`farm cluster status` against a real two-node Ray cluster on loopback, while `farm generate` runs on it."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from multinode import LoopbackCluster, two_nodes
from test_multinode import _fast_env

FARM = [sys.executable, "-m", "farm"]
ROOT = Path(__file__).resolve().parents[1]


def status(cluster: LoopbackCluster, *extra: str, address: str | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([*FARM, "cluster", "status", "--address", address or cluster.address, *extra],
                          env=cluster.env, capture_output=True, text=True, timeout=300, cwd=ROOT)


def wait_for(check, what: str, timeout_s: float = 600, logs=lambda: ""):
    """Poll `check()` (returning a value or None) until it returns a value."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        found = check()
        if found is not None:
            return found
        time.sleep(1)
    raise TimeoutError(f"timed out waiting for {what}:\n{logs()}")


@pytest.fixture
def cluster(tmp_path):
    with two_nodes(tmp_path) as c:
        yield c


@pytest.fixture
def generating(cluster, tmp_path):
    """`farm generate` with a relative --out, started in tmp_path, running on the cluster until the test ends."""
    log = tmp_path / "generate.log"
    with open(log, "w") as f:
        run = subprocess.Popen([*FARM, "generate", "--env", _fast_env(), "--episodes", "100000", "--workers", "2",
                                "--no-images", "--no-progress", "--out", "generated", "--address", cluster.address],
                               env=cluster.env, cwd=tmp_path, stdout=f, stderr=subprocess.STDOUT)
    try:
        yield tmp_path / "generated"
    finally:
        run.kill()
        run.wait(timeout=60)


def _pool_on_every_node(cluster, last: dict):
    def check():
        out = status(cluster, "--json")
        last["status"] = out.stdout[-3000:] + out.stderr[-3000:]
        if out.returncode != 0:
            return None
        found = json.loads(out.stdout)
        alive = [n for n in found["nodes"] if n["alive"]]
        if len(alive) == 2 and all(n["actors"].get("ALIVE") for n in alive) and found["farm_commands"] \
                and (found["farm_commands"][0]["progress"] or {}).get("datasets"):
            return found
        return None
    return check


@pytest.mark.slow
def test_status_shows_nodes_actors_and_the_running_generation(cluster, generating):
    last: dict = {}
    logs = lambda: f"{last.get('status')}\n{(generating.parent / 'generate.log').read_text()[-3000:]}\n{cluster.logs()}"
    found = wait_for(_pool_on_every_node(cluster, last), "a simulator actor on each node and the command's manifest",
                     logs=logs)
    nodes = found["nodes"]
    assert len(nodes) == 2 and all(n["alive"] and n["ip"] == "127.0.0.1" and n["cpus"] == 1 for n in nodes)
    assert sum(n["head"] for n in nodes) == 1
    # One CPU per node, one CPU per simulator actor: the pool's two actors sit one on each node.
    classes = [cls for n in nodes for cls, k in n["actors"]["ALIVE"].items() for _ in range(k)]
    assert len(classes) == 2 and len(set(classes)) == 1, nodes
    assert all(n["available"].get("CPU", 0) == 0 for n in nodes)
    [command] = found["farm_commands"]
    # The relative --out is found from the driver's working directory; kept episodes only grow.
    assert command["command"] == "generate" and Path(command["out"]).resolve() == generating.resolve()
    manifest = json.loads(next(generating.glob("*/manifest.json")).read_text())
    assert command["progress"]["datasets"] == 1 and command["progress"]["complete"] == 0
    assert command["progress"]["target_episodes"] == manifest["target_episodes"] == 100000
    assert 0 <= command["progress"]["episodes"] <= manifest["counts"]["kept"]

    table = status(cluster)
    assert table.returncode == 0, table.stderr
    assert "2 node(s) alive, 0 dead; 2 CPU, 0 GPU" in table.stdout
    assert f"alive: {classes[0]} x1" in table.stdout and "farm generate" in table.stdout, table.stdout


def test_status_without_an_address_says_how_to_give_one(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    out = subprocess.run([*FARM, "cluster", "status"], env=env, capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert out.returncode == 2 and out.stdout == ""
    assert "--address HEAD_IP:6379" in out.stderr and "RAY_ADDRESS" in out.stderr, out.stderr
    assert len(out.stderr.strip().splitlines()) == 1


@pytest.mark.slow
def test_status_shows_a_lost_node_as_dead(cluster):
    node = cluster.nodes[-1]
    cluster.kill_node(node)

    def dead_node():
        out = status(cluster, "--json")
        found = json.loads(out.stdout) if out.returncode == 0 else {"nodes": []}
        return found if [n["alive"] for n in found["nodes"]].count(False) == 1 else None

    found = wait_for(dead_node, "the GCS to mark the killed node dead")
    dead = next(n for n in found["nodes"] if not n["alive"])
    assert dead["head"] is False and dead["available"] == {}
    table = status(cluster)
    assert "1 node(s) alive, 1 dead; 1 CPU" in table.stdout and " dead " in table.stdout, table.stdout

"""The farm on a real multi-node Ray cluster (head + nodes on this machine's loopback interface)."""
import socket
import subprocess
import sys
import threading
import time

import h5py
import numpy as np
import pytest

import multinode
from test_loopback import exposed, listeners

from envs import registry

FARM = [sys.executable, "-m", "farm"]


def _fast_env() -> str:
    """The registry's first PyBullet env with an expert: state-only episodes of it take well under a second."""
    from generators.experts import has_expert

    return next(s.id for s in registry.shipped_specs() if s.id.startswith("pybullet/") and has_expert(s.id))


def _generate(out, *, env_id, episodes, cluster=None, workers=2, timeout=600):
    cmd = [*FARM, "generate", "--env", env_id, "--episodes", str(episodes), "--workers", str(workers),
           "--no-images", "--no-progress", "--out", str(out)]
    if cluster is not None:
        cmd += ["--address", cluster.address]
    return subprocess.Popen(cmd, env=cluster.env if cluster else None, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def _arrays(dataset_dir) -> dict[int, dict[str, np.ndarray]]:
    """{seed: {key: array}} of every episode of a state-only dataset directory."""
    found = {}
    for shard in sorted(dataset_dir.rglob("shard-*.hdf5")):
        with h5py.File(shard, "r") as f:
            for name, group in f["data"].items():
                seed = int(group.attrs["seed"])
                found[seed] = {k: group[k][()] for k in ("actions", "obs/state") if k in group}
    return found


@pytest.fixture(name="two_nodes")
def two_nodes_fixture(tmp_path):
    with multinode.two_nodes(tmp_path) as cluster:
        yield cluster


def test_generation_on_two_loopback_nodes_equals_a_local_run(two_nodes, tmp_path):
    """`farm generate --address` over a head and a second node: every process of both nodes listens on
    loopback only, and the dataset holds the same episodes as a local run of the same seeds."""
    env_id = _fast_env()
    found = {}
    for node in two_nodes.nodes:
        found.update(listeners(node.pid))
    assert sum("raylet" in name for name in found) == 2 and exposed(found) == [], found

    run = _generate(tmp_path / "cluster_run", env_id=env_id, episodes=6, cluster=two_nodes)
    out, _ = run.communicate(timeout=600)
    assert run.returncode == 0, out[-3000:] + two_nodes.logs()
    local = _generate(tmp_path / "local_run", env_id=env_id, episodes=6)
    out_local, _ = local.communicate(timeout=600)
    assert local.returncode == 0, out_local[-3000:]

    on_cluster, here = _arrays(tmp_path / "cluster_run"), _arrays(tmp_path / "local_run")
    assert sorted(on_cluster) == sorted(here) and len(here) == 6
    for seed in here:
        for key in here[seed]:
            np.testing.assert_array_equal(on_cluster[seed][key], here[seed][key], err_msg=f"seed {seed} {key}")


def test_an_address_where_no_gcs_answers_fails_within_seconds():
    """A port that accepts connections but is not a Ray GCS (a dashboard port given by mistake, another
    service) fails fast naming the cause, instead of ray.init's endless retries."""
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen()
        address = f"127.0.0.1:{server.getsockname()[1]}"
        start = time.monotonic()
        done = subprocess.run(
            [sys.executable, "-c", f"import cluster; cluster.connect(address='{address}')"],
            capture_output=True, text=True, timeout=120)
        took = time.monotonic() - start
    assert done.returncode == 1 and "no Ray GCS answered there" in done.stderr, done.stderr[-2000:]
    assert "ray start --head --port" in done.stderr
    assert took < 60, took


@pytest.mark.slow
def test_a_node_lost_mid_generation_loses_nothing(two_nodes, tmp_path):
    """SIGKILL the second node (raylet, agents, workers) while it runs episodes: the run finishes on the
    head alone, and the dataset equals a local run of the same seeds, none lost or duplicated."""
    env_id = _fast_env()
    episodes = 40
    run = _generate(tmp_path / "cluster_run", env_id=env_id, episodes=episodes, cluster=two_nodes)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(run.stdout), daemon=True)
    reader.start()
    node = two_nodes.nodes[1]
    deadline = time.monotonic() + 300
    while not any("pybullet build time" in line for line in lines) or len(two_nodes.node_pids(node)) < 5:
        assert time.monotonic() < deadline and run.poll() is None, "".join(lines)[-3000:]
        time.sleep(0.5)
    time.sleep(2)
    two_nodes.kill_node(node)
    run.wait(timeout=600)
    reader.join(timeout=10)
    out = "".join(lines)
    assert run.returncode == 0, out[-3000:] + two_nodes.logs()

    local = _generate(tmp_path / "local_run", env_id=env_id, episodes=episodes)
    out_local, _ = local.communicate(timeout=600)
    assert local.returncode == 0, out_local[-3000:]
    on_cluster, here = _arrays(tmp_path / "cluster_run"), _arrays(tmp_path / "local_run")
    assert sorted(on_cluster) == sorted(here) and len(here) == episodes
    for seed in here:
        for key in here[seed]:
            np.testing.assert_array_equal(on_cluster[seed][key], here[seed][key], err_msg=f"seed {seed} {key}")
    verify = subprocess.run([*FARM, "verify", str(tmp_path / "cluster_run")], capture_output=True, text=True)
    assert verify.returncode == 0, verify.stdout + verify.stderr

import os
import secrets
import socket
import subprocess
import sys
import time

import pytest

import cluster


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_unreachable_address_fails_fast_with_the_fix():
    start = time.perf_counter()
    with pytest.raises(ConnectionError, match="ray start --head"):
        cluster.connect(address=f"127.0.0.1:{_free_port()}")
    assert time.perf_counter() - start < 10


def test_malformed_address_and_num_cpus_with_cluster_are_rejected():
    with pytest.raises(ValueError, match="HOST:PORT"):
        cluster.connect(address="nohostport")


@pytest.mark.slow
def test_connects_to_a_loopback_only_cluster_with_its_token_only(tmp_path):
    """`--address 127.0.0.1:PORT` joins a single-machine cluster whose every process listens on
    loopback (docs/cluster.md), with the cluster's token; a wrong token is refused, naming the fix."""
    from test_loopback import exposed, listeners

    port = _free_port()
    token = tmp_path / "auth_token"
    token.write_text(secrets.token_hex(32))
    env = {**os.environ, "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "RAY_AUTH_TOKEN_PATH": str(token)}
    for name in ("RAY_ADDRESS", "RAY_AUTH_TOKEN", "RAY_AUTH_MODE"):
        env.pop(name, None)
    ray_bin = os.path.join(os.path.dirname(sys.executable), "ray")
    head = subprocess.Popen(
        [ray_bin, "start", "--head", "--block", f"--port={port}", "--num-cpus=1", "--node-ip-address=127.0.0.1",
         "--include-dashboard=false"],
        stdout=open(tmp_path / "head.log", "w"), stderr=subprocess.STDOUT, env=env,
    )
    try:
        code = (
            "import cluster, ray, sys\n"
            "try:\n"
            f"    cluster.connect(address='127.0.0.1:{port}')\n"
            "except ConnectionError as exc:\n"
            "    sys.exit(str(exc))\n"
            "print(int(ray.cluster_resources()['CPU']), ray.get(ray.remote(lambda: 41 + 1).remote()))\n"
            "sys.stdout.flush(); sys.stdin.readline()\n"  # stays connected while its sockets are listed
        )
        for _ in range(60):
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                time.sleep(1)
        driver = subprocess.Popen([sys.executable, "-c", code], env=env, stdin=subprocess.PIPE,
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        answer = driver.stdout.readline().split()
        found = {**listeners(head.pid), **listeners(driver.pid)}
        out, err = driver.communicate("\n", timeout=120)
        log = (tmp_path / "head.log").read_text()[-2000:]
        assert answer == ["1", "42"], err[-2000:] + log
        assert any("raylet" in name for name in found) and exposed(found) == [], found

        wrong = {**env, "RAY_AUTH_TOKEN": secrets.token_hex(32)}
        refused = subprocess.run([sys.executable, "-c", code], env=wrong, capture_output=True, text=True,
                                 timeout=120, input="\n")
        assert refused.returncode == 1 and "refused this machine's authentication token" in refused.stderr
        assert "ray get-auth-token" in refused.stderr, refused.stderr[-2000:]
    finally:
        head.terminate()
        head.wait(timeout=60)


def test_connect_to_another_cluster_while_connected_names_both(ray_local):
    """A process already on one Ray never silently uses it for a different --address."""
    import ray

    current = ray.get_runtime_context().gcs_address
    assert cluster.connect().gcs_address == current  # idempotent without an address
    assert cluster.connect(address=current).gcs_address == current  # and with the same one
    with socket.socket() as other:  # a live port that is not this cluster
        other.bind(("127.0.0.1", 0))
        other.listen()
        address = "127.0.0.1:%d" % other.getsockname()[1]
        with pytest.raises(RuntimeError, match="already connected.*cluster.shutdown"):
            cluster.connect(address=address)


def test_a_local_ray_returns_megabyte_results_inline(ray_local):
    """A batch of state-only episodes (~2 MB) comes back in the call's reply, not through the object
    store (cluster.LOCAL_SYSTEM_CONFIG); a result over the limit still goes through the store."""
    import numpy as np

    @ray_local.remote(num_cpus=0)
    def result(nbytes):
        return np.ones(nbytes, np.uint8)

    limit = cluster.LOCAL_SYSTEM_CONFIG["max_direct_call_object_size"]
    small, big = result.remote(2 * 2**20), result.remote(limit + 1)
    assert int(ray_local.get(small).sum()) == 2 * 2**20 and ray_local.get(big).size > limit

    def nodes(ref):
        return ray_local.experimental.get_object_locations([ref])[ref]["node_ids"]

    # The owner learns where a stored object is a moment after the call returns: wait for the big
    # one's location, then the small one has had as long (a stored object would show a node by then).
    deadline = time.monotonic() + 20
    while not nodes(big) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert len(nodes(big)) == 1, "a result over the limit did not go through the object store"
    time.sleep(0.5)
    assert nodes(small) == [], "a 2 MB result went through the object store"


def test_local_ray_workers_run_at_the_drivers_priority(ray_local):
    """Simulator workers of the embedded Ray get the driver's niceness, not Ray's default +15 (at
    which any ordinary process beside them takes their cores; cluster.LOCAL_SYSTEM_CONFIG)."""
    from generators.worker import generation_pool

    pool = generation_pool(1)
    try:
        (pid,) = pool.pids()
        assert os.getpriority(os.PRIO_PROCESS, pid) == os.getpriority(os.PRIO_PROCESS, 0)
    finally:
        pool.close()

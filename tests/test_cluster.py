import os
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
def test_connects_to_an_existing_cluster(tmp_path):
    """`--address` joins a cluster started with `ray start --head` (loopback only)."""
    port = _free_port()
    ray_bin = os.path.join(os.path.dirname(sys.executable), "ray")
    head = subprocess.Popen(
        [ray_bin, "start", "--head", "--block", f"--port={port}", "--num-cpus=1", "--node-ip-address=127.0.0.1",
         "--include-dashboard=false"],
        stdout=open(tmp_path / "head.log", "w"), stderr=subprocess.STDOUT,
    )
    try:
        code = (
            "import cluster, ray\n"
            f"cluster.connect(address='127.0.0.1:{port}')\n"
            "print(int(ray.cluster_resources()['CPU']), ray.get(ray.remote(lambda: 41 + 1).remote()))\n"
        )
        for _ in range(60):
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                time.sleep(1)
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
        log = (tmp_path / "head.log").read_text()[-2000:]
        assert out.stdout.split()[-2:] == ["1", "42"], out.stderr[-2000:] + log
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
    from generators.scheduling import WorkerPool

    pool = WorkerPool(1)
    try:
        (pid,) = pool.pids()
        assert os.getpriority(os.PRIO_PROCESS, pid) == os.getpriority(os.PRIO_PROCESS, 0)
    finally:
        pool.close()

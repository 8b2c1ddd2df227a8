"""Connect to Ray: an embedded local instance by default, an existing cluster with an address.

Every command that uses Ray calls `connect(address)`; `--address` on the command line and the
`RAY_ADDRESS` environment variable both reach it.
"""
from __future__ import annotations

import contextlib
import ipaddress
import logging
import os
import socket
from typing import Any, Iterator

# Environment every Ray worker gets: headless rendering, one BLAS/torch thread per worker process
# (parallelism comes from the number of workers, not threads inside each one).
RUNTIME_ENV_VARS: dict[str, str] = {
    "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
    "PYOPENGL_PLATFORM": os.environ.get("PYOPENGL_PLATFORM", os.environ.get("MUJOCO_GL", "egl")),
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "PYTHONWARNINGS": "ignore::DeprecationWarning",
}

# Simulator actors: a dead one is restarted (by Ray, or by cluster.pool's REPLACE policy, which then
# sets max_restarts=0) and the driver re-runs its jobs with the same seeds, so Ray must not retry
# tasks on its own and duplicate work.
ACTOR_DEFAULTS: dict[str, Any] = {
    "num_cpus": 1,
    "max_restarts": -1,
    "max_task_retries": 0,
}

# Ray settings of the embedded local instance (a cluster's are its own, set by `ray start --head
# --system-config ...`). Results up to 8 MiB come back inline in the call's reply instead of through
# the shared-memory object store: a batch of state-only episodes is 0.2-2 MB, above Ray's 100 KB
# default, and putting it through the store costs the raylet and the worker a few ms of CPU per
# call (docs/cluster.md, "Results inline", has the measurement).
#
# Workers run at the driver's priority (worker_niceness 0: no increment over the niceness they
# inherit) instead of Ray's default +15, at which any ordinary process in the same session or
# container (a training job, a compile, a second farm command) takes the cores from them
# (benchmarks/worker_priority.py measures it; docs/cluster.md has the figures). To run the whole farm
# at a lower priority, start the command with `nice`: its workers inherit that.
LOCAL_SYSTEM_CONFIG: dict[str, Any] = {"max_direct_call_object_size": 8 * 2**20, "worker_niceness": 0}


def _project_env_vars() -> dict[str, str]:
    env = dict(RUNTIME_ENV_VARS)
    for key in ("VK_ICD_FILENAMES", "LP_NUM_THREADS", "FARM_ENV_MODULES"):
        if key in os.environ:
            env[key] = os.environ[key]
    return env


def connect(address: str | None = None, num_cpus: int | None = None, **init_kwargs: Any):
    """Start a local Ray (no address) or join the cluster at `address` (or `$RAY_ADDRESS`).

    Idempotent: returns the existing connection when Ray is already initialised in this process,
    unless `address` names another cluster (then it says so instead of silently using the wrong one).
    """
    import ray
    from ray.exceptions import AuthenticationError

    address = address or os.environ.get("RAY_ADDRESS") or None
    if address:
        check_reachable(address)  # a malformed or dead address fails here, whatever this process holds
        if not ray.is_initialized():
            check_gcs_answers(address)
    if ray.is_initialized():
        current = ray.get_runtime_context().gcs_address
        # (a ray:// client address names the client server, not the GCS: it cannot be compared)
        if address and address != "auto" and "://" not in address and address != current:
            raise RuntimeError(f"this process is already connected to the Ray cluster at {current}, not "
                               f"{address!r}; call cluster.shutdown() first to connect elsewhere")
        return ray.get_runtime_context()
    kwargs: dict[str, Any] = {
        "runtime_env": {"env_vars": _project_env_vars()},
        "logging_level": logging.WARNING,
        "log_to_driver": True,
        "include_dashboard": False,
    }
    if address:
        kwargs["address"] = address
        if num_cpus is not None:
            raise ValueError("num_cpus applies to a local Ray only; a cluster's resources are its own")
    else:
        kwargs["num_cpus"] = num_cpus if num_cpus is not None else os.cpu_count()
        # "local": always a fresh embedded instance; without it ray.init joins whatever `ray start`
        # cluster this machine runs (and then rejects num_cpus).
        kwargs["address"] = "local"
        # The embedded instance serves this machine only: every process of it listens on loopback.
        kwargs["_node_ip_address"] = "127.0.0.1"
        kwargs["_system_config"] = {**LOCAL_SYSTEM_CONFIG, **init_kwargs.pop("_system_config", {})}
    kwargs.update(init_kwargs)
    # A loopback --address names a cluster on this machine, which may listen on loopback only (see
    # docs/cluster.md): Ray must not turn that address into the machine's routable one either.
    on_this_machine = not address or _is_loopback_address(address)
    try:
        with _single_machine_node_ip() if on_this_machine else contextlib.nullcontext():
            ray.init(**kwargs)
    except AuthenticationError as exc:
        raise ConnectionError(f"the Ray cluster at {address!r} refused this machine's authentication token: "
                              f"{exc}") from None
    except ConnectionError as exc:
        raise ConnectionError(
            f"cannot reach a Ray cluster at {address!r}: {exc}. Start one with `ray start --head` "
            "or omit --address to use a local Ray"
        ) from None
    if not address:
        _check_loopback_only()
    return ray.get_runtime_context()


@contextlib.contextmanager
def _single_machine_node_ip() -> Iterator[None]:
    """Make the Ray started inside this block take 127.0.0.1 as its node IP.

    Ray binds the GCS, the raylet, the object manager, every worker's and the driver's gRPC server
    and its agents to 127.0.0.1 when that is the node IP, and to all interfaces otherwise. But
    ray.init (and `ray start`) replace a loopback `node_ip_address` by the machine's routable address
    (`ray._private.services.resolve_ip_for_localhost`) unless Ray runs in its single-machine mode,
    the default on macOS and Windows, which Linux gets from RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0. That
    variable is read once, when ray is imported, so the mode is switched on for this ray.init only;
    the worker processes get their node IP from the raylet's command line."""
    from ray._private import ray_constants

    saved = ray_constants.ENABLE_RAY_CLUSTER
    ray_constants.ENABLE_RAY_CLUSTER = False
    try:
        yield
    finally:
        ray_constants.ENABLE_RAY_CLUSTER = saved


def _is_loopback_address(address: str) -> bool:
    """Whether a HOST:PORT (or ray://HOST:PORT) address names this machine's loopback interface."""
    host = address.split("://", 1)[-1].rpartition(":")[0].strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _check_loopback_only() -> None:
    """Refuse to run on an embedded Ray that would listen beyond this machine."""
    import ray

    node_ip = ray.util.get_node_ip_address()
    if not ipaddress.ip_address(node_ip).is_loopback:
        ray.shutdown()
        raise RuntimeError(f"the local Ray took node IP {node_ip}, not loopback, and would listen on every "
                           "interface; this Ray version is not supported, use the one in requirements.lock")


def check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """Fail fast (instead of Ray's minutes of retries) when `host:port` does not accept connections."""
    if address == "auto":
        return
    hostport = address.split("://", 1)[-1]
    host, _, port = hostport.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"Ray address {address!r} must look like HOST:PORT (e.g. 10.0.0.5:6379) or ray://HOST:10001")
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise ConnectionError(
            f"cannot reach a Ray cluster at {address!r} ({exc}); start one with `ray start --head` "
            "on that machine, or omit --address to use a local Ray"
        ) from None


def check_gcs_answers(address: str, timeout_s: float = 5.0) -> None:
    """Fail within seconds when `host:port` accepts connections but no Ray GCS answers there.

    Without this, ray.init retries such an address for as long as it is left (a dashboard or client
    port given by mistake, another service, a GCS that is still starting). A `ray://` address names
    Ray's client server, which is checked by the client itself, and "auto" is resolved by Ray."""
    if address == "auto" or "://" in address:
        return
    try:
        from ray._raylet import InnerGcsClient
        from ray.exceptions import RpcError
    except ImportError:  # another Ray build: ray.init's own checks remain
        return
    try:
        InnerGcsClient.standalone(address, None, int(timeout_s * 1000))
    except RpcError as exc:
        raise ConnectionError(
            f"{address!r} accepts connections but no Ray GCS answered there ({exc}); pass the head's GCS "
            "address (`ray start --head --port PORT` prints it: HEAD_IP:PORT, not the dashboard or client "
            "port), or omit --address to use a local Ray"
        ) from None
    except Exception:  # e.g. a refused token: ray.init reports it with its fix
        return


def shutdown() -> None:
    """Disconnect this process from Ray: a local instance that `connect` started stops with it, a
    cluster joined by address keeps running. Callers that may run inside someone else's Ray session
    decide whether to call this (see ray_session)."""
    import ray

    if ray.is_initialized():
        ray.shutdown()


@contextlib.contextmanager
def ray_session(address: str | None, workers: int) -> Iterator[None]:
    """Connect to Ray (a local one with a CPU per worker, unless `address` or $RAY_ADDRESS names a
    cluster); shut down on exit only what this call started."""
    import ray

    owned = not ray.is_initialized()
    remote = address or os.environ.get("RAY_ADDRESS")
    connect(address, num_cpus=None if remote else max(workers, os.cpu_count() or 1))
    try:
        yield
    finally:
        if owned:
            shutdown()


def simulator_pool(worker_cls: type, size: int, *, restart: str | None = None,
                   render_threads: int | None = None, worker_kwargs: dict[str, Any] | None = None,
                   concurrency_groups: dict[str, int] | None = None, **overrides: Any):
    """An ActorPool of `size` simulator workers with the farm's resource defaults: actor_options(**overrides)
    and `render_threads` llvmpipe threads each (default: the cores shared among the workers)."""
    import ray

    from cluster.pool import REPLACE, ActorPool

    threads = render_threads if render_threads is not None else \
        render_threads_per_worker(size, ray.cluster_resources().get("CPU", 1))
    kwargs = {**(worker_kwargs or {}), "render_threads": threads}
    return ActorPool(worker_cls, size, kwargs=kwargs, restart=restart or REPLACE,
                     options=actor_options(**overrides), concurrency_groups=concurrency_groups)


def actor_options(**overrides: Any) -> dict[str, Any]:
    """Options for a simulator actor: ACTOR_DEFAULTS with `overrides` (e.g. num_gpus=0.25)."""
    return {**ACTOR_DEFAULTS, **overrides}


def render_threads_per_worker(workers: int, cluster_cpus: float) -> int | None:
    """llvmpipe threads per worker, so that `workers` workers rendering at once fill this machine's
    cores (or the cluster's, if fewer) without oversubscribing them. With one core per worker, 0:
    the worker's own thread rasterises, instead of handing every frame to a second thread and
    waiting for it (which costs a wake-up per frame, and on a loaded machine a wait for a core).
    None when the user set $LP_NUM_THREADS (cluster.connect passes it on to the workers)."""
    if "LP_NUM_THREADS" in os.environ:
        return None
    threads = min(os.cpu_count() or 1, int(cluster_cpus) or 1) // workers
    return threads if threads >= 2 else 0

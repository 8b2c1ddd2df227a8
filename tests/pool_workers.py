"""A worker class and its jobs for tests/test_pool.py, in a module the Ray workers can import."""
from __future__ import annotations

import os
import time
from dataclasses import dataclass

from cluster.worker import PoolWorker


@dataclass(frozen=True)
class Job:
    """`kind`: "value" returns `n` squared, "crash" ends the worker process, "hang" sleeps `n` s."""

    n: int
    kind: str = "value"


class Closable:
    def __init__(self, name, closed):
        self.name, self.closed = name, closed

    def close(self):
        self.closed.append(self.name)


class SquareWorker(PoolWorker):
    """Squares numbers in an env cache slot of its own; a "crash" job kills its process."""

    def make_env(self, env_id, config):
        return Closable(env_id, [])

    def run_job(self, job: Job):
        self.envs.get("square", {})
        if job.kind == "crash":
            os._exit(1)  # as a segfaulting simulator would
        if job.kind == "hang":
            time.sleep(job.n)
        end = time.process_time() + 0.002
        while time.process_time() < end:  # some CPU, so per-job timing has something to measure
            pass
        return job.n * job.n

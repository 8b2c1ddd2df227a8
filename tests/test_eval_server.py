"""A checkpoint's policy server killed (kill -9) or frozen (kill -STOP) mid-run: replaced, its episodes
re-run, the records say so."""
import json
import os
import signal
import threading
import time
from pathlib import Path

import psutil
import pytest

import envs._template.template  # noqa: F401  (registers template/planar2/reach here)
from evaluation import EvalConfig, evaluate, read_records
from evaluation.records import OK, SERVER_ERROR
from evaluation.report import build_report, render_markdown

ENV = "template/planar2/reach"
EPISODES = 8


@pytest.fixture(scope="module")
def checkpoint(untrained_template_checkpoint):
    return untrained_template_checkpoint


def _policy_server_pids() -> list[int]:
    """PolicyServer actor processes of this test's own Ray (descendants of this process only)."""
    pids = []
    for proc in psutil.Process(os.getpid()).children(recursive=True):
        try:
            if "PolicyServer" in " ".join(proc.cmdline()):
                pids.append(proc.pid)
        except psutil.Error:
            continue
    return pids


class ServerKiller(threading.Thread):
    """Sends `signum` to the policy server once `after` episodes are on disk (so: mid-run)."""

    def __init__(self, out: Path, after: int, signum=signal.SIGKILL):
        super().__init__(daemon=True)
        self.out, self.after, self.signum = out, after, signum
        self.killed: list[int] = []
        self.recorded_at_kill = -1

    def run(self) -> None:
        deadline = time.monotonic() + 120
        records = self.out / "records.jsonl"
        while time.monotonic() < deadline:
            done = len(records.read_text().splitlines()) if records.exists() else 0
            pids = _policy_server_pids()
            if done >= self.after and len(pids) == 1:
                os.kill(pids[0], self.signum)
                self.killed, self.recorded_at_kill = pids, done
                return
            time.sleep(0.01)


def _run(checkpoint, out: Path, retries: int, signum=signal.SIGKILL, **options):
    killer = ServerKiller(out, after=2, signum=signum)
    killer.start()
    summary = evaluate(EvalConfig(policies=[str(checkpoint)], envs=[ENV], out=str(out), episodes=EPISODES,
                                  workers=2, retries=retries, env_modules=["envs._template.template"], base_seed=0,
                                  **options))
    killer.join(timeout=5)
    assert killer.killed and 2 <= killer.recorded_at_kill < EPISODES, "the server was not killed mid-run"
    lines = [json.loads(line) for line in (out / "records.jsonl").read_text().splitlines()]
    assert sorted(r["seed"] for r in lines) == list(range(EPISODES))  # every episode exactly once
    return summary, killer.killed[0]


def test_a_killed_policy_server_is_replaced_and_its_episodes_rerun(ray_local, checkpoint, tmp_path):
    summary, pid = _run(checkpoint, tmp_path, retries=2)
    records = {r.seed: r for r in read_records(tmp_path)}
    assert summary.ran == EPISODES and all(r.status == OK for r in records.values())
    rerun = [r for r in records.values() if r.retries]
    assert 1 <= len(rerun) <= 2 * 2  # the episodes running on the server (2 workers x 2 queued), once each
    for r in rerun:
        assert r.retries == 1 and f":{pid}) died" in r.retry_reasons[0]
        assert "policy server of 'untrained-hpt'" in r.retry_reasons[0]
    assert summary.policy_batches["untrained-hpt"]["restarts"] == 1
    assert pid not in _policy_server_pids()
    report = render_markdown(build_report(list(records.values())))
    assert "policy server of 'untrained-hpt'" in report  # listed under errors and retries


def test_without_retries_the_lost_episodes_are_server_errors_not_failures(ray_local, checkpoint, tmp_path):
    summary, pid = _run(checkpoint, tmp_path, retries=0)
    records = list(read_records(tmp_path))
    lost = [r for r in records if r.status == SERVER_ERROR]
    assert lost and all(r.success is None and f":{pid}) died" in r.error for r in lost)
    assert all(r.status == OK for r in records if r.status != SERVER_ERROR)  # the rest ran on the new server
    (row,) = build_report(records).rows
    assert (row.episodes, row.server_errors, row.sim_errors) == (EPISODES - len(lost), len(lost), 0)
    assert f"| {row.episodes} |" in render_markdown(build_report(records))


@pytest.mark.slow  # ~20-35 s: Ray takes seconds to end a process that cannot answer its kill request
def test_a_frozen_policy_server_is_killed_after_the_step_timeout_and_replaced(ray_local, checkpoint, tmp_path):
    start = time.monotonic()
    summary, pid = _run(checkpoint, tmp_path, retries=2, signum=signal.SIGSTOP, step_timeout_s=2.0)
    records = list(read_records(tmp_path))
    assert summary.ran == EPISODES and all(r.status == OK for r in records)
    rerun = [r for r in records if r.retries]
    assert rerun and all(f":{pid}) was killed: no action within the step timeout (2s)" in r.retry_reasons[0]
                         for r in rerun)
    assert summary.policy_batches["untrained-hpt"]["restarts"] == 1
    assert time.monotonic() - start < 90  # the frozen server did not hold the run
    deadline = time.monotonic() + 20  # Ray ends a process that cannot answer its kill request with SIGKILL
    while pid in _policy_server_pids() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert pid not in _policy_server_pids(), "the frozen policy server was left behind"


GPU_PLACEMENT = """
import ray
from evaluation.servers import gpu_share
ray.init(address="local", num_cpus=1, num_gpus=2, include_dashboard=False, log_to_driver=False)

@ray.remote
class Server:
    def gpus(self):
        return ray.get_runtime_context().get_accelerator_ids()["GPU"]

share = gpu_share(2, 3)
servers = [Server.options(num_cpus=0, num_gpus=share).remote() for _ in range(3)]
print(share, sorted(g for s in ray.get([s.gpus.remote() for s in servers], timeout=60) for g in s))
"""


def test_policy_servers_share_the_gpus_so_that_every_one_is_placed():
    # Ray's own scheduler on a local cluster that declares 2 GPUs (only the resource accounting runs:
    # no GPU is needed). A fraction must fit in one GPU: 2/3 each would leave the third server pending.
    import subprocess
    import sys

    from evaluation.servers import gpu_share

    assert [gpu_share(0, 2), gpu_share(0.5, 1), gpu_share(1, 2), gpu_share(4, 2)] == [0.0, 0.0, 0.5, 1.0]
    run = subprocess.run([sys.executable, "-c", GPU_PLACEMENT], capture_output=True, text=True, timeout=180,
                         cwd=Path(__file__).resolve().parent.parent)
    assert run.returncode == 0, run.stderr[-2000:]
    assert run.stdout.strip().splitlines()[-1] == "0.5 ['0', '0', '1']"  # two share GPU 0, one has GPU 1

"""A policy served over websockets by a real `farm serve-policy` process on loopback, evaluated by `farm eval`."""
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

import envs._template.template  # noqa: F401  (registers template/planar2/reach here)
from evaluation import read_records
from evaluation.records import OK, POLICY_ERROR, SERVER_ERROR
from farm.cli import main as farm

ENV = "template/planar2/reach"
EXAMPLE = "evaluation.examples.batched_random:make_policy"
FARM = str(Path(sys.executable).parent / "farm")


@pytest.fixture
def policy_server():
    """`farm serve-policy` of the example policy on a free loopback port: (process, ws:// address)."""
    process = subprocess.Popen([FARM, "serve-policy", EXAMPLE, "--port", "0"], stderr=subprocess.PIPE, text=True)
    line = process.stderr.readline()  # "serving ... at ws://127.0.0.1:PORT", once it listens
    match = re.search(r"ws://127\.0\.0\.1:\d+", line)
    assert match, f"the server did not start: {line}{process.stderr.read() if process.poll() is not None else ''}"
    yield process, match.group(0)
    if process.poll() is None:
        process.kill()
    process.wait(timeout=30)


def test_a_served_policy_is_evaluated_beside_expert_and_random(ray_local, policy_server, tmp_path, monkeypatch,
                                                                capsys):
    _, url = policy_server
    monkeypatch.setenv("FARM_ENV_MODULES", "envs._template.template")
    out = tmp_path / "run"
    assert farm(["eval", "--policy", "expert", "--policy", "random", "--policy", url, "--env", ENV, "--episodes", "3",
                 "--workers", "2", "--max-steps", "25", "--out", str(out)]) == 0
    records = read_records(out)
    by_policy = {p: {r.seed: r for r in records if r.policy == p} for p in ("expert", "random", url)}
    assert all(sorted(seeds) == [1000000, 1000001, 1000002] for seeds in by_policy.values())  # paired seeds
    assert all(r.status == OK for r in records)
    outcome = lambda r: (r.success, r.length, round(r.episode_return, 9))  # noqa: E731
    # The server runs the built-in random policy's draws: the same episodes, seed for seed.
    assert {s: outcome(r) for s, r in by_policy[url].items()} == {s: outcome(r) for s, r in by_policy["random"].items()}
    assert f"| {url} | {ENV} |" in capsys.readouterr().out
    assert json.loads((out / "run.json").read_text())["policies"][url] == {"kind": "remote", "url": url}


def test_a_server_that_dies_mid_run_costs_retries_then_server_errors_never_failures(ray_local, policy_server,
                                                                                    tmp_path, monkeypatch):
    process, url = policy_server
    monkeypatch.setenv("FARM_ENV_MODULES", "envs._template.template")
    out = tmp_path / "run"
    killed = threading.Event()

    def kill_after_the_first_record():
        records = out / "records.jsonl"
        deadline = time.monotonic() + 600
        while time.monotonic() < deadline and not (records.exists() and records.read_text().strip()):
            time.sleep(0.02)
        os.kill(process.pid, signal.SIGKILL)
        killed.set()

    killer = threading.Thread(target=kill_after_the_first_record, daemon=True)
    killer.start()
    episodes = 8
    assert farm(["eval", "--policy", url, "--env", ENV, "--episodes", str(episodes), "--workers", "2",
                 "--max-steps", "60", "--retries", "1", "--out", str(out), "--no-report"]) == 0
    killer.join(timeout=5)
    assert killed.is_set()
    records = read_records(out)
    assert sorted(r.seed for r in records) == list(range(1000000, 1000000 + episodes))  # each exactly once
    lost = [r for r in records if r.status == SERVER_ERROR]
    assert lost, "no episode ran after the server died"
    assert not [r for r in records if r.status == POLICY_ERROR]
    for r in lost:
        assert r.success is None and r.retries == 1 and url in r.error  # (its proxy actor, or the server)
        assert all(url in reason for reason in r.retry_reasons)
    assert all(r.status == OK for r in records if r.status != SERVER_ERROR)


def test_an_address_nothing_listens_on_is_refused_before_ray_starts(tmp_path, capsys):
    code = farm(["eval", "--policy", "ws://127.0.0.1:9", "--env", ENV, "--episodes", "1", "--out", str(tmp_path)])
    assert code == 2
    err = capsys.readouterr().err
    assert "policy server ws://127.0.0.1:9" in err and "farm serve-policy pkg.module:factory --port 9" in err

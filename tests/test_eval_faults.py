"""Reliability of `farm eval`: crashed and hanging simulators, bad policy actions, bad requests.

The faulty envs below are the template arm with a fault switched on by env options; Ray workers
import this module (env_modules) so they are registered there too.
"""
import os
import signal
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import envs
from envs._template.template import PLANAR2, TASKS, Planar2Env
from envs.spec import TaskSpec
from evaluation import EvalConfig, PolicyMismatch, build_plan, evaluate, read_records
from evaluation.records import OK, POLICY_ERROR, SIM_ERROR
from generators.experts.base import register_expert
from generators.experts.template import Planar2ReachExpert

FAULTY = replace(PLANAR2, sim="faulty", description="template arm with injectable simulator faults")
MODULE = "tests.test_eval_faults"


@envs.register(FAULTY, [TaskSpec("crash", "reach", 40), TaskSpec("hang", "reach", 40), TaskSpec("nan", "reach", 40)],
               requires=("mujoco",), fault_seeds=[], fault_dir="", fault_step=2)
class FaultyPlanar2Env(Planar2Env):
    """On a fault seed, the first attempt kills its own process (crash) or sleeps forever (hang)."""

    extra_config = {**Planar2Env.extra_config, "fault_seeds": [], "fault_dir": "", "fault_step": 2}

    def _reset_sim(self, seed, options):
        self._seed = seed
        super()._reset_sim(seed, options)

    def _apply_action(self, action):
        if self._seed in self.config["fault_seeds"] and self._elapsed == self.config["fault_step"]:
            self._fault()
        return super()._apply_action(action)

    def _fault(self):
        # A marker per seed makes the fault happen on the first attempt only (the retry succeeds);
        # a file named "always" in the fault directory makes it repeat on every attempt.
        marker = Path(self.config["fault_dir"]) / f"{self.env_spec.task.name}-{self._seed}"
        if marker.exists() and not (Path(self.config["fault_dir"]) / "always").exists():
            return
        marker.touch()
        if self.env_spec.task.name == "crash":
            os.kill(os.getpid(), signal.SIGKILL)
        elif self.env_spec.task.name == "hang":
            time.sleep(3600)


@register_expert("faulty/planar2/*")
class FaultyExpert(Planar2ReachExpert):
    """The template expert; on the `nan` task it returns NaN on seed 1 and a 3-vector on seed 2."""

    def act(self, obs, env):
        seed = env.unwrapped._seed
        if env.unwrapped.env_spec.task.name == "nan" and env.unwrapped.elapsed_steps == 3:
            if seed == 1:
                return np.full(2, np.nan, np.float32)
            if seed == 2:
                return np.zeros(3, np.float32)
        return super().act(obs, env)


def _config(tmp_path, env, fault_seeds=(), episodes=3, workers=2, **kw):
    faults = tmp_path / "faults"
    faults.mkdir(exist_ok=True)
    return EvalConfig(policies=["expert"], envs=[env], out=str(tmp_path / "run"), episodes=episodes, workers=workers,
                      env_modules=[MODULE], env_options={"fault_seeds": list(fault_seeds), "fault_dir": str(faults)},
                      base_seed=0, **kw)


def test_killed_worker_reruns_the_episode_with_the_same_seed(ray_local, tmp_path):
    # One worker: seed 2 is queued behind seed 1 when the worker dies; it must not be charged a retry.
    cfg = _config(tmp_path, "faulty/planar2/crash", fault_seeds=[1], workers=1)
    summary = evaluate(cfg)
    by_seed = {r.seed: r for r in summary.records}
    assert sorted(by_seed) == [0, 1, 2] and all(r.status == OK and r.success for r in by_seed.values())
    assert by_seed[1].retries == 1 and "worker died" in by_seed[1].retry_reasons[0]
    assert by_seed[0].retries == 0 and by_seed[2].retries == 0
    assert len(read_records(cfg.out)) == 3 and len((Path(cfg.out) / "records.jsonl").read_text().splitlines()) == 3


def test_a_crash_in_a_batch_reruns_its_episodes_alone_and_charges_only_the_crasher(ray_local, tmp_path):
    # Short episodes share calls; seed 5 kills its worker on every attempt, inside a batch at first.
    cfg = _config(tmp_path, "faulty/planar2/crash", fault_seeds=[5], episodes=12, workers=1, retries=1)
    (tmp_path / "faults" / "always").touch()
    summary = evaluate(cfg)
    assert summary.calls < summary.ran  # episodes were batched
    by_seed = {r.seed: r for r in summary.records}
    assert sorted(by_seed) == list(range(12))
    crasher = by_seed.pop(5)
    # One uncharged re-run (the batch's death: which episode caused it was not known), then alone:
    # one charged retry (--retries 1), then the error.
    assert crasher.status == SIM_ERROR and (crasher.retries, crasher.batch_reruns) == (1, 1)
    assert "re-run alone" in crasher.retry_reasons[0] and "gave up after 3 attempts" in crasher.error
    assert all(r.status == OK and r.success for r in by_seed.values())
    rerun = [r for r in by_seed.values() if r.batch_reruns]
    assert rerun and all(r.retries == 0 and r.batch_reruns == 1 and "re-run alone" in r.retry_reasons[0]
                         for r in rerun)
    assert len((Path(cfg.out) / "records.jsonl").read_text().splitlines()) == 12
    from evaluation.report import build_report, render_markdown

    report = build_report(summary.records)
    assert [e.seed for e in report.errors] == [5]  # the healthy batch-mates are not listed as errors
    assert f"{len(rerun) + 1} episode(s) ran again alone, uncharged" in render_markdown(report)


def test_a_hang_in_a_batch_is_charged_to_the_episode_that_hung(ray_local, tmp_path):
    cfg = _config(tmp_path, "faulty/planar2/hang", fault_seeds=[5], episodes=12, workers=1, step_timeout_s=1.5)
    summary = evaluate(cfg)
    by_seed = {r.seed: r for r in summary.records}
    assert summary.calls < summary.ran and all(r.status == OK and r.success for r in by_seed.values())
    assert (by_seed[5].retries, by_seed[5].batch_reruns) == (1, 0) and "step hung" in by_seed[5].retry_reasons[0]
    batch_mates = [r for s, r in by_seed.items() if r.batch_reruns]
    assert batch_mates and all(r.retries == 0 and "(seed 5 was running)" in r.retry_reasons[0] for r in batch_mates)


def test_hanging_step_is_killed_after_the_step_timeout_and_retried(ray_local, tmp_path):
    cfg = _config(tmp_path, "faulty/planar2/hang", fault_seeds=[0], episodes=2, step_timeout_s=1.5)
    start = time.monotonic()
    summary = evaluate(cfg)
    by_seed = {r.seed: r for r in summary.records}
    assert by_seed[0].status == OK and by_seed[0].success and by_seed[0].retries == 1
    assert "step hung" in by_seed[0].retry_reasons[0] and "step timeout" in by_seed[0].retry_reasons[0]
    assert time.monotonic() - start < 60  # the hang (an hour) did not hold the run


def test_a_simulator_that_always_crashes_is_an_error_not_a_failure(ray_local, tmp_path):
    cfg = _config(tmp_path, "faulty/planar2/crash", fault_seeds=[0], episodes=2, retries=1)
    (tmp_path / "faults" / "always").touch()
    summary = evaluate(cfg)
    by_seed = {r.seed: r for r in summary.records}
    assert by_seed[0].status == SIM_ERROR and by_seed[0].success is None and by_seed[0].retries == 1
    assert by_seed[1].status == OK and by_seed[1].success
    from evaluation.report import build_report, render_markdown

    report = build_report(summary.records)
    (row,) = report.rows
    assert (row.episodes, row.successes, row.sim_errors) == (1, 1, 1)  # 1/1, not 1/2
    assert "gave up after 2 attempts" in render_markdown(report)


def test_nan_and_misshaped_actions_end_only_their_episode(ray_local, tmp_path):
    cfg = _config(tmp_path, "faulty/planar2/nan", episodes=4)
    summary = evaluate(cfg)
    by_seed = {r.seed: r for r in summary.records}
    assert by_seed[1].status == POLICY_ERROR and "non-finite" in by_seed[1].error and by_seed[1].length == 3
    assert by_seed[2].status == POLICY_ERROR and "shape (3,)" in by_seed[2].error
    assert by_seed[1].retries == 0  # the policy's fault: not re-run
    assert by_seed[0].status == OK and by_seed[3].status == OK and by_seed[0].success


def test_bad_requests_fail_before_any_rollout(tmp_path, monkeypatch):
    import envs._template.template  # noqa: F401

    def plan(**kw):
        base = {"policies": ["expert"], "envs": ["template/planar2/reach"], "out": str(tmp_path), "episodes": 1}
        return build_plan(EvalConfig(**{**base, **kw}))

    with pytest.raises(KeyError, match="did you mean 'template/planar2/reach'"):
        plan(envs=["template/planar2/rech"])
    with pytest.raises(FileNotFoundError, match="neither 'expert', 'random' nor a checkpoint.*did you mean 'expert'"):
        plan(policies=["expret"])
    with pytest.raises(ValueError, match="--episodes must be an integer >= 1"):
        plan(episodes=0)
    with pytest.raises(KeyError, match="unknown suite 'templat'"):
        plan(envs=[], suites=["templat"])
    assert plan(envs=[], suites=["template"]).env_ids == ["template/planar2/reach"]  # a simulator is a suite
    with pytest.raises(ValueError, match="unknown option"):
        plan(env_options={"frame_skipp": 3})
    from envs.registry import _REGISTRY

    monkeypatch.setattr("envs.registry._REGISTRY", dict(_REGISTRY))  # the env below is this test's only
    envs.register(replace(PLANAR2, sim="noexpert"), TASKS, requires=("mujoco",))(Planar2Env)
    with pytest.raises(PolicyMismatch, match="no scripted expert covers env 'noexpert/planar2/reach'"):
        plan(envs=["noexpert/planar2/reach"])
    assert not (tmp_path / "records.jsonl").exists()

"""`farm generate` on real Ray workers, the template env and real HDF5: determinism, resume, faults."""
import json
import os
import signal
import subprocess
import sys

import numpy as np
import pytest

os.environ["FARM_ENV_MODULES"] = "envs._template.template"  # Ray workers register the template env too

import envs  # noqa: E402
import envs._template.template  # noqa: E402,F401
from generators import pipeline  # noqa: E402
from generators.dataset import MANIFEST, FarmDataset  # noqa: E402
from generators.experts import expert_for, rollout  # noqa: E402
from generators.recipe import GenerationSettings, RecipeError, load_recipe, plan_envs  # noqa: E402
from generators.dataset.verify import verify_tree  # noqa: E402

ENV = "template/planar2/reach"
DIRNAME = "template__planar2__reach"
# 20 steps is short enough that some episodes fail: success filtering and counts get exercised.
SETTINGS = GenerationSettings(episodes=8, seed=100, image_size=16, config={"max_episode_steps": 20})


def _plans(**changes):
    fields = {**SETTINGS.__dict__, **changes}
    return plan_envs([ENV], GenerationSettings(**fields))


def _arrays(directory):
    ds = FarmDataset(directory / DIRNAME)
    return [(e.seed, e.states.tobytes(), e.actions.tobytes(), e.sim_states.tobytes(), e.images["top"].tobytes())
            for e in ds.episodes()]


def _manifest(directory):
    return json.loads((directory / DIRNAME / MANIFEST).read_text())


def ray_get_all(pool, method):
    import ray

    return ray.get([getattr(a, method).remote() for a in pool.actors])


def _pool(size, **actor_options):
    from generators.worker import generation_pool

    pool = generation_pool(size, **actor_options)
    pool.pids()  # wait until the workers are up
    return pool


@pytest.fixture(scope="module")
def pool2(ray_local):
    """Two simulator workers shared by this module's runs (starting actors costs more than the episodes)."""
    pool = _pool(2)
    yield pool
    pool.close()


@pytest.fixture(scope="module")
def reference(ray_local, pool2, tmp_path_factory):
    """One uninterrupted 2-worker run, the dataset every other run must reproduce."""
    out = tmp_path_factory.mktemp("reference")
    summary = pipeline.generate(_plans(), out, progress=False, pool=pool2)
    assert summary.complete
    return out


def test_dataset_equals_a_bare_loop_of_the_same_expert_and_seeds(reference):
    m = _manifest(reference)
    assert m["status"] == "complete" and m["counts"]["kept"] == 8
    assert m["counts"]["attempted"] == m["counts"]["kept"] + m["counts"]["failed"] and m["counts"]["failed"] > 0
    env = envs.make(ENV, image_size=16, max_episode_steps=20)
    expert = expert_for(ENV)
    expected = []
    for seed in range(100, 100 + m["counts"]["attempted"]):
        episode, result = rollout(env, expert, seed)
        if result.success:
            expected.append((seed, episode.states.tobytes(), episode.actions.tobytes(),
                             episode.sim_states.tobytes(), episode.images["top"].tobytes()))
    env.close()
    assert _arrays(reference) == expected
    assert [r.ok for r in verify_tree(reference)] == [True]


def test_rerun_with_other_parallelism_gives_the_same_arrays(reference, tmp_path):
    # num_cpus=0: a third worker beside the shared pair on the 2-CPU test Ray (only Ray's bookkeeping).
    pool = _pool(1, num_cpus=0)
    pipeline.generate(_plans(), tmp_path, progress=False, pool=pool, in_flight_per_worker=1)
    pool.close()
    assert _arrays(tmp_path) == _arrays(reference)


def test_interrupted_run_resumes_to_the_uninterrupted_dataset(reference, pool2, tmp_path):
    def interrupt(generation):
        if generation.writer.kept >= 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        pipeline.generate(_plans(), tmp_path, progress=False, on_commit=interrupt, pool=pool2)
    cut = _manifest(tmp_path)
    assert cut["status"] == "in_progress" and 3 <= cut["counts"]["kept"] < 8
    pipeline.generate(_plans(), tmp_path, progress=False, pool=pool2)
    assert _manifest(tmp_path)["status"] == "complete"
    assert _arrays(tmp_path) == _arrays(reference)


def test_an_env_is_finished_when_its_target_is_met_not_when_the_run_ends(pool2, tmp_path):
    seen = []

    def watch(generation):  # called after every committed result, speculative late ones included
        if generation.writer.done:
            seen.append((_manifest(tmp_path)["status"], (tmp_path / DIRNAME / "stats.json").exists()))

    summary = pipeline.generate(_plans(), tmp_path, progress=False, on_commit=watch, pool=pool2)
    assert seen and set(seen) == {("complete", True)}
    assert summary.manifests[ENV] == _manifest(tmp_path)


def test_killed_worker_loses_and_duplicates_nothing(reference, pool2, tmp_path):
    pids, killed = [], []

    def kill_once(generation):
        if not killed:
            os.kill(pids[0], signal.SIGKILL)  # as `kill -9` of the worker process would
            killed.append(pids[0])

    summary = pipeline.generate(_plans(), tmp_path, progress=False, pool=pool2,
                                on_pool=lambda pool: pids.extend(pool.pids()), on_commit=kill_once)
    assert killed and summary.worker_deaths == 1 and summary.reruns >= 1
    assert _manifest(tmp_path)["worker_reruns"] == summary.reruns
    assert _arrays(tmp_path) == _arrays(reference)
    seeds = [s for s, *_ in _arrays(tmp_path)]
    assert len(seeds) == len(set(seeds)) == 8


class _StopThenKillWorker0:
    """Hooks for pipeline.generate: worker 0 is stopped (SIGSTOP) before any work reaches it, then
    killed (SIGKILL) at the first committed episode; `release()` never leaves it stopped."""

    def __init__(self):
        self.pids, self.killed = [], []

    def on_pool(self, pool):
        self.pids.extend(pool.pids())
        os.kill(self.pids[0], signal.SIGSTOP)

    def on_commit(self, generation):
        if not self.killed:
            os.kill(self.pids[0], signal.SIGKILL)
            self.killed.append(self.pids[0])

    def release(self):
        if self.pids and not self.killed:
            os.kill(self.pids[0], signal.SIGKILL)  # never leave a stopped worker behind for later tests


def test_worker_killed_inside_a_batch_reruns_every_episode_of_it(reference, pool2, tmp_path):
    # Worker 0 is stopped before any work reaches it, so both of its batches are surely still in
    # flight when it is killed (after worker 1's first result): every episode of both is re-run.
    worker0 = _StopThenKillWorker0()
    try:
        summary = pipeline.generate(_plans(), tmp_path, progress=False, pool=pool2, batch_size=3,
                                    on_pool=worker0.on_pool, on_commit=worker0.on_commit)
    finally:
        worker0.release()
    # 8 episodes wanted: worker 0 got attempts 0-2 and 6-7 (2 batches), worker 1 attempts 3-5.
    assert worker0.killed and summary.worker_deaths == 1 and summary.reruns == 5
    assert _manifest(tmp_path)["worker_reruns"] == 5
    assert _arrays(tmp_path) == _arrays(reference)
    seeds = [s for s, *_ in _arrays(tmp_path)]
    assert len(seeds) == len(set(seeds)) == 8


def test_the_last_episodes_are_not_queued_behind_a_busy_worker(pool2, tmp_path):
    # Worker 0 is stopped, then killed at the first result: whatever was queued on it is re-run.
    worker0 = _StopThenKillWorker0()
    try:
        summary = pipeline.generate(_plans(episodes=3, keep_failed=True), tmp_path, progress=False, pool=pool2,
                                    batch_size=1, on_pool=worker0.on_pool, on_commit=worker0.on_commit)
    finally:
        worker0.release()
    # Attempts 0 and 1 start on workers 0 and 1; attempt 2, the last, waits for a free worker
    # (worker 1) instead of queueing behind attempt 0 on the stopped worker 0.
    assert worker0.killed and summary.worker_deaths == 1 and summary.reruns == 1
    assert summary.complete and summary.episodes_run == 3


def test_short_episodes_share_worker_calls(pool2, tmp_path):
    # Template episodes take milliseconds: after the first measurements they go several per call.
    plans = _plans(episodes=40, no_images=True, keep_failed=True)
    summary = pipeline.generate(plans, tmp_path, progress=False, pool=pool2)
    assert summary.complete and summary.episodes_run == 40
    assert summary.calls * 2 <= summary.episodes_run and summary.episode_cpu_s > 0


def test_render_threads_share_the_cores_among_the_workers(monkeypatch):
    from cluster import render_threads_per_worker

    monkeypatch.delenv("LP_NUM_THREADS", raising=False)
    monkeypatch.setattr(os, "cpu_count", lambda: 8)
    assert render_threads_per_worker(2, 8) == 4 and render_threads_per_worker(3, 8) == 2
    assert render_threads_per_worker(8, 8) == 0  # one core each: the worker's own thread renders
    assert render_threads_per_worker(1, 2) == 2  # a smaller cluster than this machine bounds it
    monkeypatch.setenv("LP_NUM_THREADS", "3")
    assert render_threads_per_worker(2, 8) is None  # the user's setting reaches the workers as it is


def test_an_episode_that_fails_to_write_leaves_no_partial_demo_in_the_shard(tmp_path):
    import h5py

    from generators.dataset import ShardFile

    env = envs.make(ENV, image_size=16, max_episode_steps=20)
    good, _ = rollout(env, expert_for(ENV), 1)
    bad, _ = rollout(env, expert_for(ENV), 2)
    env.close()
    bad.images = {"top": "not frames"}  # fails after demo_1's group and first arrays were written
    shard = ShardFile(tmp_path / "shard-00000.hdf5", {"env_name": ENV})
    shard.add(0, good)
    with pytest.raises(ValueError):
        shard.add(1, bad)
    shard.add(1, good)
    shard.close()
    with h5py.File(tmp_path / "shard-00000.hdf5") as f:
        assert sorted(f["data"]) == ["demo_0", "demo_1"] and f["data"].attrs["total"] == 2 * good.num_samples
        assert f["data/demo_1/obs/top_image"][()].tobytes() == good.images["top"].tobytes()


def test_corrupt_shard_is_found_by_verify_and_regenerated(reference, pool2, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(pipeline, "MAX_EPISODES_PER_SHARD", 3)  # several shards from a tiny run
    pipeline.generate(_plans(), tmp_path, progress=False, pool=pool2)
    shard = tmp_path / DIRNAME / "shard-00001.hdf5"
    shard.write_bytes(shard.read_bytes()[: shard.stat().st_size // 2])  # truncated, as by a full disk
    [report] = verify_tree(tmp_path)
    assert not report.ok and any("shard-00001.hdf5" in p and "sha256" in p for p in report.problems)
    pipeline.generate(_plans(), tmp_path, progress=False, pool=pool2)
    assert "re-generating shard-00001.hdf5" in capsys.readouterr().err
    assert [r.ok for r in verify_tree(tmp_path)] == [True]
    assert _arrays(tmp_path) == _arrays(reference)


def test_action_noise_keeps_the_clean_expert_action_as_label(pool2, tmp_path):
    pipeline.generate(_plans(episodes=2, action_noise=0.2), tmp_path, progress=False, pool=pool2)
    ds = FarmDataset(tmp_path / DIRNAME)
    env = envs.make(ENV, image_size=16, max_episode_steps=20)
    for ep in ds.episodes(images=False):
        assert not np.allclose(ep.executed_actions, ep.actions)
        # Replaying the executed (noisy) actions from the seed reproduces the recorded states.
        obs, _ = env.reset(seed=ep.seed)
        for t, action in enumerate(ep.executed_actions):
            assert np.allclose(obs["state"], ep.states[t], atol=1e-6)
            obs, *_ = env.step(action)
    env.close()
    assert ds.manifest["generator"]["action_noise"] == 0.2


def test_bad_recipes_fail_naming_the_problem(tmp_path, monkeypatch):
    def no_simulator(*args, **kwargs):
        raise AssertionError("a simulator was started while validating a recipe")

    monkeypatch.setattr(envs.registry, "make", no_simulator)
    cases = {
        "episodes: 1\nenvs: [{env: template/planar2/rech}]": "did you mean 'template/planar2/reach'",
        "episodes: 1\nenvs: [{env: 'template/*/nothing'}]": "no env matches",
        "episodes: 0\nenvs: [{env: template/planar2/reach}]": "episodes must be a positive integer",
        "envs: [{env: template/planar2/reach, episodes: -3}]": "episodes must be a positive integer",
        "envs: [{env: template/planar2/reach, episodes: two}]": "episodes must be a positive integer",
        "episodes: 5\nenvs: [{env: template/planar2/reach, max_attempts: 2}]": "max_attempts must be an integer >= episodes",
        "episodes: 1\nenvs: [{env: template/planar2/reach, action_noise: 3}]": "action_noise",
        "episodes: 1\nenvs: [{env: template/planar2/reach, image_size: 4}]": "image_size",
        "episodes: 1\nenvs: [{env: template/planar2/reach, cameras: [wrist]}]": "unknown camera",
        "episodes: 1\nenvs: [{env: template/planar2/reach, epsiodes: 3}]": "unknown key(s) ['epsiodes']",
        "episodes: 1\nenvs: [{env: gymnasium/adroit/door}]": "no scripted expert covers 'gymnasium/adroit/door'",
        "episodes: 1\nenvs: [{env: template/planar2/reach}, {env: 'template/*/reach'}]": "matched by two entries",
        "episodes: 1\nenvz: []": "unknown key(s) ['envz']",
    }
    for i, (text, message) in enumerate(cases.items()):
        path = tmp_path / f"bad{i}.yaml"
        path.write_text(text)
        with pytest.raises(RecipeError) as info:
            load_recipe(path)
        assert message in str(info.value), (text, str(info.value))
        assert str(path) in str(info.value)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_recipe(tmp_path / "missing.yaml")


def test_cli_rejects_a_bad_recipe_before_starting_anything(tmp_path):
    recipe = tmp_path / "bad.yaml"
    recipe.write_text("episodes: 2\nenvs:\n  - env: robosuite/pnda/Lift\n")
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "farm", "generate", "--recipe", str(recipe), "--out", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "robosuite/pnda/Lift" in proc.stderr and "did you mean 'robosuite/panda/Lift'" in proc.stderr
    assert "Started a local Ray" not in proc.stderr and not out.exists()


def test_cli_flags_become_plans():
    from farm.cli import build_parser
    from farm.commands import generate as command
    from generators import recipe

    args = build_parser().parse_args(["generate", "--env", ENV, "--episodes", "3", "--out", "x", "--seed", "7",
                                      "--no-images", "--max-attempts", "9", "--action-noise", "0.1"])
    [plan] = command._plans(args, recipe)
    assert (plan.episodes, plan.seed, plan.max_attempts, plan.action_noise) == (3, 7, 9, 0.1)
    assert plan.config["render_images"] is False and plan.cameras == []
    args = build_parser().parse_args(["generate", "--recipe", "recipes/smoke.yaml", "--episodes", "1", "--out", "x"])
    plans = command._plans(args, recipe)
    assert len({p.env_id.split("/")[0] for p in plans}) == 5 and all(p.episodes == 1 for p in plans)


@pytest.mark.parametrize("path", ["recipes/smoke.yaml", "recipes/pretrain.yaml"])
def test_shipped_recipes_are_valid(path):
    plans = load_recipe(path)
    assert plans and all(p.episodes > 0 for p in plans)
    if path.endswith("pretrain.yaml"):
        assert len({p.env_id.rsplit("/", 1)[0] for p in plans}) >= 10  # many embodiments


def test_metaworld_reach_with_images(pool2, tmp_path):
    env_id = "metaworld/sawyer/reach-v3"
    plans = plan_envs([env_id], GenerationSettings(episodes=2, image_size=32))
    summary = pipeline.generate(plans, tmp_path, progress=False, pool=pool2)
    assert summary.complete
    # Two workers on the 2-CPU test Ray: each renders in its own thread, not two threads each.
    assert ray_get_all(pool2, "render_threads") == [os.environ.get("LP_NUM_THREADS", "0")] * 2
    [report] = verify_tree(tmp_path)
    assert report.ok and report.episodes == 2
    ds = FarmDataset(tmp_path / envs.spec(env_id).dirname)
    ep = ds.episode(0)
    assert ds.cameras and set(ep.images) == set(ds.cameras) == set(plans[0].cameras)
    assert all(v.shape[1:] == (32, 32, 3) and v.std() > 0 for v in ep.images.values())
    assert ep.success and ds.stats()["episodes"] == 2


def test_an_env_whose_episodes_all_raise_stops_with_the_error(tmp_path):
    from generators.worker import GenerationWorker

    worker = GenerationWorker()  # in-process: the same code a Ray actor runs
    [plan] = _plans()
    generation = pipeline.EnvGeneration(plan, tmp_path, progress=False)
    broken = {**plan.config, "image_size": 3}  # rejected by envs.make inside the worker
    with pytest.raises(pipeline.GenerationError, match=r"template/planar2/reach: its first 3 episodes raised.*image_size"):
        for _ in range(3):
            job = generation.next_job()
            outcome = worker.run_job(type(job)(job.env_id, broken, job.seed, tag=job.tag))
            assert outcome.failed_with_error and outcome.episode is None
            generation.commit(outcome)


def test_more_workers_than_the_cluster_has_cpus_is_an_error_not_a_hang(ray_local):
    from generators.worker import generation_pool

    with pytest.raises(ValueError, match=r"3 workers need 3 CPUs but the Ray cluster has 2; use --workers 2"):
        generation_pool(3)


def test_a_seed_that_always_crashes_its_worker_becomes_a_failed_attempt(ray_local, tmp_path):
    # Seed 1 kills its simulator process on every attempt: after 1 + 3 re-runs it is counted as a
    # failed attempt naming the crashes, and the run goes on to the next seeds instead of stopping
    # there (and stopping there again on every resume). Seed 2, queued behind it on the one worker
    # each time, is re-run without being charged for those deaths: it is kept.
    import tests.test_eval_faults  # noqa: F401  registers faulty/planar2/crash and its expert here
    from generators.worker import generation_pool

    faults = tmp_path / "faults"
    faults.mkdir()
    (faults / "always").touch()
    env_vars = {"FARM_ENV_MODULES": "envs._template.template,tests.test_eval_faults"}
    # The workers import the faulty env too; num_cpus=0: this module's pool2 holds both CPUs.
    pool = generation_pool(1, num_cpus=0, runtime_env={"env_vars": env_vars})
    plans = plan_envs(["faulty/planar2/crash"], GenerationSettings(
        episodes=3, seed=0, no_images=True, config={"fault_seeds": [1], "fault_dir": str(faults)}))
    try:
        summary = pipeline.generate(plans, tmp_path / "out", progress=False, pool=pool, batch_size=1)
    finally:
        pool.close()
    directory = tmp_path / "out" / "faulty__planar2__crash"
    manifest = json.loads((directory / MANIFEST).read_text())
    assert summary.complete and manifest["counts"] == {"attempted": 4, "kept": 3, "failed": 1}
    # 4 deaths of seed 1. At least, not exactly: a call that Ray reports as unavailable
    # (ActorUnavailableError, "may or may not have been executed": an RPC that failed under load)
    # counts as one more death, with one more replacement and re-run, and the same dataset (the counts
    # above and the seeds below).
    assert summary.worker_deaths >= 4 and summary.reruns >= 3  # (an episode queued behind it re-runs too)
    assert [e.seed for e in FarmDataset(directory).episodes(images=False)] == [0, 2, 3]
    (error,) = summary.errors["faulty/planar2/crash"]
    assert error.startswith("seed 1: error: its worker died 4 times")

"""`farm render`: a state-only dataset re-rendered on real Ray workers into the dataset a camera run
would have written; resume after a damaged shard; states that do not reproduce stop the run."""
import json
import os
import shutil
import signal

import h5py
import numpy as np
import pytest

from farm.cli import main
from generators.dataset import MANIFEST, DatasetError, FarmDataset, sha256_file
from generators.render import plan_render, render_dataset, render_datasets
from generators.dataset.verify import verify_dataset

DIRNAME = "metaworld__sawyer__reach-v3"


def _same_episodes(a, b, images=True):
    a, b = FarmDataset(a), FarmDataset(b)
    assert len(a) == len(b)
    for i in range(len(a)):
        x, y = a.episode(i, images), b.episode(i, images)
        assert x.seed == y.seed and np.array_equal(x.states, y.states)
        assert np.array_equal(x.actions, y.actions)
        assert np.array_equal(x.sim_states, y.sim_states)
        if images:
            assert sorted(x.images) == sorted(y.images)
            for cam in x.images:
                np.testing.assert_array_equal(x.images[cam], y.images[cam], err_msg=f"episode {i}, {cam}")


def test_a_state_only_dataset_renders_into_the_dataset_a_camera_run_writes(ray_local, reach_state_only,
                                                                            reach_with_images,
                                                                            tmp_path):
    out = tmp_path / "rendered"
    cameras = FarmDataset(reach_with_images).cameras
    args = ["render", str(reach_state_only), "--out", str(out), "--image-size", "24", "--cameras", *cameras]
    assert main(args) == 0
    assert verify_dataset(out).ok
    _same_episodes(out, reach_with_images)  # pixel for pixel, and the same seeds, states and actions
    manifest = json.loads((out / MANIFEST).read_text())
    assert manifest["status"] == "complete" and manifest["cameras"] == cameras
    assert manifest["rendered_from"]["dataset"] == str(reach_state_only.resolve())
    assert [s["seeds"] for s in manifest["shards"]] == [[0], [1]]  # the source's shards, one for one
    assert (out / "stats.json").read_text() == (reach_state_only / "stats.json").read_text()


def test_a_damaged_output_shard_is_rendered_again_and_the_good_one_kept(ray_local, reach_state_only,
                                                                         tmp_path):
    out = tmp_path / "rendered"
    render_dataset(plan_render(reach_state_only, out, image_size=16), 2, progress=False)
    first, second = sorted(out.glob("shard-*.hdf5"))
    before = first.stat().st_mtime_ns
    second.write_bytes(second.read_bytes()[:300])  # truncated, as by a full disk
    summary = render_dataset(plan_render(reach_state_only, out, image_size=16), 2, progress=False)
    assert (summary.shards_kept, summary.episodes) == (1, 1)
    assert first.stat().st_mtime_ns == before
    assert verify_dataset(out).ok
    _same_episodes(out, reach_state_only, images=False)
    with pytest.raises(DatasetError, match="another dataset or with other settings"):
        render_dataset(plan_render(reach_state_only, out, image_size=32), 2, progress=False)


def test_many_datasets_render_on_one_pool_and_a_finished_rerun_starts_none(ray_local, reach_state_only,
                                                                           tmp_path):
    """Workers cost seconds to start: every dataset of a parent renders on one pool, and a rerun whose
    outputs are complete starts no workers at all."""
    pools, done = [], []
    plans = [plan_render(reach_state_only, tmp_path / name, image_size=16) for name in ("a", "b")]
    summaries = render_datasets(plans, 2, progress=False, on_pool=pools.append,
                                on_done=lambda plan, summary: done.append(plan.out.name))
    assert len(pools) == 1 and done == ["a", "b"]
    assert [s.episodes for s in summaries] == [2, 2]
    assert all(verify_dataset(tmp_path / name).ok for name in ("a", "b"))
    again = render_datasets(plans, 2, progress=False, on_pool=pools.append)
    assert len(pools) == 1 and [(s.episodes, s.shards_kept) for s in again] == [(0, 2), (0, 2)]


def test_states_that_do_not_reproduce_stop_the_render_unfinished(ray_local, reach_state_only, tmp_path):
    source = tmp_path / DIRNAME
    shutil.copytree(reach_state_only, source)
    manifest = json.loads((source / MANIFEST).read_text())
    shard = source / manifest["shards"][1]["file"]
    with h5py.File(shard, "r+") as f:  # the arm's joints moved from step 5 on in demo_1's states
        states = f["data/demo_1/states"]
        tampered = states[()]
        tampered[5:, 1:8] += 0.3
        states[...] = tampered
    manifest["shards"][1]["sha256"] = sha256_file(shard)  # a consistent dataset, so verify passes
    (source / MANIFEST).write_text(json.dumps(manifest))
    out = tmp_path / "rendered"
    with pytest.raises(DatasetError, match=r"demo_1 \(seed 1\): from step 5 its simulator states"):
        render_dataset(plan_render(source, out, image_size=16), 2, progress=False)
    assert json.loads((out / MANIFEST).read_text())["status"] == "in_progress"
    assert not verify_dataset(out).ok  # the first shard is there, but the dataset does not look complete


def test_bad_arguments_fail_before_ray_starts(reach_state_only, tmp_path):
    with pytest.raises(ValueError, match=r"unknown camera\(s\) \['nope'\]"):
        plan_render(reach_state_only, tmp_path / "out", cameras=["nope"])
    with pytest.raises(ValueError, match="is the source dataset itself"):
        plan_render(reach_state_only, reach_state_only)
    broken = tmp_path / DIRNAME
    shutil.copytree(reach_state_only, broken)
    (broken / "shard-00001.hdf5").write_bytes(b"not hdf5")
    with pytest.raises(DatasetError, match="fails `farm verify`"):
        plan_render(broken, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_an_unfinished_source_is_refused_unless_allowed_and_keeps_its_status(ray_local, reach_state_only,
                                                                              tmp_path):
    source = tmp_path / DIRNAME
    shutil.copytree(reach_state_only, source)
    manifest = json.loads((source / MANIFEST).read_text())
    manifest["status"] = "incomplete"
    manifest["status_reason"] = "only 2 of 3 episodes succeeded in 4 attempts"
    (source / MANIFEST).write_text(json.dumps(manifest))
    out = tmp_path / "rendered"
    with pytest.raises(DatasetError, match="status is 'incomplete'"):
        plan_render(source, out)
    assert main(["render", str(source), "--out", str(out), "--image-size", "16", "--allow-incomplete"]) == 0
    rendered = json.loads((out / MANIFEST).read_text())
    assert (rendered["status"], rendered["status_reason"]) == ("incomplete", manifest["status_reason"])
    assert rendered["counts"] == manifest["counts"]


def test_an_episode_the_env_cannot_restore_is_named_with_the_cause(ray_local, reach_state_only, tmp_path):
    """A worker-side error (simulator states one entry short) comes back as one line naming the episode."""
    source = tmp_path / DIRNAME
    shutil.copytree(reach_state_only, source)
    manifest = json.loads((source / MANIFEST).read_text())
    shard = source / manifest["shards"][0]["file"]
    with h5py.File(shard, "r+") as f:
        short = f["data/demo_0/states"][:, :-1]
        del f["data/demo_0/states"]
        f["data/demo_0/states"] = short
    manifest["shards"][0]["sha256"] = sha256_file(shard)
    (source / MANIFEST).write_text(json.dumps(manifest))
    error = r"demo_0 \(seed 0\): re-rendering failed on a worker: ValueError: .*sim state has shape"
    with pytest.raises(DatasetError, match=error):
        render_dataset(plan_render(source, tmp_path / "out", image_size=16), 2, progress=False)


def test_a_killed_worker_loses_and_duplicates_nothing(ray_local, reach_state_only, tmp_path):
    """Worker 0 is stopped before its first episode and killed (SIGKILL, as `kill -9`) a second later,
    while that episode waits on it: it is re-rendered on a fresh worker, and the dataset is the same."""
    import threading

    reference = tmp_path / "reference"
    render_dataset(plan_render(reach_state_only, reference, image_size=16), 2, progress=False)
    pids, timers = [], []

    def kill(pid):
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:  # already gone
            pass

    def stop_then_kill(pool):
        pids.extend(pool.pids())
        os.kill(pids[0], signal.SIGSTOP)
        timers.append(threading.Timer(1.0, kill, (pids[0],)))
        timers[0].start()

    out = tmp_path / "rendered"
    try:
        render_dataset(plan_render(reach_state_only, out, image_size=16), 2, progress=False,
                       on_pool=stop_then_kill)
    finally:
        for timer in timers:
            timer.join()
    assert pids and not os.path.exists(f"/proc/{pids[0]}")
    assert verify_dataset(out).ok
    _same_episodes(out, reference)

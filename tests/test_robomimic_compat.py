"""The farm's HDF5 shards open with robomimic's own readers (robomimic 0.3.0, installed by `make setup`
into .deps/robomimic): its SequenceDataset as its default training config uses it (next_obs, the
train/valid filter keys), its EnvUtils on the shards' env_args, and its get_dataset_info script."""
import copy
import json
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from generators.dataset import FarmDataset
from generators.dataset.hdf5 import split_of

ROBOMIMIC = Path(__file__).resolve().parents[1] / ".deps" / "robomimic"


@pytest.fixture(scope="module")
def robomimic_path():
    if not (ROBOMIMIC / "robomimic" / "__init__.py").exists():
        pytest.fail(f"robomimic is not installed under {ROBOMIMIC}; run `make setup` (target `robomimic`)")
    sys.path.insert(0, str(ROBOMIMIC))
    yield ROBOMIMIC
    sys.path.remove(str(ROBOMIMIC))


@pytest.fixture(scope="module")
def shard(tmp_path_factory, write_template_dataset):
    """Twelve expert episodes of the template env with 16 px images in one shard (one of them, demo_9,
    in robomimic's "valid" split)."""
    return write_template_dataset(tmp_path_factory.mktemp("data") / "template__planar2__reach", 12, 16, 12)


def _env_meta(shard_dir: Path) -> dict:
    """data.attrs["env_args"], read as robomimic's FileUtils.get_env_metadata_from_dataset reads it."""
    with h5py.File(next(shard_dir.glob("shard-*.hdf5")), "r") as f:
        return json.loads(f["data"].attrs["env_args"])


def test_robomimic_sequence_dataset_reads_farm_shard(robomimic_path, shard):
    import robomimic.utils.obs_utils as obs_utils
    from robomimic.utils.dataset import SequenceDataset

    episodes = list(FarmDataset(shard).episodes())
    obs_utils.initialize_obs_modality_mapping_from_dict({"low_dim": ["state"], "rgb": ["top_image"]})
    path = str(next(shard.glob("shard-*.hdf5")))
    ds = SequenceDataset(hdf5_path=path, obs_keys=("state", "top_image"),
                         dataset_keys=("actions", "rewards", "dones"), seq_length=4, pad_seq_length=True,
                         frame_stack=1, hdf5_cache_mode=None, load_next_obs=False)
    total = sum(e.num_samples for e in episodes)
    assert len(ds) == total  # one sequence per time step, padded at episode ends
    first = episodes[0]
    item = ds[0]
    assert np.allclose(item["actions"], first.actions[:4])
    assert np.allclose(item["obs"]["state"], first.states[:4])
    # raw frames, HWC uint8 as stored; robomimic's obs processing turns them into CHW floats later
    assert np.array_equal(item["obs"]["top_image"], first.images["top"][:4])
    last = ds[total - 1]  # the last step of the last episode, padded by repeating it
    assert np.allclose(last["actions"][0], episodes[-1].actions[-1])
    assert np.allclose(last["actions"][1:], episodes[-1].actions[-1])
    ds.close_and_delete_hdf5_handle()


def test_robomimic_dataset_info_script(robomimic_path, shard):
    path = next(shard.glob("shard-*.hdf5"))
    script = robomimic_path / "robomimic" / "scripts" / "get_dataset_info.py"
    run = subprocess.run([sys.executable, str(script), "--dataset", str(path)], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    episodes = list(FarmDataset(shard).episodes())
    assert f"total trajectories: {len(episodes)}" in run.stdout
    assert f"total transitions: {sum(e.num_samples for e in episodes)}" in run.stdout
    assert "observation key top_image with shape" in run.stdout


@pytest.mark.parametrize("split", ["train", "valid"])
def test_robomimic_default_training_reads_next_obs_of_each_split(robomimic_path, shard, split):
    """robomimic's default config: hdf5_load_next_obs=True, every obs key (low-dim and images) with
    its next_obs, the demos of one filter key."""
    import robomimic.utils.obs_utils as obs_utils
    from robomimic.utils.dataset import SequenceDataset

    episodes = list(FarmDataset(shard).episodes())
    expected = [k for k in range(len(episodes)) if split_of(k) == split]
    assert len(expected) == (11 if split == "train" else 1)
    obs_utils.initialize_obs_modality_mapping_from_dict({"low_dim": ["state"], "rgb": ["top_image"]})
    ds = SequenceDataset(hdf5_path=str(next(shard.glob("shard-*.hdf5"))), obs_keys=("state", "top_image"),
                         dataset_keys=("actions", "rewards", "dones"), load_next_obs=True,
                         filter_by_attribute=split, hdf5_cache_mode="all", seq_length=1)
    assert ds.demos == [f"demo_{k}" for k in expected]
    assert len(ds) == sum(episodes[k].num_samples for k in expected)
    i = 0
    for k in expected:  # every step: next_obs is the next step's obs, the last step's is its own
        ep = episodes[k]
        for t in range(ep.num_samples):
            item, nxt = ds[i], min(t + 1, ep.num_samples - 1)
            assert np.array_equal(item["obs"]["state"][0], ep.states[t])
            assert np.array_equal(item["next_obs"]["state"][0], ep.states[nxt])
            assert np.array_equal(item["next_obs"]["top_image"][0], ep.images["top"][nxt])
            assert np.array_equal(item["actions"][0], ep.actions[t])
            i += 1
    ds.close_and_delete_hdf5_handle()


def test_env_args_of_a_family_robomimic_has_no_env_for_rebuild_the_farm_env(robomimic_path, shard):
    import robomimic.utils.env_utils as env_utils

    import envs

    meta = _env_meta(shard)
    assert not env_utils.is_robosuite_env(env_meta=meta) and meta["farm_env_id"] == "template/planar2/reach"
    env = envs.make(meta["env_name"], **meta["env_kwargs"])
    assert env.unwrapped.image_size == 16
    env.close()


def test_a_robosuite_shard_names_the_env_robomimic_rebuilds(robomimic_path, tmp_path, write_template_dataset):
    """env_args of a robosuite shard: robomimic's robosuite type, and robosuite.make(env_name, **env_kwargs)
    with the flags robomimic's EnvRobosuite sets builds the model the farm's env ran: its recorded
    simulator states give the same poses of every body in both."""
    pytest.importorskip("robosuite")
    import robomimic.utils.env_utils as env_utils
    import robosuite

    import envs

    directory = write_template_dataset(tmp_path / "robosuite__panda__Lift", 1, 16, 1, "robosuite/panda/Lift",
                                       render_images=False)
    meta = _env_meta(directory)
    assert env_utils.is_robosuite_env(env_meta=meta) and meta["env_name"] == "Lift"
    kwargs = copy.deepcopy(meta["env_kwargs"])
    kwargs.update(has_renderer=False, has_offscreen_renderer=False, ignore_done=True, use_object_obs=True,
                  use_camera_obs=False, camera_depths=False)  # what EnvRobosuite.__init__ sets
    rebuilt = robosuite.make(meta["env_name"], **kwargs)
    farm = envs.make(meta["farm_env_id"], **meta["farm_env_config"]).unwrapped
    episode = FarmDataset(directory).episode(0, images=False)
    farm.reset(seed=episode.seed)
    for t in (0, episode.num_samples // 2, episode.num_samples - 1):
        farm.set_sim_state(episode.sim_states[t])
        rebuilt.sim.set_state_from_flattened(episode.sim_states[t])  # what EnvRobosuite.reset_to does
        rebuilt.sim.forward()
        assert np.allclose(rebuilt.sim.data.xpos, farm.rs.sim.data.xpos, atol=1e-9), t
    rebuilt.close()
    farm.close()


@pytest.mark.slow
@pytest.mark.timeout(2400)  # the first run builds .venv-robomimic
@pytest.mark.parametrize("algo, next_obs", [("bc", False), ("iql", True)])
def test_robomimic_trains_on_a_farm_shard_with_its_defaults(tmp_path, write_template_dataset, algo, next_obs):
    """robomimic's own scripts/train.py with its default config of `algo` (iql, as robomimic's base
    config, loads next_obs; bc's own config does not), train/valid filter keys, a few steps on a
    12-demo shard with 32 px images; FileUtils reads the shard's env_args."""
    directory = write_template_dataset(tmp_path / "template__planar2__reach", 12, 32, 12)
    shard = next(directory.glob("shard-*.hdf5"))
    script = Path(__file__).resolve().parents[1] / "scripts" / "check-robomimic.sh"
    run = subprocess.run(["bash", str(script), algo, str(shard), str(tmp_path / algo)], capture_output=True,
                         text=True, timeout=2300)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    report = json.loads(run.stdout.strip().splitlines()[-1])
    assert report["finished"] and report["epochs"] == [1, 2] and report["validated"], report
    assert report["load_next_obs"] is next_obs and report["checkpoints"], report
    assert report["env_meta"]["farm_env_id"] == "template/planar2/reach"

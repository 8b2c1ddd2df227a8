"""End to end: real simulators write small farm datasets, HPT pre-trains on two embodiments, transfers
to a third with a frozen trunk, and the loaded policy acts in that embodiment's environment."""
import numpy as np
import pytest
import torch

import envs
from farm.cli import main as farm
from generators.dataset import DatasetWriter
from generators.experts.base import expert_for, rollout
from hpt import Policy

torch.set_num_threads(1)
PRETRAIN = ("pybullet/kuka/pick-cube", "pybullet/panda/pick-cube")
TARGET = "metaworld/sawyer/reach-v3"
TINY = ["--num-blocks", "1", "--batch-size", "8", "--no-progress", "--threads", "1", "--action-horizon", "4"]


def record(env_id, out, episodes=2, camera=None, max_steps=30):
    """A dataset of `episodes` expert rollouts (kept even when short of success: the budget is tiny)."""
    spec = envs.spec(env_id)
    config = {"render_images": camera is not None, "image_size": 32, "max_episode_steps": max_steps,
              "cameras": [camera] if camera else None}
    env = envs.make(env_id, **config)
    expert = expert_for(env_id)
    writer = DatasetWriter(out / spec.dirname, env_id=env_id, env_config=config, embodiment=spec.embodiment.to_json(),
                           instruction=spec.task.instruction, cameras=[camera] if camera else [],
                           generator=expert.describe(), base_seed=0, target_episodes=episodes,
                           max_attempts=episodes, keep_failed=True)
    for i in range(episodes):
        writer.add(i, rollout(env, expert, writer.seed_of(i))[0])
    writer.finish()
    env.close()
    return out / spec.dirname


@pytest.mark.skipif(any(not envs.spec(e).available for e in PRETRAIN + (TARGET,)), reason="simulators missing")
def test_pretrain_transfer_and_act_in_the_environment(tmp_path):
    cam = envs.spec(TARGET).embodiment.cameras[0]
    pre = [str(record(e, tmp_path / "data")) for e in PRETRAIN]
    target = str(record(TARGET, tmp_path / "data", camera=cam))
    pre_ckpt, ckpt = tmp_path / "pretrained", tmp_path / "transferred"
    assert farm(["train", *sum([["--data", d] for d in pre], []), "--out", str(pre_ckpt), "--steps", "3",
                 "--encoder", "cnn", *TINY]) == 0
    assert farm(["train", "--data", target, "--out", str(ckpt), "--steps", "3", "--encoder", "cnn",
                 "--init", str(pre_ckpt), "--freeze-trunk", *TINY]) == 0

    policy = Policy.load(ckpt)
    domain = envs.spec(TARGET).embodiment.domain
    assert policy.embodiments[domain]["cameras"] == [cam]
    env_list = [envs.make(TARGET, image_size=32, cameras=[cam], max_episode_steps=6) for _ in range(2)]
    obs = [e.reset(seed=s)[0] for s, e in enumerate(env_list)]
    policy.reset()
    low, high = env_list[0].action_space.low, env_list[0].action_space.high
    for _ in range(6):
        batch = {"state": np.stack([o["state"] for o in obs]),
                 "images": {cam: np.stack([o["images"][cam] for o in obs])}}
        actions = policy.act(batch, domain)
        assert actions.shape == (2, len(low)) and actions.dtype == np.float32
        assert np.all(actions >= low) and np.all(actions <= high)
        obs = [e.step(a)[0] for e, a in zip(env_list, actions)]
    for e in env_list:
        e.close()

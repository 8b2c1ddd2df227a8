"""Small farm datasets in the real on-disk format, with learnable structure (no simulator needed)."""
from __future__ import annotations

import numpy as np

from envs.spec import domain_name
from generators.dataset import DatasetWriter, Episode


def write_dataset(directory, sim="toy", robot="arm", task="reach", state_dim=6, action_dim=3, episodes=6,
                  steps=20, cameras=("front",), image_size=32, seed=0):
    """Actions are a fixed linear function of the state; the image brightness encodes state[0]."""
    rng = np.random.default_rng(seed)
    w = np.random.default_rng(hash((sim, robot)) % 2**32).normal(size=(state_dim, action_dim)) / np.sqrt(state_dim)
    embodiment = {
        "name": f"{sim}/{robot}", "domain": domain_name(sim, robot), "sim": sim, "robot": robot, "robot_model": robot,
        "state_names": [f"s{i}" for i in range(state_dim)], "action_names": [f"a{i}" for i in range(action_dim)],
        "action_space_kind": "joint_delta", "action_low": [-3.0] * action_dim, "action_high": [3.0] * action_dim,
        "cameras": list(cameras), "control_hz": 10.0,
    }
    writer = DatasetWriter(
        directory, env_id=f"{sim}/{robot}/{task}", env_config={"image_size": image_size}, embodiment=embodiment,
        instruction=f"{task} the target", cameras=list(cameras), generator={"name": "test", "version": 1},
        base_seed=seed, target_episodes=episodes, max_attempts=episodes, episodes_per_shard=max(1, episodes // 2),
    )
    for k in range(episodes):
        start = rng.uniform(-1, 1, state_dim)
        states = np.stack([start * (0.9 ** t) for t in range(steps)]).astype(np.float32)
        actions = np.tanh(states @ w).astype(np.float32)
        level = ((states[:, 0] + 1) * 127).clip(0, 255).astype(np.uint8)
        images = {c: np.broadcast_to(level[:, None, None, None], (steps, image_size, image_size, 3)).copy() for c in cameras}
        writer.add(k, Episode(seed=seed + k, success=True, states=states, actions=actions,
                              rewards=np.zeros(steps, np.float32), dones=np.eye(steps, dtype=np.uint8)[-1],
                              sim_states=np.zeros((steps, 2)), images=images))
    writer.finish()
    return directory

"""Shared fixtures: a real local Ray (2 CPUs), the project's headless rendering settings."""
from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import pytest  # noqa: E402


@pytest.fixture(scope="session")
def ray_local():
    """One local Ray for the whole test session (num_cpus=2, as on the CI machine)."""
    import ray

    import cluster

    cluster.connect(num_cpus=2)
    yield ray
    cluster.shutdown()


@pytest.fixture
def clean_registry():
    """Envs a test registers are removed after it."""
    from envs.registry import _REGISTRY

    before = dict(_REGISTRY)
    yield
    _REGISTRY.clear()
    _REGISTRY.update(before)


@pytest.fixture(scope="session")
def write_template_dataset():
    """`write(out, episodes, image_size, episodes_per_shard, env_id=template/planar2/reach,
    render_images=True)`: expert episodes written by the real DatasetWriter, no Ray (the template env
    has one camera, "top"); returns the dataset directory."""
    import envs
    import envs._template.template  # noqa: F401
    from generators.dataset import DatasetWriter
    from generators.env_args import robomimic_env_args
    from generators.experts import expert_for, rollout

    def write(out, episodes: int, image_size: int, episodes_per_shard: int,
              env_id: str = "template/planar2/reach", render_images: bool = True):
        spec = envs.spec(env_id)
        config = envs.resolve_config(spec, {"image_size": image_size, "render_images": render_images})
        cameras = list(config["cameras"] or spec.embodiment.cameras) if render_images else []
        writer = DatasetWriter(out, env_id=env_id, env_config=config, embodiment=spec.embodiment.to_json(),
                               instruction=spec.task.instruction, cameras=cameras, generator={"name": "t"},
                               base_seed=0, target_episodes=episodes, max_attempts=10 * episodes,
                               episodes_per_shard=episodes_per_shard,
                               env_args=robomimic_env_args(env_id, config, cameras))
        env, expert = envs.make(env_id, **config), expert_for(env_id)
        try:
            while not writer.done:
                i = writer.next_attempt
                episode, _ = rollout(env, expert, writer.seed_of(i))
                writer.add(i, episode)
            writer.finish()
        finally:
            env.close()
        return out

    return write


@pytest.fixture(scope="session")
def reach_with_images(tmp_path_factory, write_template_dataset):
    """Two Meta-World reach expert episodes with 24 px images of the env's default cameras, one shard."""
    return write_template_dataset(tmp_path_factory.mktemp("img") / "metaworld__sawyer__reach-v3", 2, 24, 2,
                                  "metaworld/sawyer/reach-v3")


@pytest.fixture(scope="session")
def reach_state_only(tmp_path_factory, write_template_dataset):
    """The same two episodes, state-only, one per shard."""
    return write_template_dataset(tmp_path_factory.mktemp("state") / "metaworld__sawyer__reach-v3", 2, 24, 1,
                                  "metaworld/sawyer/reach-v3", render_images=False)


@pytest.fixture(scope="session")
def untrained_template_checkpoint(tmp_path_factory):
    """An untrained state-only HPT policy for the template arm (6 states, 2 torques), saved as `farm train` does."""
    import torch

    from hpt.config import EmbodimentConfig, ModelConfig
    from hpt.policy import Policy

    torch.manual_seed(0)
    config = ModelConfig(size="small", num_blocks=1, encoder="none", action_horizon=4,
                         embodiments={"template_planar2": EmbodimentConfig(6, 2)})
    path = tmp_path_factory.mktemp("ckpt") / "untrained-hpt"
    Policy(config).save(path)
    return path

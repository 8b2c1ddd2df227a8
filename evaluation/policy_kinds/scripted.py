"""`expert` and `random`: policies that act inside the simulator worker, beside their env.

An expert reads privileged simulator state, so it must live where its env is; the random policy is as
cheap, so it does too. Neither renders anything.
"""
from __future__ import annotations

import numpy as np

from evaluation.policies import PolicyKind, PolicyMismatch, PolicyRef, register_policy


class InWorkerKind(PolicyKind):
    """A kind named by its name alone, acting beside the env in the simulator worker."""

    runs_in_worker = True
    exact = True

    def parse(self, text: str, execution: str | None) -> PolicyRef | None:
        return PolicyRef(name=self.name, kind=self.name) if text == self.name else None


@register_policy
class ExpertKind(InWorkerKind):
    """The env's scripted expert (generators.experts)."""

    name = "expert"
    form = "'expert'"

    def check_fits(self, ref: PolicyRef, env_spec) -> None:
        from generators.experts import has_expert

        if not has_expert(env_spec.id):
            raise PolicyMismatch(f"policy 'expert': no scripted expert covers env {env_spec.id!r}; "
                                 "drop the env or evaluate another policy on it")

    def episode_policy(self, env, env_id: str) -> "ScriptedExpert":
        return ScriptedExpert(env, env_id)


@register_policy
class RandomKind(InWorkerKind):
    """Uniform actions in the env's bounds."""

    name = "random"
    form = "'random'"

    def episode_policy(self, env, env_id: str) -> "UniformRandom":
        return UniformRandom(env)


class UniformRandom:
    """Uniform actions in the env's bounds, from an RNG seeded by the episode seed (reproducible)."""

    def __init__(self, env):
        self.env = env

    def begin(self, seed: int) -> None:
        self.rng = np.random.default_rng([seed, 0x5EED])

    def act(self, obs) -> np.ndarray:
        space = self.env.action_space
        return self.rng.uniform(space.low, space.high).astype(np.float32)

    def end(self) -> None:
        pass


class ScriptedExpert:
    """The env's scripted expert (generators.experts), reading privileged state through the env."""

    def __init__(self, env, env_id: str):
        from generators.experts import expert_for

        self.env = env
        self.expert = expert_for(env_id)

    def begin(self, seed: int) -> None:
        self.expert.reset(self.env, seed)

    def act(self, obs) -> np.ndarray:
        return self.expert.act(obs, self.env)

    def end(self) -> None:
        pass

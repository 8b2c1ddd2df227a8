"""Which policy acts: `expert`, `random` or an HPT checkpoint directory, and how each is checked.

Expert and random policies run inside the simulator worker (an expert reads privileged simulator
state, so it must live beside its env). A checkpoint runs in one `PolicyServer` actor that batches
the steps of every env currently running it (evaluation/policy_server.py).
"""
from __future__ import annotations

import difflib
import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

EXPERT, RANDOM, CHECKPOINT = "expert", "random", "checkpoint"
# Not part of what a checkpoint acts with: optimizer state (often the largest file) and the lock a
# running or killed `farm train` leaves in its --out.
CHECKPOINT_SKIP = {"train_state.pt", ".lock"}


class PolicyMismatch(ValueError):
    """A policy cannot act in an env: no stem/head for its embodiment, or dimensions differ."""


@dataclass(frozen=True)
class PolicyRef:
    """A policy named on the command line. `name` is its id in records and reports."""

    name: str
    kind: str
    path: str | None = None
    embodiments: dict[str, dict[str, Any]] = field(default_factory=dict, compare=False, hash=False)
    sha256: str | None = None
    execution: str | None = None  # a checkpoint's chunk execution (hpt.config.Execution label)
    # The checkpoint resizes frames of any size itself (official models: cv2 to 224 px, as the
    # official code does after rendering at 128), so the env renders at --image-size.
    resizes_images: bool = False

    @property
    def runs_in_worker(self) -> bool:
        return self.kind in (EXPERT, RANDOM)

    def identity(self) -> dict[str, Any]:
        """What must stay the same for records under this name to be comparable across runs."""
        if self.kind == CHECKPOINT:
            return {"kind": self.kind, "sha256": self.sha256, "execution": self.execution}
        return {"kind": self.kind}

    def image_config(self, domain: str) -> tuple[list[str], int | None]:
        """Cameras and the image size the env renders for the checkpoint on `domain` ([] and None: state
        only; None too when the checkpoint resizes frames itself)."""
        emb = self.embodiments.get(domain, {})
        return list(emb.get("cameras") or []), None if self.resizes_images else emb.get("image_size")


def parse_policy(text: str, execution: str | None = None) -> PolicyRef:
    """`expert`, `random`, or a checkpoint directory (with config.json) from `farm train`; a checkpoint
    executes its chunks as its config.json says, or as `execution` (`replan:K`, `chunk`, `ensemble`)."""
    if text in (EXPERT, RANDOM):
        return PolicyRef(name=text, kind=text)
    path = Path(text).expanduser()
    if not path.is_dir() or not (path / "config.json").exists():
        close = difflib.get_close_matches(text, [EXPERT, RANDOM], n=1, cutoff=0.6)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise FileNotFoundError(
            f"policy {text!r} is neither 'expert', 'random' nor a checkpoint directory with config.json "
            f"(e.g. the --out of `farm train`){hint}"
        )
    return load_checkpoint_ref(path, execution)


def load_checkpoint_ref(path: Path, execution: str | None = None) -> PolicyRef:
    """Read a checkpoint's embodiments (and check `execution` fits its chunks) through hpt's loader,
    before any simulator starts."""
    try:
        # hpt.Policy by its module: `import hpt` alone can resolve to a bare namespace package in an
        # editable install made before hpt/__init__.py existed.
        from hpt.policy import Policy
    except ImportError as exc:
        raise ImportError(f"evaluating checkpoint {str(path)!r} needs the hpt package: {exc}") from None
    try:
        policy = Policy.load(str(path), device="cpu", execution=execution)
    except ValueError as exc:
        if execution is None or "execution" not in str(exc):
            raise
        raise ValueError(f"--execution {execution}: checkpoint {str(path)!r}: {exc}") from None
    embodiments = {d: dict(v) for d, v in policy.embodiments.items()}
    name = path.resolve().name
    if name in (EXPERT, RANDOM):
        raise ValueError(f"checkpoint directory {str(path)!r} is named like a built-in policy; rename it")
    return PolicyRef(name=name, kind=CHECKPOINT, path=str(path.resolve()), embodiments=embodiments,
                     sha256=checkpoint_digest(path), execution=policy.execution.label,
                     resizes_images=policy.config.resize_images)


def checkpoint_digest(path: Path) -> str:
    """sha256 over the files a checkpoint acts with (names and contents)."""
    digest = hashlib.sha256()
    for file in checkpoint_files(path):
        digest.update(file.name.encode())
        digest.update(file.read_bytes())
    return digest.hexdigest()


def checkpoint_files(path: Path) -> list[Path]:
    return sorted(p for p in Path(path).iterdir() if p.is_file() and p.name not in CHECKPOINT_SKIP)


def check_policy_fits(policy: PolicyRef, env_spec) -> None:
    """Raise PolicyMismatch (naming both sides) unless `policy` can act in `env_spec`'s embodiment."""
    if policy.kind == EXPERT:
        from generators.experts import has_expert

        if not has_expert(env_spec.id):
            raise PolicyMismatch(f"policy 'expert': no scripted expert covers env {env_spec.id!r}; "
                                 "drop the env or evaluate another policy on it")
        return
    if policy.kind != CHECKPOINT:
        return
    emb = env_spec.embodiment
    have = policy.embodiments.get(emb.domain)
    if have is None:
        raise PolicyMismatch(
            f"checkpoint {policy.name!r} has no stem/head for embodiment {emb.domain!r} (env {env_spec.id}); "
            f"it was trained on {sorted(policy.embodiments)}. Train or fine-tune it on {emb.domain} data"
        )
    for what, ours in (("state_dim", emb.state_dim), ("action_dim", emb.action_dim)):
        if int(have.get(what, -1)) != ours:
            raise PolicyMismatch(
                f"checkpoint {policy.name!r} expects {what}={have.get(what)} for {emb.domain}, "
                f"env {env_spec.id} has {what}={ours}; the checkpoint was trained on a different "
                f"{'proprioception' if what == 'state_dim' else 'action space'} definition"
            )
    cameras, _ = policy.image_config(emb.domain)
    missing = [c for c in cameras if c not in emb.cameras]
    if missing:
        raise PolicyMismatch(
            f"checkpoint {policy.name!r} uses camera(s) {missing} for {emb.domain}, "
            f"env {env_spec.id} has cameras {list(emb.cameras)}"
        )


# ---- policies as they act inside a simulator worker --------------------------------------------
class RandomActor:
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


class ExpertActor:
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


class PolicyServerLost(Exception):
    """The policy server actor of a checkpoint died or cannot be reached: a farm failure, not the policy's."""


class ServedActor:
    """A checkpoint served by a PolicyServer actor: each step is one row of a batched forward pass."""

    def __init__(self, server, slot: int, domain: str, cameras: list[str] | tuple[str, ...] = ()):
        self.server, self.slot, self.domain = server, slot, domain
        self.cameras = tuple(cameras)  # the views the checkpoint reads; a video episode renders more

    def begin(self, seed: int) -> None:
        self._call(self.server.begin.remote(self.slot, self.domain))

    def act(self, obs) -> np.ndarray:
        seen = {"state": obs["state"], "images": {c: obs["images"][c] for c in self.cameras}}
        return self._call(self.server.act.remote(self.slot, self.domain, seen))

    def end(self) -> None:
        self._call(self.server.end.remote(self.slot, self.domain))

    @staticmethod
    def _call(ref):
        import ray

        try:
            return ray.get(ref)
        except ray.exceptions.RayActorError as exc:  # the actor's process is gone (killed, OOM, node lost)
            raise PolicyServerLost(f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"[:300]) from None

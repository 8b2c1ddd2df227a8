"""What acts in `farm eval`: one class per policy kind, registered with `@register_policy`.

A kind parses its `--policy` argument into a `PolicyRef`, checks before any rollout that the policy fits
an env (an error names the policy, the env and the fix), says which cameras it reads, and builds what
acts: either an `EpisodePolicy` inside the simulator worker, beside its env (`expert`, `random`), or
an adapter with a batched `reset(episodes)` / `act(obs, episodes)` that a `PolicyServer` actor holds
(checkpoints, Python entry points), batching the steps of every env currently running it
(evaluation/policy_server.py). The built-in kinds live in evaluation/policy_kinds/, one file each;
docs/evaluate.md shows how to add one.
"""
from __future__ import annotations

import difflib
from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol

import numpy as np


class PolicyMismatch(ValueError):
    """A policy cannot act in an env: no stem/head for its embodiment, or dimensions differ."""


class PolicyServerLost(Exception):
    """The policy server of a policy died or cannot be reached: a farm failure, not the policy's."""


@dataclass(frozen=True)
class PolicyRef:
    """A policy named on the command line. `name` is its id in records and reports; `kind` the name of
    its PolicyKind. The other fields are what that kind read (a checkpoint's embodiments, ...)."""

    name: str
    kind: str
    path: str | None = None  # what the kind loads: a checkpoint directory, an entry point
    embodiments: dict[str, dict[str, Any]] = field(default_factory=dict, compare=False, hash=False)
    sha256: str | None = None
    execution: str | None = None  # a checkpoint's chunk execution (hpt.config.Execution label)
    # The checkpoint resizes frames of any size itself (official models: cv2 to 224 px, as the
    # official code does after rendering at 128), so the env renders at --image-size.
    resizes_images: bool = False
    cameras: tuple[str, ...] = ()  # what an entry point reads (a checkpoint's are per embodiment)
    image_size: int | None = None  # the size it reads them at (None: --image-size)

    @property
    def policy_kind(self) -> "PolicyKind":
        return policy_kind(self.kind)

    @property
    def runs_in_worker(self) -> bool:
        return self.policy_kind.runs_in_worker

    def identity(self) -> dict[str, Any]:
        """What must stay the same for records under this name to be comparable across runs."""
        return self.policy_kind.identity(self)

    def image_config(self, domain: str) -> tuple[list[str], int | None]:
        """Cameras and the image size the env renders for this policy on `domain` ([]: state only;
        None: --image-size)."""
        return self.policy_kind.image_config(self, domain)


class EpisodePolicy(Protocol):
    """A policy as it acts inside a simulator worker, one episode at a time."""

    def begin(self, seed: int) -> None: ...

    def act(self, obs: dict[str, Any]) -> np.ndarray: ...

    def end(self) -> None: ...


class PolicyKind:
    """One kind of `--policy`. Subclass, set `name` and `form`, decorate with `@register_policy`.

    `parse` claims the arguments of this kind. A kind that `runs_in_worker` builds an EpisodePolicy
    beside the env (`episode_policy`); any other kind is served: `server_payload` is put in Ray's
    object store once per run and `load_adapter` turns it into the adapter a PolicyServer holds.
    """

    name: ClassVar[str]
    form: ClassVar[str]  # how its --policy argument looks, for help and errors
    runs_in_worker: ClassVar[bool] = False
    exact: ClassVar[bool] = False  # the argument is the kind's name itself ('expert', 'random')
    has_training_seeds: ClassVar[bool] = False  # its path records the seeds it was trained on

    def parse(self, text: str, execution: str | None) -> PolicyRef | None:
        """The PolicyRef for `text`, None when `text` is not of this kind; raises on a malformed one."""
        raise NotImplementedError

    def check_fits(self, ref: PolicyRef, env_spec) -> None:
        """Raise PolicyMismatch (naming the policy, the env and the fix) unless `ref` can act in it."""

    def image_config(self, ref: PolicyRef, domain: str) -> tuple[list[str], int | None]:
        return [], None

    def identity(self, ref: PolicyRef) -> dict[str, Any]:
        return {"kind": ref.kind}

    def episode_policy(self, env, env_id: str) -> EpisodePolicy:
        raise NotImplementedError(f"policy kind {self.name!r} runs in a policy server, not in the worker")

    def server_payload(self, ref: PolicyRef) -> Any:
        raise NotImplementedError(f"policy kind {self.name!r} runs in the simulator worker")

    def load_adapter(self, payload: Any, device: str | None, execution: str | None):
        """In the policy server: the object with `reset(episodes)` and `act(obs, episodes)`."""
        raise NotImplementedError(f"policy kind {self.name!r} runs in the simulator worker")


_KINDS: dict[str, PolicyKind] = {}


def register_policy(cls: type[PolicyKind]) -> type[PolicyKind]:
    """Class decorator: make `cls` a kind `farm eval --policy` accepts (checked here: name, form, base)."""
    if not (isinstance(cls, type) and issubclass(cls, PolicyKind)):
        raise TypeError(f"@register_policy takes a PolicyKind subclass, got {cls!r}")
    for attr in ("name", "form"):
        if not isinstance(getattr(cls, attr, None), str) or not getattr(cls, attr):
            raise TypeError(f"policy kind {cls.__name__} needs a non-empty string `{attr}`")
    if cls.name in _KINDS and type(_KINDS[cls.name]) is not cls:
        raise ValueError(f"policy kind {cls.name!r} is registered twice ({type(_KINDS[cls.name]).__name__} and "
                         f"{cls.__name__}); give one another name")
    _KINDS[cls.name] = cls()
    return cls


def policy_kinds() -> list[PolicyKind]:
    """Every registered kind, in the order `parse_policy` tries them (the built-ins first)."""
    import evaluation.policy_kinds  # noqa: F401  (registers the built-in kinds)

    return list(_KINDS.values())


def policy_kind(name: str) -> PolicyKind:
    """The registered kind called `name`."""
    kind = _KINDS.get(name)
    if kind is None:
        kind = {k.name: k for k in policy_kinds()}.get(name)
        if kind is None:
            raise KeyError(f"unknown policy kind {name!r}; known: {sorted(_KINDS)}")
    return kind


def parse_policy(text: str, execution: str | None = None) -> PolicyRef:
    """The PolicyRef of a `--policy` argument: the first registered kind that claims it. A checkpoint
    executes its chunks as its config.json says, or as `execution` (`replan:K`, `chunk`, `ensemble`)."""
    kinds = policy_kinds()
    for kind in kinds:
        ref = kind.parse(text, execution)
        if ref is not None:
            return ref
    names = [k.name for k in kinds if k.exact]
    close = difflib.get_close_matches(text, names, n=1, cutoff=0.6)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    raise FileNotFoundError(
        f"policy {text!r} is neither {', '.join(repr(n) for n in names)} nor "
        f"{' nor '.join(k.form for k in kinds if not k.exact)}{hint}")


def check_policy_fits(policy: PolicyRef, env_spec) -> None:
    """Raise PolicyMismatch (naming both sides) unless `policy` can act in `env_spec`'s embodiment."""
    policy.policy_kind.check_fits(policy, env_spec)


class ServedPolicyClient:
    """The worker's side of a served policy: each step is one row of the server's batched `act`."""

    def __init__(self, server, slot: int, env, env_id: str, cameras: list[str] | tuple[str, ...] = ()):
        self.server, self.slot, self.env_id = server, slot, env_id
        self.domain = env.unwrapped.embodiment.domain
        self.space = env.action_space
        self.cameras = tuple(cameras)  # the views the policy reads; a video episode renders more

    def begin(self, seed: int) -> None:
        episode = {"env": self.env_id, "seed": int(seed), "action_low": self.space.low.tolist(),
                   "action_high": self.space.high.tolist()}
        self._call(self.server.begin.remote(self.slot, self.domain, episode))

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
            raise PolicyServerLost(_first_line(exc)) from None
        except ray.exceptions.RayTaskError as exc:
            if isinstance(exc.cause, PolicyServerLost):  # the server's own link to the policy broke
                raise PolicyServerLost(str(exc.cause)) from None
            raise


def _first_line(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"[:300]

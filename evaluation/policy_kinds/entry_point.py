"""`pkg.module:factory`: any Python policy, served by a PolicyServer actor like a checkpoint.

`factory()` returns an object with a batched interface (docs/evaluate.md, evaluation/examples/):

    reset(episodes)      episodes starting: a list of dicts (slot, env, domain, seed, action_low, action_high)
    act(obs, episodes)   obs = {"state": (B, S) float32, "images": {camera: (B, H, W, 3) uint8}}, one row
                         per episode of `episodes` (all of one embodiment); returns (B, action_dim) actions

and, optionally, `cameras` (the views it reads; none: state only), `image_size` (their size; default
--image-size) and `check(env_spec)`, which raises ValueError saying why it cannot act in that env. The
factory is called once in the driver, to check the interface and every env before any rollout (keep
it cheap: load weights in the factory only when that is cheap, or on the first `reset`), and once in
its policy server.
"""
from __future__ import annotations

import importlib
import re
from typing import Any

from evaluation.policies import PolicyKind, PolicyMismatch, PolicyRef, register_policy

ENTRY_POINT = re.compile(r"^[A-Za-z_]\w*(\.[A-Za-z_]\w*)*:[A-Za-z_]\w*$")
METHODS = ("reset", "act")


@register_policy
class EntryPointKind(PolicyKind):
    """A factory named `pkg.module:factory`, importable here and where its policy server runs."""

    name = "entry_point"
    form = "a Python entry point 'pkg.module:factory' (docs/evaluate.md#your-own-policy)"

    def __init__(self):
        self._built: dict[str, Any] = {}

    def parse(self, text: str, execution: str | None) -> PolicyRef | None:
        if not ENTRY_POINT.match(text):
            return None
        policy = build(text)
        cameras = getattr(policy, "cameras", None) or ()
        if isinstance(cameras, str) or not all(isinstance(c, str) for c in cameras):
            raise ValueError(f"policy {text!r}: `cameras` must be a list of camera names, got {cameras!r}")
        size = getattr(policy, "image_size", None)
        if size is not None and (not isinstance(size, int) or size < 1):
            raise ValueError(f"policy {text!r}: `image_size` must be a positive integer, got {size!r}")
        self._built[text] = policy  # for check_fits, so the driver calls the factory once
        return PolicyRef(name=text, kind=self.name, path=text, cameras=tuple(cameras), image_size=size)

    def check_fits(self, ref: PolicyRef, env_spec) -> None:
        emb = env_spec.embodiment
        missing = [c for c in ref.cameras if c not in emb.cameras]
        if missing:
            raise PolicyMismatch(f"policy {ref.name!r} reads camera(s) {missing}, env {env_spec.id} has cameras "
                                 f"{list(emb.cameras)}; drop the env or change the policy's `cameras`")
        policy = self._built.get(ref.path) or build(ref.path)
        check = getattr(policy, "check", None)
        if check is None:
            return
        try:
            check(env_spec)
        except ValueError as exc:
            raise PolicyMismatch(f"policy {ref.name!r} cannot act in env {env_spec.id}: {exc}; drop the env "
                                 "or evaluate another policy on it") from None

    def image_config(self, ref: PolicyRef, domain: str) -> tuple[list[str], int | None]:
        return list(ref.cameras), ref.image_size

    def identity(self, ref: PolicyRef) -> dict[str, Any]:
        return {"kind": ref.kind, "entry_point": ref.path}

    def server_payload(self, ref: PolicyRef) -> str:
        return ref.path

    def load_adapter(self, payload: str, device: str | None, execution: str | None):
        return build(payload)


def build(target: str):
    """Import `pkg.module`, call its `factory()` and check the result has the batched interface."""
    module_name, _, attr = target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ValueError(f"policy {target!r}: cannot import {module_name!r} ({exc}); install the package in "
                         "this environment or put its directory on PYTHONPATH") from None
    factory = getattr(module, attr, None)
    if not callable(factory):
        raise ValueError(f"policy {target!r}: module {module_name!r} has no callable {attr!r}; name the function "
                         "that returns the policy object")
    policy = factory()
    missing = [m for m in METHODS if not callable(getattr(policy, m, None))]
    if missing:
        raise ValueError(f"policy {target!r}: {attr}() returned a {type(policy).__name__} without "
                         f"{' and '.join(missing)}(); it needs reset(episodes) and act(obs, episodes) "
                         "(docs/evaluate.md#your-own-policy)")
    return policy

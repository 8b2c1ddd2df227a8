"""PolicyServer: one Ray actor per served policy (a checkpoint, an entry point) that batches the steps of
every env running it.

Simulator workers call `act(slot, domain, obs)` once per step. The server holds each request until
every episode currently running this policy on that embodiment has asked (or `max_wait_s` passed,
so a slow or dead env never stalls the rest), then calls the policy kind's adapter once for the whole
batch (`adapter.act(obs, episodes)`). An env whose episode ends leaves the batch at once and the next
one joins when it begins (`adapter.reset(episodes)`).
"""
from __future__ import annotations

import asyncio
import os
import socket
from collections import defaultdict
from typing import Any

import numpy as np

class PolicyServer:
    """Async actor body; create with `policy_server_actor(...)`."""

    def __init__(self, payload: Any, kind: str = "checkpoint", device: str | None = None, max_wait_s: float = 0.02,
                 execution: str | None = None):
        from evaluation.policies import policy_kind

        self.adapter = policy_kind(kind).load_adapter(payload, device=device, execution=execution)
        self.max_wait_s = max_wait_s
        self._episodes: dict[int, dict[str, Any]] = {}  # slot -> the episode it runs (what reset was told)
        self._active: dict[str, set[int]] = defaultdict(set)
        self._pending: dict[str, list[tuple[int, dict, asyncio.Future]]] = defaultdict(list)
        self._timers: dict[str, asyncio.TimerHandle] = {}
        self._batches = 0
        self._rows = 0

    async def ready(self) -> str:
        """Where this server runs (host:pid), once its checkpoint is loaded."""
        return f"{socket.gethostname()}:{os.getpid()}"

    async def begin(self, slot: int, domain: str, episode: dict[str, Any] | None = None) -> None:
        """An episode starts in env `slot`: reset the policy for it and count it in the batch."""
        self._episodes[slot] = {**(episode or {}), "slot": slot, "domain": domain}
        self.adapter.reset([self._episodes[slot]])
        self._active[domain].add(slot)

    async def end(self, slot: int, domain: str) -> None:
        self._active[domain].discard(slot)
        self._maybe_flush(domain)

    async def act(self, slot: int, domain: str, obs: dict[str, Any]) -> np.ndarray:
        """The action for env `slot`, computed in a batch with the other envs' pending steps."""
        future = asyncio.get_running_loop().create_future()
        self._active[domain].add(slot)  # a retried episode whose begin raced a restart still counts
        self._pending[domain].append((slot, obs, future))
        self._maybe_flush(domain)
        if not future.done() and domain not in self._timers:
            self._timers[domain] = asyncio.get_running_loop().call_later(self.max_wait_s, self._flush, domain)
        return await future

    async def stats(self) -> dict[str, float]:
        return {"batches": self._batches, "rows": self._rows,
                "mean_batch": self._rows / self._batches if self._batches else 0.0}

    def _maybe_flush(self, domain: str) -> None:
        pending = self._pending[domain]
        if pending and len({s for s, _, _ in pending}) >= len(self._active[domain]):
            self._flush(domain)

    def _flush(self, domain: str) -> None:
        timer = self._timers.pop(domain, None)
        if timer is not None:
            timer.cancel()
        batch, self._pending[domain] = self._pending[domain], []
        if not batch:
            return
        episodes = [self._episodes.get(s) or {"slot": s, "domain": domain} for s, _, _ in batch]
        try:
            actions = np.asarray(self.adapter.act(stack_observations([o for _, o, _ in batch]), episodes))
            if actions.ndim != 2 or actions.shape[0] != len(batch):
                raise ValueError(f"policy returned actions of shape {actions.shape} for a batch of {len(batch)}")
        except Exception as exc:  # every env in the batch gets the policy's error as its own
            for _, _, future in batch:
                future.set_exception(exc)
            return
        self._batches += 1
        self._rows += len(batch)
        for row, (_, _, future) in enumerate(batch):
            future.set_result(actions[row])


def stack_observations(observations: list[dict[str, Any]]) -> dict[str, Any]:
    """Per-env observations -> hpt's batch: state (B, S) float32, images {cam: (B, H, W, 3) uint8}."""
    state = np.stack([np.asarray(o["state"], np.float32) for o in observations])
    cams = observations[0].get("images", {})  # ServedPolicyClient sends exactly the policy's cameras
    images = {c: np.stack([o["images"][c] for o in observations]) for c in cams}
    return {"state": state, "images": images}


def policy_server_actor(payload_ref, kind: str, *, num_gpus: float = 0.0, device: str | None = None,
                        max_wait_s: float = 0.02, execution: str | None = None):
    """Start a PolicyServer for a policy of `kind`; `num_gpus` may be fractional so several share one GPU.

    Ray does not restart it: the scheduler replaces a dead server itself (evaluation/servers.py), so
    it knows which episodes ran on which server and none is re-run twice for one death.
    """
    import ray

    cls = ray.remote(PolicyServer)
    return cls.options(num_cpus=0, num_gpus=num_gpus, max_concurrency=1000).remote(
        payload_ref, kind, device=device, max_wait_s=max_wait_s, execution=execution
    )

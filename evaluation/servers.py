"""The policy servers of one run: one actor per served policy (a checkpoint, an entry point), replaced
with the same policy if it dies.

A server that dies (killed, out of memory, its node lost), or that the scheduler kills because a
worker waited on it longer than the step timeout, takes the steps of every episode it was serving
with it. Those episodes come back from their workers as `server_error` outcomes and are
re-run with the same seeds (at most `--retries` times, as for a simulator crash). The first of them
to report a server's death starts its replacement; episodes of that checkpoint wait in the queue
until the replacement answers, so none is spent on a server that is not there.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any


START_TIMEOUT_S = 600.0  # loading a checkpoint (and its first GPU context) is slow but bounded


class PolicyServerStartError(RuntimeError):
    """A checkpoint's policy server could not be (re)started."""


@dataclass
class _Server:
    actor: Any
    generation: int  # how many times this checkpoint's server was replaced during the run


class PolicyServers:
    """Start, hand out and replace the policy servers of the served policies a plan evaluates."""

    def __init__(self, plan, batch_wait_s: float):
        self.plan, self.batch_wait_s = plan, batch_wait_s
        self._payloads: dict[str, Any] = {}  # what each server loads (checkpoint bytes), put in the object store once
        self._servers: dict[str, _Server] = {}
        self._names: dict[tuple[str, int], str] = {}  # (policy, generation) -> host:pid of that server
        self._killed: dict[tuple[str, int], str] = {}  # servers the scheduler killed itself, and why
        self.restarting: dict[Any, str] = {}  # ready() ref of a replacement -> its policy

    def start(self) -> None:
        """One server per served policy the plan runs; returns when every one has loaded its policy."""
        import ray

        wanted = {t.policy for t in self.plan.tasks} & {p.name for p in self.plan.policies if not p.runs_in_worker}
        for name in sorted(wanted):
            policy = self.plan.policy(name)
            self._payloads[name] = ray.put(policy.policy_kind.server_payload(policy))
        for name in self._payloads:  # after all are known: each gets its share of the GPUs
            self._servers[name] = _Server(self._new_actor(name), generation=0)
        refs = {name: s.actor.ready.remote() for name, s in self._servers.items()}
        for name, ref in refs.items():
            self._names[(name, 0)] = self._wait_ready(name, ref)

    def _new_actor(self, name: str):
        import ray

        from evaluation.policy_server import policy_server_actor

        share = gpu_share(ray.cluster_resources().get("GPU", 0.0), len(self._payloads))
        policy = self.plan.policy(name)
        return policy_server_actor(self._payloads[name], policy.kind, num_gpus=share, device="cuda" if share else "cpu",
                                   max_wait_s=self.batch_wait_s, execution=policy.execution)

    def _wait_ready(self, name: str, ref) -> str:
        import ray

        try:
            return ray.get(ref, timeout=START_TIMEOUT_S)
        except (ray.exceptions.RayError, TimeoutError) as exc:
            raise PolicyServerStartError(f"the policy server of {name!r} did not start: "
                                         f"{type(exc).__name__}: {str(exc)[:300]}") from None

    # ---- during the run --------------------------------------------------------------------------
    def handle(self, policy: str) -> tuple[Any, int]:
        """The server actor to hand with an episode of `policy` (None when it runs in the worker) and its
        generation."""
        server = self._servers.get(policy)
        return (server.actor, server.generation) if server else (None, -1)

    def down(self) -> set[str]:
        """Policies whose replacement server has not answered yet: their episodes wait."""
        return set(self.restarting.values())

    def lost(self, policy: str, generation: int) -> str:
        """An episode of `policy` lost the server of `generation`; replace it unless that was done already.

        Returns how to name the loss in the episode's record.
        """
        import ray

        server = self._servers[policy]
        how = self._killed.get((policy, generation), "died")
        dead = f"policy server of {policy!r} ({self._names.get((policy, generation), 'still starting')}) {how}"
        if generation == server.generation:
            ray.kill(server.actor, no_restart=True)  # whatever is left of it: it must not come back beside the new one
            self._servers[policy] = _Server(self._new_actor(policy), generation=server.generation + 1)
            self.restarting[self._servers[policy].actor.ready.remote()] = policy
        return dead

    def kill(self, policy: str, generation: int, reason: str) -> None:
        """End a server that stopped answering (its episodes then fail and are re-run as for a death)."""
        import ray

        server = self._servers.get(policy)
        if server is None or server.generation != generation or (policy, generation) in self._killed:
            return  # already replaced, or already being killed
        self._killed[(policy, generation)] = f"was killed: {reason}"
        ray.kill(server.actor, no_restart=True)

    def restarted(self, ref) -> None:
        """A replacement answered its ready(): its checkpoint's episodes may run again."""
        policy = self.restarting.pop(ref)
        self._names[(policy, self._servers[policy].generation)] = self._wait_ready(policy, ref)

    # ---- teardown --------------------------------------------------------------------------------
    def stats(self) -> dict[str, dict[str, float]]:
        """Batching figures of every live server (a replacement counts from its own start)."""
        import ray

        out = {}
        for name, server in self._servers.items():
            try:
                out[name] = {**ray.get(server.actor.stats.remote(), timeout=10), "restarts": server.generation}
            except ray.exceptions.RayError:
                out[name] = {"restarts": server.generation}
        return out

    def actors(self) -> list[Any]:
        return [s.actor for s in self._servers.values()]


def gpu_share(gpus: float, servers: int) -> float:
    """The GPU fraction each of `servers` policy servers asks Ray for on a cluster of `gpus` GPUs
    (0 without a whole GPU: the servers then run on CPU).

    A fractional request must fit within one GPU, so the servers are spread evenly over the GPUs,
    ceil(servers / GPUs) to a GPU: 3 servers on 2 GPUs ask for 0.5 each (two share one GPU, one has
    the other to itself); 2/3 each would leave the third nowhere to go, and it would never start.
    """
    whole = int(gpus)
    if whole < 1 or servers < 1:
        return 0.0
    return 1.0 / math.ceil(servers / whole)

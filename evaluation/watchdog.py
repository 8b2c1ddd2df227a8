"""Heartbeats: the pool's watchdog for evaluation (a cluster.pool.Watchdog).

Every second it asks each busy worker what it is doing (SimulatorWorker.heartbeat, answered by a
thread of its own) and reads the answers a round later, so watching never delays results. A worker
stuck in one phase longer than the step timeout (env creation: MAKE_TIMEOUT_S) is killed through the
pool, naming the episode it was in, which is then charged a retry; a worker that cannot even answer
its heartbeat holds the interpreter and is killed the same way. An episode waiting on a policy
server's action that long means the server is stuck: the server is killed instead (evaluation/servers.py
replaces it) and the worker is left alone.
"""
from __future__ import annotations

import time
from typing import Any

from evaluation.servers import PolicyServers

HEARTBEAT_EVERY_S = 1.0
HEARTBEAT_GRACE_S = 5.0  # a worker that cannot answer its heartbeat this long holds the GIL: stuck
MAKE_TIMEOUT_S = 300.0  # creating an env (model compile, first GL context) is slow but bounded
KILL_WAIT_S = 30.0  # a killed worker whose episode has not failed by then is watched (and killed) again
PHASES = ("make", "reset", "step", "policy")
VERDICT = "(step timeout)"  # ends every reason this watchdog kills a worker for


def death_reason(reason: str) -> str:
    """How a lost episode's record names its worker's end: the watchdog's verdict as it was given, or
    a death (the pool's reason then is Ray's error, `ActorDiedError: ...`)."""
    return reason if reason.endswith(VERDICT) else f"worker died ({reason.split(':', 1)[0]})"


class Heartbeats:
    """Watches the workers of one run; `servers` are the run's policy servers."""

    every_s = HEARTBEAT_EVERY_S

    def __init__(self, step_timeout_s: float, servers: PolicyServers):
        self.step_timeout_s, self.servers = step_timeout_s, servers
        self.beats: dict[Any, tuple[int, float]] = {}  # heartbeat ref -> (slot, sent at)
        self.killed_at: dict[tuple[int, int], float] = {}  # (slot, incarnation) -> when it was killed

    def check(self, pool) -> None:
        """Judge the answers that came, kill what has not answered for too long, ask the busy again."""
        import ray

        now = time.monotonic()
        for ref, (slot, sent) in list(self.beats.items()):
            answered, _ = ray.wait([ref], timeout=0)
            if answered:
                del self.beats[ref]
                try:
                    beat = ray.get(ref)
                except ray.exceptions.RayError:
                    continue  # the worker died; the pool sees that in its calls
                self._judge(pool, slot, beat)
            elif now - sent > max(self.step_timeout_s, HEARTBEAT_GRACE_S):
                # The heartbeat thread cannot even answer: something holds the interpreter.
                del self.beats[ref]
                self._kill(pool, slot, f"unresponsive for {now - sent:.0f}s {VERDICT}", None)
        asked = {slot for slot, _ in self.beats.values()}
        for slot in pool.running():
            killed = self.killed_at.get((slot, pool.incarnations[slot]))
            if slot not in asked and (killed is None or now - killed > KILL_WAIT_S):
                self.beats[pool.actors[slot].heartbeat.remote()] = (slot, now)

    def _judge(self, pool, slot: int, beat: dict) -> None:
        """Kill what a worker has waited on too long: its own process, or the policy server it asked."""
        limit = MAKE_TIMEOUT_S if beat["phase"] == "make" else self.step_timeout_s
        if beat["phase"] not in PHASES or beat["busy_s"] <= limit:
            return
        call = pool.running().get(slot)
        job = next((j for j in call.jobs if j.task.key == beat["doing"]), None) if call else None
        if job is None:
            return  # that episode has finished since the beat was answered; the next beat tells
        if beat["phase"] == "policy" and job.generation >= 0:
            # A served policy's action that does not come: the server is stuck, not the simulator.
            self.servers.kill(job.task.policy, job.generation, f"no action within the step timeout ({limit:g}s)")
        else:
            self._kill(pool, slot, f"{beat['phase']} hung for more than {limit:g}s {VERDICT}", job)

    def _kill(self, pool, slot: int, reason: str, culprit) -> None:
        # The failure of its calls is then reported as a hang, not a crash, and charged to `culprit`.
        self.killed_at[(slot, pool.incarnations[slot])] = time.monotonic()
        pool.kill(slot, reason, culprit)

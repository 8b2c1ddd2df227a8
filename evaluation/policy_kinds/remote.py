"""`ws://HOST:PORT`: a policy served over the network by `farm serve-policy` (evaluation/remote.py), in
its own environment, on another machine or a GPU box. A PolicyServer actor batches the steps of every
env running it, as for a checkpoint, and forwards each batch."""
from __future__ import annotations

import re
from typing import Any

from evaluation.policies import PolicyKind, PolicyMismatch, PolicyRef, PolicyServerLost, register_policy

ADDRESS = re.compile(r"^wss?://[^/\s:]+:\d+/?$")


@register_policy
class RemoteKind(PolicyKind):
    """A websocket address; the server says which cameras the policy reads when the driver connects."""

    name = "remote"
    form = "a policy server address 'ws://HOST:PORT' (farm serve-policy)"

    def parse(self, text: str, execution: str | None) -> PolicyRef | None:
        if not text.startswith(("ws://", "wss://")):
            return None
        if not ADDRESS.match(text):
            raise ValueError(f"policy {text!r} is not a policy server address; write it as ws://HOST:PORT")
        from evaluation.remote import RemotePolicy, RemotePolicyLost

        client = RemotePolicy(text)
        try:
            hello = client.connect()
        except RemotePolicyLost as exc:
            raise ConnectionError(f"{exc}; start the server first (farm serve-policy pkg.module:factory "
                                  f"--port {text.rsplit(':', 1)[1].strip('/')}) or fix the address") from None
        finally:
            client.close()
        return PolicyRef(name=text, kind=self.name, path=text, cameras=tuple(hello.get("cameras") or ()),
                         image_size=hello.get("image_size"))

    def check_fits(self, ref: PolicyRef, env_spec) -> None:
        emb = env_spec.embodiment
        missing = [c for c in ref.cameras if c not in emb.cameras]
        if missing:
            raise PolicyMismatch(f"policy {ref.name!r} reads camera(s) {missing}, env {env_spec.id} has cameras "
                                 f"{list(emb.cameras)}; drop the env or serve a policy that reads those cameras")

    def image_config(self, ref: PolicyRef, domain: str) -> tuple[list[str], int | None]:
        return list(ref.cameras), ref.image_size

    def identity(self, ref: PolicyRef) -> dict[str, Any]:
        return {"kind": ref.kind, "url": ref.path}

    def server_payload(self, ref: PolicyRef) -> str:
        return ref.path

    def load_adapter(self, payload: str, device: str | None, execution: str | None) -> "RemoteAdapter":
        return RemoteAdapter(payload)


class RemoteAdapter:
    """The served-policy interface over a RemotePolicy; connects on first use, so a replacement
    PolicyServer starts even while the remote server is down (its episodes then fail as lost)."""

    def __init__(self, url: str):
        from evaluation.remote import RemotePolicy

        self.client = RemotePolicy(url)

    def reset(self, episodes: list[dict[str, Any]]) -> None:
        self._lost_as_server_lost(self.client.reset, episodes)

    def act(self, obs: dict[str, Any], episodes: list[dict[str, Any]]):
        return self._lost_as_server_lost(self.client.act, obs, episodes)

    @staticmethod
    def _lost_as_server_lost(call, *args):
        from evaluation.remote import RemotePolicyLost

        try:
            return call(*args)
        except RemotePolicyLost as exc:  # the farm lost the server: re-run, never a policy failure
            raise PolicyServerLost(str(exc)) from None

"""A policy served over the network: websockets + msgpack, as openpi's policy servers do.

`farm serve-policy pkg.module:factory --port 8765` serves any entry-point policy (docs/evaluate.md);
`farm eval --policy ws://HOST:8765` evaluates it. The protocol, one msgpack map per websocket message:

    server -> client, on connect:  {"protocol": "farm-policy/1", "cameras": [...], "image_size": int | None}
    client -> server:              {"call": "reset", "episodes": [episode, ...]}
                                   {"call": "act", "obs": {"state": array, "images": {camera: array}},
                                    "episodes": [episode, ...]}
    server -> client, per call:    {"ok": true} (reset), {"actions": array (B, action_dim)} (act),
                                   or {"error": "what the policy raised"}

`episode` is what an entry point's reset/act receives (slot, env, domain, seed, action_low, action_high).
Arrays are maps {"__ndarray__": true, "dtype": str, "shape": [...], "data": bytes} (C order).
A server that cannot be reached, or that drops the connection, is a farm failure (the episode is
re-run, then recorded as a server error); an `error` reply is the policy's (the episode is a
policy error).
"""
from __future__ import annotations

from typing import Any

import numpy as np

PROTOCOL = "farm-policy/1"
CONNECT_TIMEOUT_S = 10.0
MAX_MESSAGE_BYTES = 256 * 2**20  # a batch of camera frames


def pack(message: Any) -> bytes:
    """msgpack with numpy arrays as typed byte maps."""
    import msgpack

    return msgpack.packb(message, default=_encode, use_bin_type=True)


def unpack(data: bytes) -> Any:
    import msgpack

    return msgpack.unpackb(data, object_hook=_decode, raw=False)


def _encode(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        array = np.ascontiguousarray(value)
        return {"__ndarray__": True, "dtype": array.dtype.str, "shape": list(array.shape), "data": array.tobytes()}
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"cannot send a {type(value).__name__} to a policy server")


def _decode(value: dict) -> Any:
    if value.get("__ndarray__") is True:
        return np.frombuffer(value["data"], dtype=np.dtype(value["dtype"])).reshape(value["shape"])
    return value


class RemotePolicyLost(ConnectionError):
    """The policy server at a ws:// address cannot be reached or dropped the connection."""


class RemotePolicy:
    """The client side: a batched reset/act policy whose calls go to the server at `url`."""

    def __init__(self, url: str):
        self.url = url
        self._socket = None
        self.info: dict[str, Any] = {}

    def connect(self) -> dict[str, Any]:
        """Open the connection (again, after a loss) and read the server's hello."""
        from websockets.sync.client import connect

        self.close()
        try:
            self._socket = connect(self.url, open_timeout=CONNECT_TIMEOUT_S, max_size=MAX_MESSAGE_BYTES,
                                   compression=None)
            hello = unpack(self._socket.recv(timeout=CONNECT_TIMEOUT_S))
        except Exception as exc:  # refused, reset, timed out, not a websocket server
            self.close()
            raise RemotePolicyLost(f"policy server {self.url}: {type(exc).__name__}: {exc}"[:300]) from None
        if not isinstance(hello, dict) or hello.get("protocol") != PROTOCOL:
            self.close()
            raise ValueError(f"{self.url} does not speak {PROTOCOL} (it said {str(hello)[:100]!r}); start it with "
                             "`farm serve-policy pkg.module:factory --port PORT`")
        self.info = hello
        return hello

    def reset(self, episodes: list[dict[str, Any]]) -> None:
        self._call({"call": "reset", "episodes": episodes})

    def act(self, obs: dict[str, Any], episodes: list[dict[str, Any]]) -> np.ndarray:
        return np.asarray(self._call({"call": "act", "obs": obs, "episodes": episodes})["actions"])

    def close(self) -> None:
        if self._socket is not None:
            try:
                self._socket.close()
            except Exception:  # already broken
                pass
            self._socket = None

    def _call(self, message: dict[str, Any]) -> dict[str, Any]:
        if self._socket is None:
            self.connect()
        try:
            self._socket.send(pack(message))
            reply = unpack(self._socket.recv())
        except Exception as exc:  # the connection broke: the server died or the network dropped
            self.close()
            raise RemotePolicyLost(f"policy server {self.url} lost: {type(exc).__name__}: {exc}"[:300]) from None
        if "error" in reply:
            raise RuntimeError(f"policy server {self.url}: {reply['error']}")
        return reply


def serve(policy, host: str = "127.0.0.1", port: int = 8765, ready=None) -> None:
    """Serve `policy` (an entry point's reset/act object) until interrupted; `ready(port)` once listening."""
    import threading

    from websockets.sync.server import serve as ws_serve

    lock = threading.Lock()  # each connection has a thread; the policy answers one call at a time
    hello = pack({"protocol": PROTOCOL, "cameras": list(getattr(policy, "cameras", None) or []),
                  "image_size": getattr(policy, "image_size", None)})

    def handle(socket) -> None:
        socket.send(hello)
        for data in socket:
            with lock:
                reply = _answer(policy, unpack(data))
            socket.send(pack(reply))

    with ws_serve(handle, host, port, max_size=MAX_MESSAGE_BYTES, compression=None) as server:
        if ready is not None:
            ready(server.socket.getsockname()[1])
        server.serve_forever()


def _answer(policy, message: dict[str, Any]) -> dict[str, Any]:
    try:
        if message.get("call") == "reset":
            policy.reset(message["episodes"])
            return {"ok": True}
        if message.get("call") == "act":
            return {"actions": np.asarray(policy.act(message["obs"], message["episodes"]))}
        return {"error": f"unknown call {message.get('call')!r}; {PROTOCOL} has reset and act"}
    except Exception as exc:  # the policy's own failure: the client records a policy error
        return {"error": f"{type(exc).__name__}: {exc}"[:500]}

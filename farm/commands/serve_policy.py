"""`farm serve-policy pkg.module:factory --port N`: serve a policy over websockets for `farm eval --policy ws://...`."""
from __future__ import annotations

NAME = "serve-policy"
HELP = "serve an entry-point policy (pkg.module:factory) over websockets + msgpack for farm eval --policy ws://HOST:PORT"


def add_arguments(parser) -> None:
    parser.add_argument("policy", metavar="pkg.module:factory",
                        help="a factory returning a batched reset/act policy (docs/evaluate.md#your-own-policy)")
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on (default: loopback only)")
    parser.add_argument("--port", type=int, default=8765, help="port to listen on (0: any free one)")


def run(args) -> int:
    import sys

    from evaluation.policy_kinds.entry_point import ENTRY_POINT, build
    from evaluation.remote import serve

    if not ENTRY_POINT.match(args.policy):
        raise ValueError(f"policy {args.policy!r} is not an entry point; write it as pkg.module:factory")
    policy = build(args.policy)

    def ready(port: int) -> None:
        print(f"serving {args.policy} at ws://{args.host}:{port}", file=sys.stderr, flush=True)

    try:
        serve(policy, args.host, args.port, ready=ready)
    except OSError as exc:
        raise ConnectionError(f"cannot listen on {args.host}:{args.port}: {exc.strerror or exc}; choose "
                              "another --port") from None
    return 0

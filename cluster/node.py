"""Start a Ray node that listens on this machine's loopback interface only.

`python -m cluster.node start ARGS...` is `ray start ARGS...`, except that a loopback
`--node-ip-address` and a loopback `--address` stay loopback. Plain `ray start` replaces both with
the machine's routable address (`ray._private.services.resolve_ip_for_localhost`), so a head started
on 127.0.0.1 cannot be joined by a second node on the same machine: the joining node looks for the
GCS at the routable address, where nothing listens, and retries for as long as it is left. Ray's own
single-machine mode keeps loopback but refuses worker nodes altogether. A cluster of several nodes
on one machine is how the farm tests multi-node runs (node loss, node join) without exposing a port,
and how a user can try the cluster path on a laptop.
"""
from __future__ import annotations

import sys


def keep_loopback() -> None:
    """Make Ray keep loopback hosts as given instead of swapping in the routable address."""
    from ray._private import services

    if getattr(services.resolve_ip_for_localhost, "keeps_loopback", False):
        return
    routable = services.resolve_ip_for_localhost

    def resolve(host: str) -> str:
        return host if services.is_localhost(host) else routable(host)

    resolve.keeps_loopback = True  # type: ignore[attr-defined]
    services.resolve_ip_for_localhost = resolve


def main(argv: list[str] | None = None) -> int:
    """Run `ray` with `argv` (e.g. ["start", "--head", ...]) under `keep_loopback`."""
    keep_loopback()
    from ray.scripts import scripts

    args = list(sys.argv[1:] if argv is None else argv)
    try:
        scripts.cli.main(args=args, prog_name="python -m cluster.node", standalone_mode=True)
    except SystemExit as exc:
        return int(exc.code or 0) if not isinstance(exc.code, str) else 1
    return 0


if __name__ == "__main__":
    sys.exit(main())

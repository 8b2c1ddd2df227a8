"""`farm cluster status`: the nodes of a Ray cluster, the actors on each, and the farm commands it runs.

Everything comes from the cluster's GCS (`ray.nodes()`, the actor and job tables), which answers
with the dashboard off: the farm's clusters start without one (docs/cluster.md). A farm command's
progress is read from its `--out` directory (dataset manifests, evaluation records) where this
machine can read it: on the node that runs the command, or on a shared filesystem.
"""
from __future__ import annotations

import json
import os
import shlex
from collections import Counter
from pathlib import Path
from typing import Any

NAME = "cluster"
HELP = "look at the Ray cluster the farm runs on: `farm cluster status --address HEAD_IP:6379`"

# Actor states in which an actor holds, or is about to hold, a worker process.
LIVE_STATES = ("ALIVE", "PENDING_CREATION", "DEPENDENCIES_UNREADY", "RESTARTING")


def add_arguments(parser) -> None:
    sub = parser.add_subparsers(dest="cluster_command", metavar="ACTION", required=True)
    status = sub.add_parser("status", help="nodes, actors per node and the farm commands running",
                            description="nodes (alive or dead, IP, resources), actors per node by class, and "
                                        "the progress of the farm commands the cluster runs")
    status.add_argument("--address", default=None,
                        help="the cluster's GCS address HEAD_IP:PORT (default: $RAY_ADDRESS)")
    status.add_argument("--json", action="store_true", help="print one JSON object instead of a table")


def run(args) -> int:
    address = args.address or os.environ.get("RAY_ADDRESS")
    if not address:
        raise ValueError("farm cluster status needs a cluster to look at: pass --address HEAD_IP:6379 or set "
                         "RAY_ADDRESS (a farm command without --address runs its own private Ray, which "
                         "stops with it)")
    status = cluster_status(address)
    print(json.dumps(status, indent=2, sort_keys=True) if args.json else format_status(status))
    return 0


def cluster_status(address: str) -> dict[str, Any]:
    """A snapshot of the cluster at `address`: nodes with their actors, and the farm's jobs."""
    import ray

    from cluster.connect import connect, shutdown

    connect(address)
    try:
        own_job = ray.get_runtime_context().get_job_id()
        nodes = ray.nodes()
        available = ray._private.state.available_resources_per_node()
        actors = list(ray._private.state.actors().values())
        jobs = [j for j in ray._private.state.jobs() if not j["IsDead"] and j["JobID"] != own_job]
    finally:
        shutdown()
    return {
        "address": address,
        "nodes": [node_status(n, available.get(n["NodeID"], {}), actors) for n in nodes],
        "farm_commands": [c for c in (farm_command(j) for j in jobs) if c is not None],
    }


def node_status(node: dict[str, Any], available: dict[str, float], actors: list[dict[str, Any]]) -> dict[str, Any]:
    """One node of `ray.nodes()`, with its free resources and the actors placed on it."""
    resources = {k: v for k, v in node.get("Resources", {}).items() if not k.startswith("node:")}
    placed = [a for a in actors if a["Address"]["NodeID"] == node["NodeID"]]
    by_state: dict[str, Counter] = {}
    for actor in placed:
        by_state.setdefault(actor["State"], Counter())[actor["ActorClassName"]] += 1
    return {
        "node_id": node["NodeID"],
        "alive": bool(node["Alive"]),
        "ip": node.get("NodeManagerAddress"),
        "head": bool(node.get("Resources", {}).get("node:__internal_head__")),
        "cpus": resources.get("CPU", 0),
        "gpus": resources.get("GPU", 0),
        "resources": resources,
        "available": {k: v for k, v in available.items() if not k.startswith("node:")} if node["Alive"] else {},
        "actors": {state: dict(sorted(counts.items())) for state, counts in sorted(by_state.items())},
    }


def farm_command(job: dict[str, Any]) -> dict[str, Any] | None:
    """The farm command a live Ray job runs (from its driver's command line), with the progress its
    --out directory shows; None for a job that is no farm command."""
    argv = _farm_argv(job.get("Entrypoint") or "")
    if argv is None:
        return None
    out = _option(argv, "--out")
    entry: dict[str, Any] = {"job_id": job["JobID"], "command": argv[0] if argv else None,
                             "argv": ["farm", *argv], "driver": f"{job['DriverIPAddress']} pid {job['DriverPid']}",
                             "out": out, "progress": None}
    directory = _resolve_out(out, job)
    if directory is not None:
        entry["out"] = str(directory)
        entry["progress"] = progress(directory)
    return entry


def progress(out: Path) -> dict[str, Any] | None:
    """What a farm command's --out holds so far: datasets (manifests) and evaluation records."""
    manifests = []
    for path in [out / "manifest.json", *sorted(out.glob("*/manifest.json"))]:
        try:
            manifests.append(json.loads(path.read_text()))
        except (OSError, ValueError):
            continue
    found: dict[str, Any] = {}
    if manifests:
        found["datasets"] = len(manifests)
        found["complete"] = sum(m.get("status") == "complete" for m in manifests)
        found["episodes"] = sum(int(m.get("counts", {}).get("kept", 0)) for m in manifests)
        found["target_episodes"] = sum(int(m.get("target_episodes") or 0) for m in manifests)
    records = out / "records.jsonl"
    if records.is_file():
        with open(records, "rb") as f:
            found["records"] = sum(1 for line in f if line.strip())
    return found or None


def _farm_argv(entrypoint: str) -> list[str] | None:
    """The arguments after `farm` in a driver's command line (`.../farm generate ...` or
    `python -m farm generate ...`), or None."""
    try:
        words = shlex.split(entrypoint)
    except ValueError:
        return None
    for i, word in enumerate(words):
        if Path(word).name == "farm" or (word == "farm.cli" and i > 0 and words[i - 1] == "-m"):
            return words[i + 1:]
    return None


def _option(argv: list[str], name: str) -> str | None:
    for i, word in enumerate(argv):
        if word == name and i + 1 < len(argv):
            return argv[i + 1]
        if word.startswith(name + "="):
            return word.split("=", 1)[1]
    return None


def _resolve_out(out: str | None, job: dict[str, Any]) -> Path | None:
    """The --out directory as this machine sees it: an absolute path, or one relative to the driver's
    working directory when the driver runs here; None when this machine cannot read it."""
    if not out:
        return None
    path = Path(out)
    if not path.is_absolute():
        cwd = _driver_cwd(job)
        if cwd is None:
            return None
        path = cwd / path
    return path if path.is_dir() else None


def _driver_cwd(job: dict[str, Any]) -> Path | None:
    import psutil

    try:
        return Path(psutil.Process(int(job["DriverPid"])).cwd())
    except (psutil.Error, ValueError, OSError):
        return None


def format_status(status: dict[str, Any]) -> str:
    """The status as a table of nodes, then one line per farm command."""
    nodes = status["nodes"]
    alive = [n for n in nodes if n["alive"]]
    lines = [f"Ray cluster at {status['address']}: {len(alive)} node(s) alive, {len(nodes) - len(alive)} dead; "
             f"{_number(sum(n['cpus'] for n in alive))} CPU, {_number(sum(n['gpus'] for n in alive))} GPU"]
    lines.append(f"{'NODE':<10} {'STATE':<6} {'IP':<15} {'CPU':>9} {'GPU':>7}  ACTORS")
    for n in sorted(nodes, key=lambda n: (not n["alive"], not n["head"], n["ip"] or "", n["node_id"])):
        free = n["available"]
        cpu = f"{_number(free.get('CPU', 0))}/{_number(n['cpus'])}" if n["alive"] else _number(n["cpus"])
        gpu = f"{_number(free.get('GPU', 0))}/{_number(n['gpus'])}" if n["alive"] else _number(n["gpus"])
        actors = "; ".join(f"{state.lower()}: " + ", ".join(f"{cls} x{k}" for cls, k in classes.items())
                           for state, classes in n["actors"].items() if state in LIVE_STATES) or "-"
        state = ("head" if n["head"] else "alive") if n["alive"] else "dead"
        lines.append(f"{n['node_id'][:8]:<10} {state:<6} {n['ip'] or '?':<15} {cpu:>9} {gpu:>7}  {actors}")
    lines.append("(CPU and GPU: free/total)")
    commands = status["farm_commands"]
    lines.append(f"farm commands running: {len(commands)}" if commands else "farm commands running: none")
    for c in commands:
        lines.append(f"  {' '.join(c['argv'])}  (driver {c['driver']})")
        lines.append(f"    {c['out'] or 'no --out'}: {_progress_line(c['progress'])}")
    return "\n".join(lines)


def _progress_line(found: dict[str, Any] | None) -> str:
    if not found:
        return "nothing readable from this machine yet"
    parts = []
    if "datasets" in found:
        parts.append(f"{found['episodes']}/{found['target_episodes']} episodes kept in {found['datasets']} "
                     f"dataset(s), {found['complete']} complete")
    if "records" in found:
        parts.append(f"{found['records']} evaluation record(s)")
    return "; ".join(parts)


def _number(value: float) -> str:
    return f"{value:g}"

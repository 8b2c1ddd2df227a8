"""`farm generate`: expert demonstrations for one or more envs (or a recipe) into sharded HDF5 datasets."""
from __future__ import annotations

import sys
from pathlib import Path

NAME = "generate"
HELP = "generate expert datasets (per env: manifest.json, stats.json, shard-*.hdf5); resumable"


def add_arguments(parser) -> None:
    which = parser.add_mutually_exclusive_group(required=True)
    which.add_argument("--env", action="append", metavar="ID|GLOB", help="env id or glob (repeatable)")
    which.add_argument("--recipe", type=Path, metavar="FILE.yaml", help="a mixture of envs (see recipes/)")
    parser.add_argument("--episodes", type=int, help="kept episodes per env (with --recipe: replaces each entry's)")
    parser.add_argument("--workers", type=int, default=2, help="Ray simulator workers (default 2)")
    parser.add_argument("--out", type=Path, required=True, help="output directory (one dataset per env inside)")
    parser.add_argument("--seed", type=int, help="base seed: attempt k of an env uses seed+k (default 0)")
    parser.add_argument("--keep-failed", action="store_true", default=None,
                        help="keep failed episodes too (default: only successes)")
    parser.add_argument("--max-attempts", type=int, help="attempts per env before giving up (default 4*episodes+10)")
    parser.add_argument("--image-size", type=int, help="camera frame size in pixels (default: the env's)")
    parser.add_argument("--cameras", nargs="+",
                        help="cameras to record (default: the env's default cameras; farm envs lists them)")
    parser.add_argument("--no-images", action="store_true", default=None, help="state-only datasets")
    parser.add_argument("--action-noise", type=float,
                        help="Gaussian noise on executed actions, std as a fraction of half the action range "
                             "(the clean expert action stays the label; default 0)")
    parser.add_argument("--address", help="Ray cluster address (default: a local Ray)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def run(args) -> int:
    from generators import recipe
    from generators.pipeline import GenerationError, generate

    plans = _plans(args, recipe)  # every check happens here, before Ray or any simulator starts
    if args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    total = sum(p.episodes for p in plans)
    print(f"generating {total} episodes over {len(plans)} env(s) with {args.workers} worker(s) into {args.out}",
          file=sys.stderr)
    try:
        summary = generate(plans, args.out, workers=args.workers, address=args.address,
                           progress=not args.no_progress)
    except GenerationError as exc:
        # What was committed is kept; the message names the env and the failing episode.
        print(f"farm generate: error: {exc}", file=sys.stderr)
        return 1
    _print_summary(summary, args.out)
    return 0 if summary.complete else 1


def _plans(args, recipe):
    flags = {
        "episodes": args.episodes, "seed": args.seed, "max_attempts": args.max_attempts,
        "keep_failed": args.keep_failed, "action_noise": args.action_noise, "image_size": args.image_size,
        "cameras": args.cameras, "no_images": args.no_images,
    }
    if args.recipe:
        return recipe.load_recipe(args.recipe, overrides=flags)
    if args.episodes is None:
        raise ValueError("--episodes N is required with --env (kept episodes per env)")
    given = {k: v for k, v in flags.items() if v is not None}
    if "cameras" in given:
        given["cameras"] = tuple(given["cameras"])
    return recipe.plan_envs(args.env, recipe.GenerationSettings(**given))


def _print_summary(summary, out: Path) -> None:
    print("| env | status | kept | attempted | failed | shards |")
    print("|---|---|---:|---:|---:|---:|")
    for env_id, m in summary.manifests.items():
        c = m["counts"]
        print(f"| {env_id} | {m['status']} | {c['kept']} | {c['attempted']} | {c['failed']} | {len(m['shards'])} |")
    for env_id, m in summary.manifests.items():
        if m.get("status_reason"):
            print(f"{env_id}: {m['status_reason']}", file=sys.stderr)
    for env_id, errors in summary.errors.items():
        print(f"{env_id}: {len(errors)} attempt(s) counted as failed because they raised or crashed their "
              f"worker, e.g. {errors[0]}", file=sys.stderr)
    extra = f", {summary.worker_deaths} worker(s) replaced, {summary.reruns} episode(s) re-run" \
        if summary.worker_deaths else ""
    print(f"done in {summary.seconds:.1f} s{extra}; check with `farm verify {out}`", file=sys.stderr)

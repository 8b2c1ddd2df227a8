"""`farm eval`: closed-loop evaluation of checkpoints, experts and a random policy, in parallel."""
from __future__ import annotations

from envs.seeds import EVALUATION_SEED_BASE, GENERATION_SEED_BASE, VALIDATION_SEED_BASE

NAME = "eval"
HELP = ("evaluate policies (checkpoint dirs, expert, random, pkg.module:factory) on envs in parallel; writes "
        "records and a report")


def add_arguments(parser) -> None:
    parser.add_argument("--policy", action="append", required=True, metavar="CKPT|expert|random|pkg.module:factory",
                        help="a checkpoint directory (farm train --out), 'expert', 'random' or a Python entry point "
                        "whose factory returns a batched reset/act policy (docs/evaluate.md); repeatable")
    parser.add_argument("--env", action="append", default=[], metavar="ID|GLOB", help="env id or glob; repeatable")
    parser.add_argument("--suite", action="append", default=[], metavar="NAME",
                        help="a named suite or a simulator name (all its envs); repeatable")
    parser.add_argument("--episodes", type=int, required=True, help="episodes per (policy, env)")
    parser.add_argument("--workers", type=int, default=None, help="simulator workers (default: one per CPU)")
    parser.add_argument("--out", required=True, help="run directory: records.jsonl, report.*, videos/")
    parser.add_argument("--seed", type=int, default=EVALUATION_SEED_BASE,
                        help=f"episode k uses seed SEED+k, for every policy (default {EVALUATION_SEED_BASE}, the "
                        f"evaluation range; {VALIDATION_SEED_BASE} for choosing settings; `farm generate` starts at "
                        f"{GENERATION_SEED_BASE})")
    parser.add_argument("--allow-train-seeds", action="store_true",
                        help="evaluate a checkpoint on seeds it was trained on instead of refusing; those records "
                        "and report rows are marked in-sample")
    parser.add_argument("--execution", default=None, metavar="replan:K|chunk|ensemble",
                        help="how every checkpoint executes its action chunks: replan:K predicts a chunk every K "
                        "steps and executes its first K actions (replan:1: every step, the official HPT "
                        "get_action), chunk the whole chunk, ensemble averages overlapping chunks (ACT); default: "
                        "each checkpoint's config.json `execution`")
    parser.add_argument("--videos", type=int, default=0, metavar="K", help="mp4 of the first K episodes per (policy, env)")
    parser.add_argument("--max-steps", type=int, default=None, help="step limit per episode (default: the task's)")
    parser.add_argument("--image-size", type=int, default=128, help="camera size for videos and image-less policies")
    parser.add_argument("--render-images", action="store_true",
                        help="render every step even for policies that do not use images")
    parser.add_argument("--retries", type=int, default=2, help="re-runs of an episode whose simulator crashed or hung")
    parser.add_argument("--step-timeout", type=float, default=60.0, help="seconds one env step may take")
    parser.add_argument("--render-threads", type=int, default=None,
                        help="Mesa llvmpipe threads per worker for CPU rendering (default: cores / workers, "
                        "0 when that is 1: the worker's own thread renders; $LP_NUM_THREADS, if set, wins)")
    parser.add_argument("--env-option", action="append", default=[], metavar="KEY=VALUE",
                        help="envs.make option for every env, value parsed as YAML (e.g. shadows=true); repeatable")
    parser.add_argument("--address", default=None, help="Ray cluster address (default: a local Ray)")
    parser.add_argument("--no-report", action="store_true", help="do not write/print the report at the end")


def run(args) -> int:
    from evaluation.plan import EvalConfig
    from evaluation.scheduler import evaluate
    from evaluation.report import build_report, render_markdown, write_report
    from evaluation.store import read_records

    config = EvalConfig(
        policies=args.policy, envs=args.env, suites=args.suite, episodes=args.episodes, out=args.out,
        workers=args.workers, base_seed=args.seed, videos=args.videos, max_steps=args.max_steps,
        image_size=args.image_size, render_images=args.render_images, retries=args.retries,
        step_timeout_s=args.step_timeout, render_threads=args.render_threads, address=args.address,
        env_options=parse_env_options(args.env_option), allow_train_seeds=args.allow_train_seeds,
        execution=args.execution,
    )
    summary = evaluate(config)
    print(f"{summary.ran} episodes run, {summary.skipped} already recorded, {summary.planned} planned "
          f"({summary.episodes_per_s:.2f} episodes/s over {summary.wall_time_s:.1f} s)")
    for name, stats in summary.policy_batches.items():
        if stats.get("restarts"):
            print(f"the policy server of {name} died and was replaced {stats['restarts']:g} time(s); "
                  "the episodes it was serving re-ran (see retries in the report)")
    if not args.no_report:
        paths = write_report(args.out)
        print(render_markdown(build_report(read_records(args.out))))
        print("report: " + ", ".join(str(p) for p in paths.values()))
    return 0


def parse_env_options(items: list[str]) -> dict:
    """`KEY=VALUE` pairs -> dict, each value parsed as YAML (numbers, booleans, lists)."""
    import yaml

    options = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--env-option {item!r} must look like KEY=VALUE, e.g. shadows=true")
        options[key.strip()] = yaml.safe_load(value)
    return options

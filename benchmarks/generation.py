"""Generation throughput: `farm generate` on 1 and 2 Ray workers against a bare single-process loop.

    .venv/bin/python benchmarks/generation.py [--env metaworld/sawyer/reach-v3] [--episodes 200]
        [--image-episodes 10] [--image-size 64] [--state-repeats 5] [--repeats 2]
        [--scale-env template/planar2/reach] [--json FILE]

Prints one JSON object, every number measured in this run on this machine:
- `state_only` and `images` (--state-repeats / --repeats rounds): episodes/s of the bare loop
  (envs.make + expert + rollout, one process, same seeds), of two bare loops at once in two
  processes (half the seeds each: how far this machine scales two processes), of the farm with 1
  and 2 workers (warm workers: actor start-up and env creation are excluded from both sides, HDF5
  writing is included on the farm's), and the physical bound = cores / CPU seconds per episode of
  the bare loop (physics + render + expert). `bracketed_ratios`, which the goals use: each farm
  run against the bare-loop runs just before and after it, per round, and their median (see
  `compare`); `ratios`: of each side's best run, the bound's included. CPU seconds per episode of
  every side and their ratio (`cpu_efficiency_*`), which, unlike wall-clock ratios, do not depend
  on other load on the machine; on the farm's side split into driver, workers and Ray's own
  processes (raylet, GCS, agents: not in `cpu_s_per_episode`); the llvmpipe threads of each pool's
  workers; every run's episodes/s per side (`rounds_episodes_per_s`), which show how much the
  machine drifted.
- `scale`: the farm on 100 and on 2,000 episodes of a fast env: seconds and CPU per episode and the
  driver's resident memory after each, to show they stay flat.
- `goals`: each throughput goal with its measured value and whether it was met (also on stderr),
  and the load average before and after, to judge how quiet the machine was.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import psutil

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
os.environ.setdefault("FARM_ENV_MODULES", "envs._template.template")

import envs  # noqa: E402
from benchmarks.timing import emit, run_together, together, wait_for_go  # noqa: E402
from generators import pipeline  # noqa: E402
from generators.experts import expert_for, rollout  # noqa: E402
from generators.recipe import GenerationSettings, plan_envs  # noqa: E402
from generators.worker import generation_pool  # noqa: E402


def bare_loop(env_id: str, config: dict, seeds: range, ready=None, env=None) -> dict:
    """Episodes/s and CPU s/episode of one process running the expert on `seeds` (env made beforehand);
    `ready()`, if given, is called after the set-up and returns when the timed loop may start.
    `env`: an open env of `env_id` with `config`, already warmed, to run in (and leave open); by
    default one is made, warmed and closed here."""
    owned = env is None
    expert = expert_for(env_id)
    if owned:
        env = envs.make(env_id, **config)
        rollout(env, expert, seeds[0] + 10_000)  # warm-up: first render, lazy compilation
    if ready is not None:
        ready()
    wall, cpu = time.perf_counter(), time.process_time()  # process_time counts llvmpipe's render threads
    steps = sum(rollout(env, expert, s)[1].steps for s in seeds)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    if owned:
        env.close()
    return {"episodes_per_s": len(seeds) / wall, "cpu_s_per_episode": cpu / len(seeds),
            "steps_per_episode": steps / len(seeds), "wall_s": wall, "cpu_s": cpu}


def two_bare_loops(env_id: str, config: dict, seeds: range) -> dict:
    """Two bare loops at once, in two processes (half the seeds each) that start their timed loops
    together: what this machine gives two independent processes. The bound assumes two cores run
    two episodes as fast as one core runs one; shared caches and memory bandwidth (or a host that
    runs the two vCPUs on one physical core) give less, and this shows how much less."""
    half = len(seeds) // 2
    parts = [range(seeds.start, seeds.start + half), range(seeds.start + half, seeds.stop)]
    runs = run_together([[sys.executable, __file__, "--bare-loop",
                          json.dumps({"env": env_id, "config": config, "seeds": [p.start, p.stop]})] for p in parts])
    return together(runs, len(seeds))


def _bare_loop_child(spec: str) -> int:
    """`--bare-loop SPEC`: one of two_bare_loops' processes."""
    job = json.loads(spec)
    print(json.dumps(bare_loop(job["env"], job["config"], range(*job["seeds"]), wait_for_go)), flush=True)
    return 0


def farm_run(plans, pool, out: Path) -> dict:
    """Episodes/s of `generate` on a warm pool, and the CPU seconds per episode it used (workers +
    driver; Ray's own processes apart): the CPU figures do not depend on what else the machine runs."""
    import ray

    workers_cpu = sum(ray.get([a.cpu_time.remote() for a in pool.actors]))
    exclude = set(pool.pids())
    ray_cpu = ray_processes_cpu(exclude)
    start, driver_cpu = time.perf_counter(), time.process_time()
    summary = pipeline.generate(plans, out, progress=False, pool=pool)
    seconds, driver_cpu = time.perf_counter() - start, time.process_time() - driver_cpu
    workers_cpu = sum(ray.get([a.cpu_time.remote() for a in pool.actors])) - workers_cpu
    after = ray_processes_cpu(exclude)
    ray_cpu = sum(t - ray_cpu.get(pid, 0.0) for pid, t in after.items())
    kept = sum(m["counts"]["kept"] for m in summary.manifests.values())
    return {"episodes_per_s": kept / seconds, "cpu_s_per_episode": (workers_cpu + driver_cpu) / kept,
            "driver_cpu_s_per_episode": driver_cpu / kept, "workers_cpu_s_per_episode": workers_cpu / kept,
            # Of the workers' CPU, what the episodes themselves took (the rest: Ray calls, transfer).
            "in_episode_cpu_s_per_episode": summary.episode_cpu_s / kept,
            "ray_processes_cpu_s_per_episode": ray_cpu / kept,
            "episodes_per_call": summary.episodes_run / max(summary.calls, 1)}


def ray_processes_cpu(exclude: set[int]) -> dict[int, float]:
    """CPU seconds so far of every process this one started (the local Ray's raylet, GCS, agents
    and idle workers), except the pids in `exclude`."""
    cpu = {}
    for proc in psutil.Process().children(recursive=True):
        if proc.pid in exclude:
            continue
        try:
            t = proc.cpu_times()
        except psutil.Error:  # exited meanwhile
            continue
        cpu[proc.pid] = t.user + t.system + t.children_user + t.children_system
    return cpu


def warm(pool, env_id: str, config: dict, tmp: Path) -> None:
    """Make each worker create the env (and render once) so start-up is not timed."""
    plans = plan_envs([env_id], _settings(config, len(pool) * 2, seed=50_000))
    pipeline.generate(plans, tmp / "warm", progress=False, pool=pool)


def _settings(config: dict, episodes: int, seed: int = 0) -> GenerationSettings:
    return GenerationSettings(episodes=episodes, seed=seed, max_attempts=episodes * 4 + 10,
                              no_images=not config["render_images"], image_size=config["image_size"],
                              keep_failed=True)  # every attempt kept: the same work as the bare loop


def compare(env_id: str, episodes: int, config: dict, tmp: Path, repeats: int) -> dict:
    """Bare loop vs farm on 1 and 2 workers for one config, in `repeats` rounds. A round runs the
    bare loop, the farm on 1 worker, the bare loop, the farm on 2 workers, the bare loop, and two
    bare loops at once, so that every farm run lies between two bare-loop runs of the same seeds
    timed seconds before and after it. Each farm run has its own pool, started and warmed before
    the clock starts and closed after it: only the measured run's workers are alive, as in
    `farm generate`.

    `bracketed_ratios` (what the goals use): each farm run's episodes/s over the mean of the two
    bare-loop runs around it, per round, and their median. This machine's speed drifts by 10-40%
    within a minute; a ratio of figures timed seconds apart, across the drift, is disturbed by it
    far less than the ratio of each side's best round (`ratios`, also reported; the bare loop's
    best is over all its runs, three per round)."""
    best: dict[str, dict] = {}
    rounds: dict[str, list[float]] = {}  # every run's episodes/s per side: how much the machine drifted
    bracketed: dict[str, list[float]] = {"farm_1_vs_bare": [], "farm_2_vs_bare": [], "farm_2_vs_bound": []}
    render_threads: dict[int, list] = {}
    cores = os.cpu_count() or 1

    def keep(key: str, run: dict) -> dict:
        rounds.setdefault(key, []).append(round(run["episodes_per_s"], 3))
        if key not in best or run["episodes_per_s"] > best[key]["episodes_per_s"]:
            best[key] = run
        return run

    # The bare loop's env is made (and rendered once) here, not before each of its runs.
    env = envs.make(env_id, **config)
    rollout(env, expert_for(env_id), 10_000)
    for r in range(repeats):
        bare = [keep("bare_loop", bare_loop(env_id, config, range(episodes), env=env))]
        for w in (1, 2):
            pool = generation_pool(w)
            try:
                render_threads[w] = ray_get_all(pool, "render_threads")
                warm(pool, env_id, config, tmp / f"w{w}-{r}")
                plans = plan_envs([env_id], _settings(config, episodes))
                farm = keep(f"farm_{w}_workers", farm_run(plans, pool, tmp / f"farm{w}-{r}"))
            finally:
                pool.close()
            bare.append(keep("bare_loop", bare_loop(env_id, config, range(episodes), env=env)))
            around = bare[-2:]
            rate = float(np.mean([b["episodes_per_s"] for b in around]))
            bracketed[f"farm_{w}_vs_bare"].append(round(farm["episodes_per_s"] / rate, 3))
            if w == 2:
                bound = cores / float(np.mean([b["cpu_s_per_episode"] for b in around]))
                bracketed["farm_2_vs_bound"].append(round(farm["episodes_per_s"] / bound, 3))
        keep("two_bare_loops", two_bare_loops(env_id, config, range(episodes)))
    env.close()
    bare = best["bare_loop"]
    result = {**best, "repeats": repeats, "rounds_episodes_per_s": rounds,
              "render_threads_per_worker": render_threads}
    bound = cores / bare["cpu_s_per_episode"]
    result["bound_episodes_per_s"] = bound
    result["cores"] = cores
    b = bare["episodes_per_s"]
    result["ratios"] = {
        "farm_1_vs_bare": result["farm_1_workers"]["episodes_per_s"] / b,
        "farm_2_vs_bare": result["farm_2_workers"]["episodes_per_s"] / b,
        "farm_2_vs_bound": result["farm_2_workers"]["episodes_per_s"] / bound,
        # Two independent bare-loop processes at once: the machine's own 2-process scaling, and
        # the farm's 2 workers against it (not a goal; it tells the farm's cost from the machine's).
        "two_bare_loops_vs_bare": result["two_bare_loops"]["episodes_per_s"] / b,
        "farm_2_vs_two_bare_loops": result["farm_2_workers"]["episodes_per_s"]
        / result["two_bare_loops"]["episodes_per_s"],
        # CPU the bare loop needs per episode / CPU the farm needs: 1.0 = no overhead. On an idle
        # machine the farm's throughput approaches cores x this / the bare loop's CPU per episode.
        "cpu_efficiency_1_worker": bare["cpu_s_per_episode"] / result["farm_1_workers"]["cpu_s_per_episode"],
        "cpu_efficiency_2_workers": bare["cpu_s_per_episode"] / result["farm_2_workers"]["cpu_s_per_episode"],
    }
    result["bracketed_ratios"] = {key: {"rounds": values, "median": float(np.median(values))}
                                  for key, values in bracketed.items()}
    return result


def ray_get_all(pool, method: str) -> list:
    import ray

    return ray.get([getattr(a, method).remote() for a in pool.actors])


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def scale(env_id: str, tmp: Path) -> dict:
    """Seconds per episode and driver memory for 100 and 2,000 episodes on a warm 2-worker pool."""
    config = envs.resolve_config(envs.spec(env_id), {"render_images": False})
    pool = generation_pool(2)
    out = {}
    try:
        warm(pool, env_id, config, tmp / "scale-warm")
        for n in (100, 2000):
            plans = plan_envs([env_id], _settings(config, n, seed=1_000_000))
            run = farm_run(plans, pool, tmp / f"scale{n}")
            out[f"{n}_episodes"] = {"s_per_episode": 1.0 / run["episodes_per_s"],
                                    "cpu_s_per_episode": run["cpu_s_per_episode"], "driver_rss_mb": rss_mb()}
    finally:
        pool.close()
    first, last = out["100_episodes"], out["2000_episodes"]
    out["s_per_episode_ratio_2000_vs_100"] = last["s_per_episode"] / first["s_per_episode"]
    out["cpu_per_episode_ratio_2000_vs_100"] = last["cpu_s_per_episode"] / first["cpu_s_per_episode"]
    out["driver_rss_growth_mb"] = out["2000_episodes"]["driver_rss_mb"] - out["100_episodes"]["driver_rss_mb"]
    return out


# The goals: (what, where in the report, at least / at most).
GOALS = [
    ("state-only: 1 worker >= 0.9x the bare loop",
     ("state_only", "bracketed_ratios", "farm_1_vs_bare", "median"), 0.9, None),
    ("state-only: 2 workers >= 1.7x the bare loop",
     ("state_only", "bracketed_ratios", "farm_2_vs_bare", "median"), 1.7, None),
    ("images: 1 worker >= 0.9x the bare loop",
     ("images", "bracketed_ratios", "farm_1_vs_bare", "median"), 0.9, None),
    ("images: 2 workers >= 90% of the bound",
     ("images", "bracketed_ratios", "farm_2_vs_bound", "median"), 0.9, None),
    # "Flat": 2,000 episodes cost at most a quarter more per episode than 100, and the driver grows
    # by less than 64 MB (it holds at most one open shard per env and, for stats.json, up to
    # generators.dataset.STATS_ROWS_BYTES of state and action rows; never the whole dataset).
    ("scale: CPU per episode, 2000 vs 100 episodes <= 1.25", ("scale", "cpu_per_episode_ratio_2000_vs_100"),
     None, 1.25),
    ("scale: driver memory growth, 2000 vs 100 episodes <= 64 MB", ("scale", "driver_rss_growth_mb"),
     None, 64.0),
]


def goals(report: dict) -> dict:
    """Each goal's measured value and whether it was met (absent parts of the report are skipped)."""
    out = {}
    for name, path, at_least, at_most in GOALS:
        value = report
        for key in path:
            value = value.get(key) if isinstance(value, dict) else None
        if value is None:
            continue
        met = (at_least is None or value >= at_least) and (at_most is None or value <= at_most)
        out[name] = {"value": round(value, 3), "met": met}
    return out


def _autogroup() -> bool:
    """Whether the kernel shares CPU per session: then, on a busy machine, the Ray workers (one
    session) together get the share of the one bare-loop process, and wall-clock ratios mislead."""
    try:
        return Path("/proc/sys/kernel/sched_autogroup_enabled").read_text().strip() == "1"
    except OSError:
        return False


def main() -> int:
    if sys.argv[1:2] == ["--bare-loop"]:
        return _bare_loop_child(sys.argv[2])
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="metaworld/sawyer/reach-v3")
    # 200 state-only episodes of reach-v3 take ~5 s per side: long enough that the first (unmeasured,
    # unbatched) calls and the last, shrinking batches weigh as little as in a real dataset's run;
    # at 40 (~1 s) they cost the farm's 2 workers about a tenth of their rate.
    parser.add_argument("--episodes", type=int, default=200, help="state-only episodes per measurement")
    parser.add_argument("--image-episodes", type=int, default=10, help="episodes with images per measurement")
    parser.add_argument("--image-size", type=int, default=64)
    parser.add_argument("--scale-env", default="template/planar2/reach", help="fast env for the 100 vs 2,000 run")
    parser.add_argument("--repeats", type=int, default=2,
                        help="rounds with images (the goals use their median)")
    # A state-only round takes ~45 s; the median of 5 bracketed ratios is one run's figure.
    parser.add_argument("--state-repeats", type=int, default=5,
                        help="state-only rounds (the goals use their median)")
    parser.add_argument("--skip-scale", action="store_true")
    parser.add_argument("--skip-images", action="store_true")
    parser.add_argument("--json", type=Path, help="also write the JSON here")
    args = parser.parse_args()

    import cluster

    spec = envs.spec(args.env)
    cluster.connect(num_cpus=os.cpu_count() or 1)
    report = {"env": args.env, "episodes": args.episodes, "image_episodes": args.image_episodes,
              "machine": {"cores": os.cpu_count(),
              "load_avg_at_start": os.getloadavg(), "sched_autogroup": _autogroup()}}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        state_cfg = envs.resolve_config(spec, {"render_images": False})
        report["state_only"] = compare(args.env, args.episodes, state_cfg, tmp / "state", args.state_repeats)
        image_cfg = envs.resolve_config(spec, {"image_size": args.image_size})
        if not args.skip_images:
            cameras = image_cfg["cameras"] or list(spec.embodiment.cameras)
            episodes = args.image_episodes
            report["images"] = {"image_size": args.image_size, "cameras": cameras,
                                **compare(args.env, episodes, image_cfg, tmp / "images", args.repeats)}
        if not args.skip_scale:
            report["scale"] = {"env": args.scale_env, **scale(args.scale_env, tmp / "scale")}
    report["machine"]["load_avg_at_end"] = os.getloadavg()
    cluster.shutdown()
    report["goals"] = goals(report)
    emit(report, args.json)
    load = report["machine"]
    print(f"load average at start {load['load_avg_at_start'][0]:.2f}, "
          f"at end {load['load_avg_at_end'][0]:.2f} ({load['cores']} cores)", file=sys.stderr)
    for name, goal in report["goals"].items():
        print(f"{'met    ' if goal['met'] else 'MISSED '} {name}: {goal['value']}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

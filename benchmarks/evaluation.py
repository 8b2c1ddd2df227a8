"""Episodes/s of `farm eval` against the usual ways to evaluate, same policy, envs, seeds and episodes.

    .venv/bin/python benchmarks/evaluation.py [--env ID] [--episodes N] [--state-episodes N]
        [--workers W] [--image-size S] [--repeats R] [--state-repeats R] [--modes images state]

(a) sequential: the official HPT style, one env, one episode after another;
(b) vector: a Gymnasium AsyncVectorEnv of W envs with the policy batched in the main process, each
    batch of W episodes running until its slowest one ends (LeRobot's approach);
(c) bound: cores / CPU time of one episode's steps and renders, measured in (a);
(a) x W: W processes running (a) at once on a share of the seeds each, started together: how close
    this machine comes to (c) with W independent processes and no scheduler at all.
farm: `evaluation.evaluate` with W simulator workers, timed from its first episode's start to its
last one's end (Ray and env start-up excluded, as env creation is excluded from (a) and (b)). Its CPU
time per episode (driver + simulator worker processes, over the scheduling loop) is set against (a)'s:
on a shared machine that ratio, unlike episodes/s, does not depend on what else runs.
Each runs with one camera rendered every step ("images") and without ("state"). The policy is the
env's scripted expert, computed beside the env (it reads privileged state) and, for (b), handed to
the main process in `info`, which batches the actions. Each side runs interleaved rounds (`--repeats`
with images, `--state-repeats` without) and the best is reported. Prints one JSON document, with the
issue's goals met or missed under `goals` (also on stderr).
"""
from __future__ import annotations

import argparse
import functools
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks.timing import run_together, together, wait_for_go  # noqa: E402


def env_config(env_id: str, images: bool, image_size: int) -> dict:
    import envs

    camera = envs.spec(env_id).embodiment.cameras[0]
    return {"render_images": images, "image_size": image_size, "cameras": [camera] if images else None}


class ExpertInInfo(gym.Wrapper):
    """Puts the scripted expert's next action in `info`, so a vector env's caller can batch it."""

    def __init__(self, env, env_id: str):
        from generators.experts import expert_for

        super().__init__(env)
        self.expert = expert_for(env_id)

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.expert.reset(self.env, seed if seed is not None else 0)
        info["expert_action"] = np.asarray(self.expert.act(obs, self.env), np.float32)
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info["expert_action"] = np.asarray(self.expert.act(obs, self.env), np.float32)
        return obs, reward, terminated, truncated, info


def make_wrapped(env_id: str, config: dict):
    import envs

    return ExpertInInfo(envs.make(env_id, **config), env_id)


def sequential(env_id: str, config: dict, seeds: list[int], ready=None) -> dict:
    """(a): one env, episodes in sequence; also the CPU time they cost (for the bound). `ready()`,
    if given, is called after the set-up and returns when the timed loop may start."""
    env = make_wrapped(env_id, config)
    env.reset(seed=seeds[0])  # first render/JIT outside the timing, as env creation is
    if ready is not None:
        ready()
    steps = successes = 0
    wall, cpu = time.perf_counter(), time.process_time()  # process time counts llvmpipe's threads too
    for seed in seeds:
        obs, info = env.reset(seed=seed)
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(info["expert_action"])
            steps += 1
            done = terminated or truncated
        successes += bool(info["success"])
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    env.close()
    return {"episodes_per_s": len(seeds) / wall, "success_rate": successes / len(seeds), "steps": steps,
            "cpu_s_per_episode": cpu / len(seeds), "cpu_ms_per_step": 1000 * cpu / steps,
            "wall_s": wall, "cpu_s": cpu}


def sequential_together(env_id: str, config: dict, seeds: list[int], workers: int) -> dict:
    """(a) in `workers` processes at once, the seeds split between them: what this machine gives that
    many independent processes (the bound assumes each core runs an episode as fast as one core alone
    does; shared caches, memory bandwidth and the host's scheduling give less, and this shows how much)."""
    parts = [seeds[i::workers] for i in range(workers)]
    runs = run_together([[sys.executable, __file__, "--sequential",
                          json.dumps({"env": env_id, "config": config, "seeds": part})] for part in parts])
    return together(runs, len(seeds))


def _sequential_child(spec: str) -> None:
    """`--sequential SPEC`: one process of sequential_together."""
    job = json.loads(spec)
    print(json.dumps(sequential(job["env"], job["config"], job["seeds"], wait_for_go)), flush=True)


def vector(env_id: str, config: dict, seeds: list[int], workers: int) -> dict:
    """(b): AsyncVectorEnv, batches of `workers` episodes, each until its slowest episode ends."""
    fns = [functools.partial(make_wrapped, env_id, config) for _ in range(workers)]
    venv = gym.vector.AsyncVectorEnv(fns, shared_memory=False, context="spawn")
    venv.reset(seed=seeds[:workers])
    successes = wasted = 0
    start = time.perf_counter()
    for b in range(0, len(seeds), workers):
        batch = seeds[b:b + workers]
        obs, info = venv.reset(seed=batch + seeds[: workers - len(batch)])
        done = np.zeros(workers, bool)
        success = np.zeros(workers, bool)
        while not done.all():
            actions = np.stack(info["expert_action"])  # the batched policy call of the main process
            obs, _, terminated, truncated, info = venv.step(actions)
            wasted += int(done.sum())  # finished envs keep stepping until the batch ends
            success |= np.asarray(info["success"], bool) & ~done
            done |= terminated | truncated
        successes += int(success[: len(batch)].sum())
    wall = time.perf_counter() - start
    venv.close()
    return {"episodes_per_s": len(seeds) / wall, "success_rate": successes / len(seeds), "wasted_steps": wasted}


def farm(env_id: str, config: dict, seeds: list[int], workers: int, render_threads: int | None) -> dict:
    """`farm eval`'s scheduler on the same episodes."""
    from evaluation import EvalConfig, evaluate

    with tempfile.TemporaryDirectory() as out:
        summary = evaluate(EvalConfig(policies=["expert"], envs=[env_id], out=out, episodes=len(seeds),
                                      workers=workers, base_seed=seeds[0], image_size=config["image_size"],
                                      render_images=config["render_images"], render_threads=render_threads,
                                      env_options={"cameras": config["cameras"]}),
                           progress_stream=open(os.devnull, "w"))
    records = summary.records
    first_start = min(r.finished_at - r.wall_time_s for r in records)
    window = max(r.finished_at for r in records) - first_start
    cpu = {k: 1000 * v / len(records) for k, v in summary.cpu_s.items()}
    return {"episodes_per_s": len(records) / window, "success_rate": sum(bool(r.success) for r in records) / len(records),
            "render_threads": render_threads,
            "cpu_ms_per_episode": {**cpu, "total": sum(cpu.values())},
            "episodes_per_call": summary.ran / max(summary.calls, 1)}


def measure(env_id: str, images: bool, args) -> dict:
    """(a), (b) and the farm, `args.repeats` interleaved rounds of each; the best round of each side is
    reported (this machine's speed drifts by tens of percent within minutes: interleaved rounds give
    every side the same chances), the bound from the least CPU time per episode (a) took."""
    config = env_config(env_id, images, args.image_size)
    seeds = list(range(args.seed, args.seed + (args.episodes if images else args.state_episodes)))
    rounds: dict[str, list[dict]] = {"sequential": [], "together": [], "vector": [], "farm": []}
    for _ in range(args.repeats if images else args.state_repeats):
        rounds["sequential"].append(sequential(env_id, config, seeds))
        rounds["together"].append(sequential_together(env_id, config, seeds, args.workers))
        rounds["vector"].append(vector(env_id, config, seeds, args.workers))
        # render_threads None: the farm's default (cluster.render_threads_per_worker); 1: one llvmpipe
        # thread per worker beside the worker's own.
        rounds["farm"] += [farm(env_id, config, seeds, args.workers, t) for t in ([None, 1] if images else [None])]
    a, both, b, best = (max(rounds[k], key=lambda r: r["episodes_per_s"])
                        for k in ("sequential", "together", "vector", "farm"))
    cores = len(os.sched_getaffinity(0))
    episode_cpu_s = min(r["cpu_s_per_episode"] for r in rounds["sequential"])
    bound = cores / episode_cpu_s
    farm_cpu_ms = best["cpu_ms_per_episode"]["total"]
    return {
        "sequential": a, "sequential_together": both, "vector": b, "farm": best, "rounds": rounds,
        "bound_episodes_per_s": bound,
        # How far this machine scales W independent processes now, and the farm against that.
        "together_vs_bound": both["episodes_per_s"] / bound,
        "farm_vs_together": best["episodes_per_s"] / both["episodes_per_s"],
        "vector_vs_sequential": b["episodes_per_s"] / a["episodes_per_s"],
        "farm_vs_vector": best["episodes_per_s"] / b["episodes_per_s"],
        "farm_vs_bound": best["episodes_per_s"] / bound,
        "vector_vs_bound": b["episodes_per_s"] / bound,
        # CPU the farm spends per episode beyond the episode itself (scheduling, Ray calls, records)
        "farm_cpu_overhead_ms_per_episode": farm_cpu_ms - 1000 * episode_cpu_s,
        "sequential_cpu_vs_farm_cpu": 1000 * episode_cpu_s / farm_cpu_ms,
    }


# The goals: (mode, what, key in the mode's report, at least).
GOALS = [(mode, what, key, at_least) for mode in ("images", "state")
         for what, key, at_least in (("farm >= 1.15x the vector env (b)", "farm_vs_vector", 1.15),
                                     ("farm >= 90% of the bound (c)", "farm_vs_bound", 0.9))]


def main() -> None:
    if sys.argv[1:2] == ["--sequential"]:
        return _sequential_child(sys.argv[2])
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="metaworld/sawyer/reach-v3")
    parser.add_argument("--episodes", type=int, default=8, help="episodes with images")
    parser.add_argument("--state-episodes", type=int, default=400,
                        help="state-only episodes (about 30 ms each: 40 would last under a second, most of it "
                             "the first and last calls)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--image-size", type=int, default=128)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--modes", nargs="+", default=["images", "state"], choices=["images", "state"])
    parser.add_argument("--repeats", type=int, default=2,
                        help="interleaved rounds of each side with images; the best is reported")
    parser.add_argument("--state-repeats", type=int, default=3,
                        help="the same, state-only (a round takes ~20 s)")
    args = parser.parse_args()
    import cluster

    cluster.connect(num_cpus=args.workers)
    started = time.time()
    result = {"benchmark": "evaluation", "env": args.env, "episodes": args.episodes,
              "state_episodes": args.state_episodes, "workers": args.workers,
              "image_size": args.image_size, "cores": len(os.sched_getaffinity(0)),
              "load_avg_before": os.getloadavg()}
    for mode in args.modes:
        result[mode] = measure(args.env, mode == "images", args)
    result["load_avg_after"] = os.getloadavg()
    result["wall_s"] = time.time() - started
    cluster.shutdown()
    result["goals"] = {f"{mode}: {what}": {"value": round(result[mode][key], 3), "met": result[mode][key] >= at_least}
                       for mode, what, key, at_least in GOALS if mode in result}
    print(json.dumps(result, indent=1))
    print(f"load average before {result['load_avg_before'][0]:.2f}, after {result['load_avg_after'][0]:.2f} "
          f"({result['cores']} cores)", file=sys.stderr)
    for name, goal in result["goals"].items():
        print(f"{'met    ' if goal['met'] else 'MISSED '} {name}: {goal['value']}", file=sys.stderr)


if __name__ == "__main__":
    main()

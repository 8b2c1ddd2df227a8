"""Re-rendering throughput: `farm render` on 1 and 2 Ray workers against a bare single-process loop.

    .venv/bin/python benchmarks/render.py [--env metaworld/sawyer/reach-v3] [--episodes 12]
        [--image-size 64] [--repeats 2] [--json FILE]

Prints one JSON object, every number measured in this run on this machine: episodes/s of the bare
loop (one process re-rendering the same episodes from their states: reset with the seed, restore
each state, observe every camera; env made beforehand) and of `render_dataset` with 1 and 2 workers
(a fresh pool per run, warmed on four other episodes first; HDF5 writing on the farm's side), the
best of `--repeats` interleaved rounds; their ratios; the physical bound = cores / CPU seconds per
episode of the bare loop; and, for scale, episodes/s of the bare generation loop with the same
cameras (expert + physics + render), to show what re-rendering costs next to generating with images.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import envs  # noqa: E402
from benchmarks.timing import emit  # noqa: E402
from generators.dataset import DatasetWriter, FarmDataset  # noqa: E402
from generators.experts import expert_for, rollout  # noqa: E402
from generators.render import plan_render, render_dataset  # noqa: E402
from generators.replay import rerender_steps  # noqa: E402
from generators.worker import generation_pool  # noqa: E402


def state_only_dataset(env_id: str, episodes: int, out: Path, seed: int = 0) -> Path:
    """`episodes` expert episodes, state-only, written by the real DatasetWriter (not timed)."""
    spec = envs.spec(env_id)
    config = envs.resolve_config(spec, {"render_images": False})
    writer = DatasetWriter(out, env_id=env_id, env_config=config, embodiment=spec.embodiment.to_json(),
                           instruction=spec.task.instruction, cameras=[], generator={"name": "benchmark"},
                           base_seed=seed, target_episodes=episodes, max_attempts=4 * episodes + 10,
                           keep_failed=True, episodes_per_shard=max(1, episodes // 4))
    env, expert = envs.make(env_id, **config), expert_for(env_id)
    try:
        while not writer.done:
            i = writer.next_attempt
            writer.add(i, rollout(env, expert, writer.seed_of(i))[0])
        writer.finish()
    finally:
        env.close()
    return out


def bare_render(dataset: Path, config: dict) -> dict:
    """One process re-rendering every episode of `dataset` (the env made and warmed beforehand)."""
    data = FarmDataset(dataset)
    episodes = [data.episode(i, images=False) for i in range(len(data))]
    env = envs.make(data.env_id, **config)
    try:
        list(rerender_steps(env, episodes[0].seed, episodes[0].sim_states[:2]))  # first render: lazy set-up
        wall, cpu = time.perf_counter(), time.process_time()
        for ep in episodes:
            list(rerender_steps(env, ep.seed, ep.sim_states))
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    finally:
        env.close()
    return {"episodes_per_s": len(episodes) / wall, "cpu_s_per_episode": cpu / len(episodes), "wall_s": wall}


def bare_generate(env_id: str, config: dict, episodes: int) -> dict:
    """The expert generating the same number of episodes with the same cameras, one process."""
    env, expert = envs.make(env_id, **config), expert_for(env_id)
    try:
        rollout(env, expert, 10_000)
        wall = time.perf_counter()
        for seed in range(episodes):
            rollout(env, expert, seed)
        wall = time.perf_counter() - wall
    finally:
        env.close()
    return {"episodes_per_s": episodes / wall}


def farm_render(source: Path, warm: Path, out: Path, workers: int, image_size: int,
                cameras: list[str]) -> dict:
    """`render_dataset` on a fresh pool of `workers`, warmed first on `warm` (each worker makes its
    env and renders once), so that only the measured run's workers are alive, as in `farm render`."""
    pool = generation_pool(workers)
    try:
        render_dataset(plan_render(warm, out.with_name(out.name + "-warm"), image_size=image_size,
                                   cameras=cameras), workers, progress=False, pool=pool)
        plan = plan_render(source, out, image_size=image_size, cameras=cameras)
        wall = time.perf_counter()
        summary = render_dataset(plan, workers, progress=False, pool=pool)
        wall = time.perf_counter() - wall
    finally:
        pool.close()
    return {"episodes_per_s": summary.episodes / wall, "wall_s": wall}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="metaworld/sawyer/reach-v3")
    parser.add_argument("--episodes", type=int, default=12, help="episodes per measurement")
    parser.add_argument("--image-size", type=int, default=64)
    parser.add_argument("--repeats", type=int, default=2, help="rounds; the best of each side is kept")
    parser.add_argument("--json", type=Path, help="also write the JSON here")
    args = parser.parse_args()

    import cluster

    spec = envs.spec(args.env)
    cameras = list(spec.embodiment.cameras)
    config = envs.resolve_config(spec, {"image_size": args.image_size, "cameras": cameras})
    cluster.connect(num_cpus=os.cpu_count() or 1)
    report = {"env": args.env, "episodes": args.episodes, "image_size": args.image_size, "cameras": cameras,
              "machine": {"cores": os.cpu_count(), "load_avg_at_start": os.getloadavg()}}
    best: dict[str, dict] = {}
    rounds: dict[str, list[float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        source = state_only_dataset(args.env, args.episodes, tmp / "source")
        warm = state_only_dataset(args.env, 4, tmp / "warm", seed=50_000)
        for r in range(args.repeats):
            runs = {"bare_render": bare_render(source, config),
                    "bare_generate_with_images": bare_generate(args.env, config, args.episodes)}
            for w in (1, 2):
                runs[f"farm_render_{w}_workers"] = farm_render(source, warm, tmp / f"out{w}-{r}", w,
                                                               args.image_size, cameras)
            for key, run in runs.items():
                rounds.setdefault(key, []).append(round(run["episodes_per_s"], 3))
                if key not in best or run["episodes_per_s"] > best[key]["episodes_per_s"]:
                    best[key] = run
    cluster.shutdown()
    bare = best["bare_render"]
    bound = (os.cpu_count() or 1) / bare["cpu_s_per_episode"]
    report.update(best)
    report["rounds_episodes_per_s"] = rounds
    report["bound_episodes_per_s"] = bound
    report["ratios"] = {
        "farm_1_vs_bare": best["farm_render_1_workers"]["episodes_per_s"] / bare["episodes_per_s"],
        "farm_2_vs_bare": best["farm_render_2_workers"]["episodes_per_s"] / bare["episodes_per_s"],
        "farm_2_vs_bound": best["farm_render_2_workers"]["episodes_per_s"] / bound,
        # > 1: re-rendering an episode is cheaper than generating it with images (no expert, no physics).
        "bare_render_vs_bare_generate_with_images": bare["episodes_per_s"]
        / best["bare_generate_with_images"]["episodes_per_s"],
    }
    report["machine"]["load_avg_at_end"] = os.getloadavg()
    emit(report, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

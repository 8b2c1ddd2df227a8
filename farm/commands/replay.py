"""`farm replay DIR`: an mp4 per episode and a filmstrip PNG of a dataset, from its stored images or
re-rendered from its simulator states (which also checks that the states reproduce the episode)."""
from __future__ import annotations

import sys
from pathlib import Path

NAME = "replay"
HELP = ("write an mp4 per episode and a filmstrip PNG of a dataset, from its images or re-rendered "
        "from its simulator states (checking they reproduce the recorded observations)")


def add_arguments(parser) -> None:
    parser.add_argument("directory", type=Path, help="one dataset directory (it holds manifest.json)")
    parser.add_argument("--episodes", type=int, nargs="+",
                        help="episode indices, in the dataset's order (default: 0 1 2, those that exist)")
    parser.add_argument("--out", type=Path, help="output directory (default: out/replay/<dataset dir name>)")
    parser.add_argument("--rerender", action="store_true",
                        help="render from the simulator states even where the dataset stored images")
    parser.add_argument("--image-size", type=int, help="re-render at this many pixels a side")
    parser.add_argument("--cameras", nargs="+", help="re-render these cameras of the embodiment")
    parser.add_argument("--fps", type=float, help="video frame rate (default: the embodiment's control rate)")


def run(args) -> int:
    from generators.dataset import MANIFEST, FarmDataset
    from generators.replay import STATE_ATOL, plan_replay, replay
    from generators.dataset.verify import find_datasets

    if not (args.directory / MANIFEST).exists():
        found = find_datasets(args.directory)  # names what is there, or says nothing is
        raise ValueError(f"{args.directory} holds {len(found)} datasets; name one, "
                         f"e.g. `farm replay {found[0]}`")
    if args.episodes is None:  # the default: as many of the first three as there are
        args.episodes = list(range(min(3, len(FarmDataset(args.directory))))) or [0]
    out = args.out or Path("out") / "replay" / args.directory.resolve().name
    plan = plan_replay(args.directory, args.episodes, out, rerender=args.rerender, image_size=args.image_size,
                       cameras=args.cameras, fps=args.fps)
    how = (f"re-rendering from simulator states ({', '.join(plan.config['cameras'])}, "
           f"{plan.config['image_size']} px)" if plan.rerender else "stored images")
    print(f"{plan.dataset.env_id}: {len(plan.episodes)} episode(s), {how}", file=sys.stderr)
    results = replay(plan)
    for r in results:
        verdict = "success" if r.success else "failure"
        line = f"episode {r.index} (seed {r.seed}, {verdict}, {r.steps} steps) -> {r.video}"
        if r.state_error is not None:
            line += f"; states reproduce obs/state to {r.state_error:.1e}"
            if r.pixel_error is not None:
                line += f", frames differ from the stored ones by {r.pixel_error:.2f}/255 on average"
        print(line)
    print(f"filmstrip: {out / 'filmstrip.png'}")
    bad = [r for r in results if not r.reproduced]
    for r in bad:
        print(f"MISMATCH episode {r.index}: from step {r.first_bad_step} its simulator states give "
              f"proprioception that differs from the recorded obs/state by up to {r.state_error:.3g} "
              f"(> {STATE_ATOL:g}); "
              "re-rendered frames do not show what was recorded. Check the env's set_sim_state (envs.check) "
              "and that this env's code matches the one that generated the dataset (manifest git_sha)",
              file=sys.stderr)
    return 1 if bad else 0

"""`farm preview`: a few steps in some envs, with every camera view saved as a picture."""
from __future__ import annotations

import json
from pathlib import Path

NAME = "preview"
HELP = "roll out a few random steps in each env and save a PNG of every camera (a contact sheet)"


def add_arguments(parser) -> None:
    parser.add_argument("envs", nargs="+", help="env ids or globs")
    parser.add_argument("--steps", type=int, default=10, help="random steps before the picture (default 10)")
    parser.add_argument("--image-size", type=int, default=128)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="out/preview", help="directory for the PNGs")


def run(args) -> int:
    import envs
    from envs.preview import contact_sheet, preview_env

    if args.steps < 0:
        raise ValueError(f"--steps must be >= 0, got {args.steps}")
    ids = envs.match(args.envs)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    for env_id in ids:
        result = preview_env(env_id, steps=args.steps, image_size=args.image_size, seed=args.seed, out=out)
        results.append(result)
        cams = ", ".join(result["images"])
        print(f"{env_id}: {result['steps']} steps, state[{result['state_dim']}], success={result['success']}, "
              f"{result['seconds']:.1f}s -> {cams}")
    sheet = contact_sheet([r for r in results], out / "contact_sheet.png")
    (out / "preview.json").write_text(json.dumps(results, indent=1))
    print(f"contact sheet: {sheet}")
    return 0

"""`farm new-embodiment SIM ROBOT`: start a new embodiment (env and expert) from the templates.

The env comes from envs/_template/template.py, its scripted expert from generators/experts/template.py,
both with the names filled in; the registry and the expert registry pick them up from where they land.
"""
from __future__ import annotations

import re
from pathlib import Path

NAME = "new-embodiment"
HELP = "copy the embodiment and expert templates to envs/ and generators/experts/ with the names filled in"

ROOT = Path(__file__).resolve().parents[2]
TEMPLATE = ROOT / "envs" / "_template" / "template.py"
EXPERT_TEMPLATE = ROOT / "generators" / "experts" / "template.py"
COVERING_TEST = "tests/test_embodiments.py"  # checks every family that has no test file of its own
_NAME_RE = re.compile(r"^[a-z][a-z0-9_-]*$")


def add_arguments(parser) -> None:
    parser.add_argument("sim", help="simulator family name, e.g. mujoco or mylab")
    parser.add_argument("robot", help="robot name, e.g. planar3")
    parser.add_argument("--out", default=None,
                        help="directory to write both files to (default: envs/ and generators/experts/)")
    parser.add_argument("--force", action="store_true", help="overwrite existing files")


def _names(sim: str, robot: str) -> tuple[str, str]:
    for what, value in (("sim", sim), ("robot", robot)):
        if not _NAME_RE.match(value) or "__" in value:
            raise ValueError(f"{what} {value!r}: use lower-case letters, digits, '-' or '_' (no '/' or '__')")
    if "_" in sim:  # as envs.spec.EmbodimentSpec refuses it, before any file is written
        raise ValueError(f"sim {sim!r}: no '_' (the HPT domain <sim>_<robot> ends the sim at its first '_'); "
                         f"use {sim.replace('_', '-')!r}")
    const = re.sub(r"\W", "_", robot).upper()
    camel = "".join(part.capitalize() for part in re.split(r"[-_]", robot))
    return const, camel


def scaffold(sim: str, robot: str) -> str:
    """The env template's source with the embodiment renamed to `sim/robot`."""
    const, camel = _names(sim, robot)
    text = TEMPLATE.read_text()
    text = text.replace('sim="template"', f'sim="{sim}"')
    text = text.replace('robot="planar2"', f'robot="{robot}"').replace('robot_model="planar2"', f'robot_model="{robot}"')
    text = text.replace("PLANAR2", const).replace("Planar2Env", f"{camel}Env")
    text = text.replace("`template/planar2/reach`", f"`{sim}/{robot}/reach`")
    return text


def scaffold_expert(sim: str, robot: str, env_module: str) -> str:
    """The expert template's source, covering `sim/robot/*`."""
    _, camel = _names(sim, robot)
    text = EXPERT_TEMPLATE.read_text()
    text = text.replace("`template/planar2/reach`", f"`{sim}/{robot}/reach`")
    text = text.replace("(envs/_template/template.py)", f"({env_module})")
    text = text.replace('"template/planar2/*"', f'"{sim}/{robot}/*"')
    text = text.replace("Planar2ReachExpert", f"{camel}ReachExpert")
    text = text.replace('"template-planar2-ik-pd"', f'"{sim}-{robot}-ik-pd"')
    return text


def run(args) -> int:
    module = f"{args.sim}_{args.robot}".replace("-", "_")
    if args.out:
        env_path, expert_path = Path(args.out) / f"{module}.py", Path(args.out) / f"{module}_expert.py"
    else:
        env_path, expert_path = TEMPLATE.parents[1] / f"{module}.py", EXPERT_TEMPLATE.parent / f"{module}.py"
    texts = {env_path: scaffold(args.sim, args.robot),
             expert_path: scaffold_expert(args.sim, args.robot, env_path.name)}
    existing = [str(p) for p in texts if p.exists()]
    if existing and not args.force:
        raise FileExistsError(f"{', '.join(existing)} exists; pass --force to overwrite")
    for path, text in texts.items():
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    env_id = f"{args.sim}/{args.robot}/reach"
    print(f"wrote {env_path}: registers {env_id}")
    print(f"wrote {expert_path}: its scripted expert (covers {args.sim}/{args.robot}/*)")
    if args.out:  # outside envs/ the registry imports them only when named
        print(f"import them: export PYTHONPATH={Path(args.out).resolve()} "
              f"FARM_ENV_MODULES={env_path.stem},{expert_path.stem}")
    print(f"next: edit the TODOs; `farm envs '{args.sim}/*'` lists it, `.venv/bin/python -m pytest -q "
          f"{COVERING_TEST} -k {args.sim}/{args.robot}/` runs envs.check and the expert on its envs"
          + ("" if args.out else f", and `{_write_docs()}` adds it to the docs"))
    return 0


def _write_docs() -> str:
    from envs.catalog import WRITE_COMMAND

    return WRITE_COMMAND

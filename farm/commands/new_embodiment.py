"""`farm new-embodiment SIM ROBOT`: start a new embodiment from envs/_template/template.py."""
from __future__ import annotations

import re
from pathlib import Path

NAME = "new-embodiment"
HELP = "copy the embodiment template to envs/<sim>_<robot>.py with the names filled in"

TEMPLATE = Path(__file__).resolve().parents[2] / "envs" / "_template" / "template.py"
_NAME_RE = re.compile(r"^[a-z][a-z0-9_-]*$")


def add_arguments(parser) -> None:
    parser.add_argument("sim", help="simulator family name, e.g. mujoco or mylab")
    parser.add_argument("robot", help="robot name, e.g. planar3")
    parser.add_argument("--out", default=None, help="directory to write to (default: the envs/ package)")
    parser.add_argument("--force", action="store_true", help="overwrite an existing file")


def scaffold(sim: str, robot: str) -> str:
    """The template's source with the embodiment renamed to `sim/robot`."""
    for what, value in (("sim", sim), ("robot", robot)):
        if not _NAME_RE.match(value) or "__" in value:
            raise ValueError(f"{what} {value!r}: use lower-case letters, digits, '-' or '_' (no '/' or '__')")
    const = re.sub(r"\W", "_", robot).upper()
    cls = "".join(part.capitalize() for part in re.split(r"[-_]", robot)) + "Env"
    text = TEMPLATE.read_text()
    text = text.replace('sim="template"', f'sim="{sim}"')
    text = text.replace('robot="planar2"', f'robot="{robot}"').replace('robot_model="planar2"', f'robot_model="{robot}"')
    text = text.replace("PLANAR2", const).replace("Planar2Env", cls)
    text = text.replace("`template/planar2/reach`", f"`{sim}/{robot}/reach`")
    return text


def run(args) -> int:
    out_dir = Path(args.out) if args.out else TEMPLATE.parents[1]
    module = f"{args.sim}_{args.robot}".replace("-", "_")
    path = out_dir / f"{module}.py"
    text = scaffold(args.sim, args.robot)
    if path.exists() and not args.force:
        raise FileExistsError(f"{path} exists; pass --force to overwrite")
    out_dir.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    print(f"wrote {path}: registers {args.sim}/{args.robot}/reach")
    print("next: edit the TODOs, then `farm envs` lists it and `pytest tests/test_envs_contract.py` checks it")
    return 0

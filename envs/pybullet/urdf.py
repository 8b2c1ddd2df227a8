"""The one URDF file PyBullet and pinocchio both load for an arm: found, mesh paths made absolute,
the project's gripper added where the arm has none."""
from __future__ import annotations

import hashlib
import os
import re
import tempfile
from importlib import metadata
from pathlib import Path
from string import Template

from envs.pybullet.arm_spec import ArmSpec

ASSETS = Path(__file__).resolve().parents[1] / "assets" / "pybullet"
GRIPPER_FRAGMENT = ASSETS / "parallel_gripper.urdf.xml"


def urdf_source(arm: ArmSpec) -> Path:
    """The arm's original URDF file, or FileNotFoundError saying which package provides it."""
    scheme, _, rest = arm.urdf.partition(":")
    if scheme == "pybullet_data" and rest:
        import pybullet_data

        path = Path(pybullet_data.getDataPath()) / rest
    elif scheme == "example-robot-data" and rest:
        path = _robot_data_share() / rest
    else:
        path = Path(arm.urdf)
    if not path.is_file():
        raise FileNotFoundError(f"arm {arm.name!r}: URDF {arm.urdf!r} not found at {path}; check the path "
                                "(example-robot-data URDFs need `pip install example-robot-data`)")
    return path


def _robot_data_share() -> Path:
    try:
        return Path(metadata.distribution("example-robot-data").locate_file("cmeel.prefix/share"))
    except metadata.PackageNotFoundError:
        raise FileNotFoundError("example-robot-data is not installed (pip install example-robot-data)") from None


def assembled_urdf(arm: ArmSpec) -> Path:
    """The arm's URDF with absolute mesh paths (and the added gripper), cached by content.

    PyBullet and pinocchio load this one file, so the IK model is exactly the simulated robot.
    """
    source = urdf_source(arm)
    text = _absolute_mesh_paths(source.read_text(), source.parent)
    if arm.gripper_mount:
        gripper = Template(GRIPPER_FRAGMENT.read_text()).substitute(
            parent=arm.gripper_mount,
            xyz=" ".join(map(str, arm.mount_xyz)),
            rpy=" ".join(map(str, arm.mount_rpy)),
        )
        end = text.rindex("</robot>")
        text = text[:end] + gripper + "\n" + text[end:]
    digest = hashlib.sha256(text.encode()).hexdigest()[:16]
    folder = Path(tempfile.gettempdir()) / "hpt_farm_pybullet"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{arm.name}-{digest}.urdf"
    if not path.exists():
        # Several workers may assemble the same arm at once: write aside, then rename atomically.
        tmp = folder / f".{path.name}.{os.getpid()}"
        tmp.write_text(text)
        os.replace(tmp, path)
    return path


def _absolute_mesh_paths(text: str, urdf_dir: Path) -> str:
    share = None

    def resolve(match: re.Match) -> str:
        nonlocal share
        name = match.group(2)
        if name.startswith("package://"):
            rest = name[len("package://"):]
            if (urdf_dir / rest).exists():  # pybullet_data style: package-relative to the URDF
                return f'{match.group(1)}"{urdf_dir / rest}"'
            share = share or _robot_data_share()
            return f'{match.group(1)}"{share / rest}"'
        if not os.path.isabs(name):
            return f'{match.group(1)}"{urdf_dir / name}"'
        return match.group(0)

    return re.sub(r'(filename=)"([^"]+)"', resolve, text)

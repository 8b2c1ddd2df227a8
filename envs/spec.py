"""Static descriptions of embodiments, tasks and registered environments.

Everything here is known without importing a simulator, so `farm envs` can list every environment
(and say which ones this machine can run) on a machine that has none of them installed.
"""
from __future__ import annotations

import importlib.util
import json
from dataclasses import dataclass, field
from typing import Any, Mapping

BASE_CONFIG: dict[str, Any] = {
    "image_size": 128,  # square camera frames, pixels per side
    "cameras": None,  # None: every camera of the embodiment; else a subset, in this order
    "render_images": True,  # False: state-only observations (cheap generation; replay renders later)
    "shadows": False,  # MuJoCo-family shadows dominate software render time; off unless asked
    "max_episode_steps": None,  # None: the task's own limit
    "terminate_on_success": True,  # end the episode at the first successful step
}


def domain_name(sim: str, robot: str) -> str:
    """The HPT domain of embodiment `<sim>/<robot>`: `<sim>_<robot>`, the name of its stems and head.

    It is one name per embodiment because a sim name holds no '_' (EmbodimentSpec refuses one): the
    first '_' of a domain ends the sim, so `a_b` + `c` and `a` + `b_c` cannot both exist.
    """
    return f"{sim}_{robot}"


@dataclass(frozen=True)
class EmbodimentSpec:
    """One robot in one simulator: it owns proprioception, action space and cameras.

    HPT gives each embodiment its own stem and head, named by `domain`.
    """

    sim: str
    robot: str
    state_names: tuple[str, ...]
    action_names: tuple[str, ...]
    action_space_kind: str  # e.g. "ee_delta_pose+gripper", "ee_delta_pos+gripper", "joint_delta"
    action_low: tuple[float, ...]
    action_high: tuple[float, ...]
    cameras: tuple[str, ...]
    control_hz: float
    robot_model: str = ""  # the physical robot model ("panda", "sawyer"); defaults to `robot`
    description: str = ""

    def __post_init__(self) -> None:
        for name in ("sim", "robot"):
            value = getattr(self, name)
            if not value or "/" in value or "__" in value:
                raise ValueError(f"embodiment {name} {value!r} must be non-empty without '/' or '__'")
        if "_" in self.sim:
            raise ValueError(f"embodiment sim {self.sim!r} must not contain '_': the HPT domain <sim>_<robot> "
                             f"ends the sim at its first '_'; use {self.sim.replace('_', '-')!r}")
        n = len(self.action_names)
        if len(self.action_low) != n or len(self.action_high) != n:
            raise ValueError(
                f"embodiment {self.name}: action_low/high need {n} entries (one per action name), "
                f"got {len(self.action_low)}/{len(self.action_high)}"
            )
        if any(lo >= hi for lo, hi in zip(self.action_low, self.action_high)):
            raise ValueError(f"embodiment {self.name}: every action_low must be < action_high")
        if not self.state_names:
            raise ValueError(f"embodiment {self.name}: state_names is empty")
        for names in (self.state_names, self.action_names, self.cameras):
            if len(set(names)) != len(names):
                raise ValueError(f"embodiment {self.name}: duplicate names in {names}")
        if not self.robot_model:
            object.__setattr__(self, "robot_model", self.robot)

    @property
    def name(self) -> str:
        """`<sim>/<robot>`."""
        return f"{self.sim}/{self.robot}"

    @property
    def domain(self) -> str:
        """HPT domain name (domain_name): `<sim>_<robot>`."""
        return domain_name(self.sim, self.robot)

    @property
    def state_dim(self) -> int:
        return len(self.state_names)

    @property
    def action_dim(self) -> int:
        return len(self.action_names)

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "domain": self.domain,
            "sim": self.sim,
            "robot": self.robot,
            "robot_model": self.robot_model,
            "state_names": list(self.state_names),
            "action_names": list(self.action_names),
            "action_space_kind": self.action_space_kind,
            "action_low": list(self.action_low),
            "action_high": list(self.action_high),
            "cameras": list(self.cameras),
            "control_hz": self.control_hz,
        }


@dataclass(frozen=True)
class TaskSpec:
    """One task an embodiment can do."""

    name: str
    instruction: str  # language instruction, returned as info["task"]
    max_episode_steps: int
    options: Mapping[str, Any] = field(default_factory=dict)  # family-specific, JSON-serialisable

    def __post_init__(self) -> None:
        if not self.name or "/" in self.name or "__" in self.name:
            raise ValueError(f"task name {self.name!r} must be non-empty without '/' or '__'")
        if self.max_episode_steps <= 0:
            raise ValueError(f"task {self.name}: max_episode_steps must be > 0")


@dataclass(frozen=True)
class EnvSpec:
    """A registered environment: `<sim>/<robot>/<task>`."""

    embodiment: EmbodimentSpec
    task: TaskSpec
    entry_point: type
    defaults: Mapping[str, Any]  # config defaults (BASE_CONFIG + family's), JSON-serialisable
    requires: tuple[str, ...]  # importable modules the simulator needs
    install_hint: str = ""

    @property
    def id(self) -> str:
        return f"{self.embodiment.name}/{self.task.name}"

    @property
    def sim(self) -> str:
        return self.embodiment.sim

    @property
    def robot(self) -> str:
        return self.embodiment.robot

    @property
    def state_names(self) -> tuple[str, ...]:
        return self.embodiment.state_names

    @property
    def action_names(self) -> tuple[str, ...]:
        return self.embodiment.action_names

    @property
    def action_space_kind(self) -> str:
        return self.embodiment.action_space_kind

    @property
    def dirname(self) -> str:
        """Directory name of this env's dataset: `<sim>__<robot>__<task>`."""
        return self.id.replace("/", "__")

    def missing_modules(self) -> list[str]:
        return [m for m in self.requires if importlib.util.find_spec(m) is None]

    @property
    def available(self) -> bool:
        return not self.missing_modules()

    def unavailable_reason(self) -> str | None:
        missing = self.missing_modules()
        if not missing:
            return None
        hint = self.install_hint or "pip install " + " ".join(missing)
        return f"{self.id} needs {', '.join(missing)}, which is not importable here; install it ({hint})"

    def to_json(self) -> dict[str, Any]:
        e = self.embodiment
        return {
            "id": self.id,
            "sim": e.sim,
            "robot": e.robot,
            "robot_model": e.robot_model,
            "description": e.description,
            "task": self.task.name,
            "state_dim": e.state_dim,
            "action_dim": e.action_dim,
            "action_kind": e.action_space_kind,
            "cameras": list(e.cameras),
            "available": self.available,
        }


def check_json_serialisable(what: str, value: Any) -> None:
    try:
        json.dumps(value)
    except TypeError as exc:
        raise ValueError(f"{what} must be JSON-serialisable: {exc}") from None

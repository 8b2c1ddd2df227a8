"""Generation plans: which envs, how many episodes each, with which env config, from flags or a recipe.

A recipe is YAML naming a mixture of env ids or globs, each with its episode count:

    name: smoke
    episodes: 2              # default for entries without their own count
    image_size: 64           # optional defaults for every entry: image_size, cameras, no_images,
    envs:                    #   max_attempts, keep_failed, action_noise, seed
      - env: metaworld/sawyer/reach-v3
      - env: robosuite/*/Lift
        episodes: 5
        config: {max_episode_steps: 200}   # env config overrides, checked like envs.make's

Everything is validated here, before any simulator or Ray starts: unknown ids or keys, numbers that
are not positive, envs without an expert or whose simulator is not installed are errors naming the
entry and the fix.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ENTRY_KEYS = {"env", "episodes", "config", "cameras", "image_size", "no_images", "max_attempts",
              "keep_failed", "action_noise"}
RECIPE_KEYS = {"name", "description", "episodes", "envs", "seed"} | (ENTRY_KEYS - {"env", "config"})


class RecipeError(ValueError):
    """A recipe or the generate flags ask for something that cannot run; the message says what to fix."""


@dataclass(frozen=True)
class GenerationSettings:
    """The knobs of one env's generation (from flags, recipe defaults or the recipe entry)."""

    episodes: int
    seed: int = 0
    max_attempts: int | None = None  # None: default_max_attempts(episodes)
    keep_failed: bool = False
    action_noise: float = 0.0
    image_size: int | None = None  # None: the env's default
    cameras: tuple[str, ...] | None = None
    no_images: bool = False
    config: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class EnvPlan:
    """One env's part of a generation run, fully resolved."""

    env_id: str
    config: dict[str, Any]  # resolved env config (envs.resolve_config), recorded in the manifest
    episodes: int
    max_attempts: int
    seed: int
    keep_failed: bool
    action_noise: float
    expert: dict[str, Any]  # {"name", "version", "action_noise"}, recorded in the manifest

    @property
    def cameras(self) -> list[str]:
        return list(self.config["cameras"] or []) if self.config["render_images"] else []


def default_max_attempts(episodes: int) -> int:
    """Enough attempts for an expert that succeeds a quarter of the time, plus slack for tiny runs."""
    return 4 * episodes + 10


def plan_envs(patterns: list[str], settings: GenerationSettings, where: str = "--env") -> list[EnvPlan]:
    """Plans for every env the ids/globs match, all with the same settings."""
    import envs

    _check_settings(settings, where)
    try:
        ids = envs.match(patterns)
    except KeyError as exc:
        raise RecipeError(f"{where}: {exc.args[0]}") from None
    return [_plan_one(env_id, settings, where) for env_id in ids]


def load_recipe(path: str | Path, overrides: dict[str, Any] | None = None) -> list[EnvPlan]:
    """Plans for every entry of the recipe at `path`; `overrides` (explicit flags) beat its values."""
    path = Path(path)
    raw = read_yaml_mapping(path)
    unknown = sorted(set(raw) - RECIPE_KEYS)
    if unknown:
        raise RecipeError(f"{path}: unknown key(s) {unknown}; known: {sorted(RECIPE_KEYS)}")
    entries = raw.get("envs")
    if not isinstance(entries, list) or not entries:
        raise RecipeError(f"{path}: needs a non-empty list `envs:` of entries like `- env: metaworld/sawyer/reach-v3`")
    defaults = {k: v for k, v in raw.items() if k not in ("name", "description", "envs")}
    overrides = {k: v for k, v in (overrides or {}).items() if v is not None}
    plans: list[EnvPlan] = []
    for i, entry in enumerate(entries):
        where = f"{path} entry {i + 1}"
        if isinstance(entry, str):
            entry = {"env": entry}
        if not isinstance(entry, dict) or "env" not in entry:
            raise RecipeError(f"{where}: each entry needs `env: <id or glob>`, got {entry!r}")
        bad = sorted(set(entry) - ENTRY_KEYS)
        if bad:
            raise RecipeError(f"{where} ({entry['env']}): unknown key(s) {bad}; known: {sorted(ENTRY_KEYS)}")
        merged = {**defaults, **{k: v for k, v in entry.items() if k != "env"}, **overrides}
        settings = _settings_from(merged, where)
        plans.extend(plan_envs([str(entry["env"])], settings, where=f"{where} ({entry['env']})"))
    _check_unique(plans, path)
    return plans


def read_yaml_mapping(path: Path, kind: str = "recipe", shipped: str = "recipes/ has the shipped ones",
                      shape: str = "a mapping with an `envs:` list",
                      error: type[ValueError] = RecipeError) -> dict[str, Any]:
    """The mapping a YAML recipe file holds, or an error naming the file: missing (FileNotFoundError), not
    YAML or not a mapping (`error`). `kind`, `shipped` and `shape` word the messages for each recipe format."""
    import yaml

    if not path.exists():
        raise FileNotFoundError(f"{kind} {path} does not exist ({shipped})")
    if not path.is_file():
        raise error(f"{kind} {path} is a directory, not a YAML file ({shipped})")
    try:
        raw = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise error(f"{path}: not valid YAML: {exc}") from None
    if not isinstance(raw, dict):
        raise error(f"{path}: a {kind} is {shape}, got {type(raw).__name__}")
    return raw


def _settings_from(values: dict[str, Any], where: str) -> GenerationSettings:
    if "episodes" not in values:
        raise RecipeError(f"{where}: no episode count; give `episodes:` (entry or recipe) or --episodes")
    cameras = values.get("cameras")
    if isinstance(cameras, str):
        cameras = [cameras]
    config = values.get("config") or {}
    if not isinstance(config, dict):
        raise RecipeError(f"{where}: `config` must be a mapping of env options, got {config!r}")
    return GenerationSettings(
        episodes=values["episodes"],
        seed=values.get("seed", 0),
        max_attempts=values.get("max_attempts"),
        keep_failed=values.get("keep_failed", False),
        action_noise=values.get("action_noise", 0.0),
        image_size=values.get("image_size"),
        cameras=tuple(cameras) if cameras else None,
        no_images=values.get("no_images", False),
        config=dict(config),
    )


def _positive_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value > 0


def _check_settings(s: GenerationSettings, where: str) -> None:
    if not _positive_int(s.episodes):
        raise RecipeError(f"{where}: episodes must be a positive integer, got {s.episodes!r}")
    if s.max_attempts is not None and (not _positive_int(s.max_attempts) or s.max_attempts < s.episodes):
        raise RecipeError(f"{where}: max_attempts must be an integer >= episodes ({s.episodes}), got {s.max_attempts!r}")
    if not isinstance(s.seed, int) or isinstance(s.seed, bool) or not 0 <= s.seed < 2**31 - 2**24:
        raise RecipeError(f"{where}: seed must be an integer in [0, 2**31 - 2**24), got {s.seed!r}")
    noise = s.action_noise
    if not isinstance(noise, (int, float)) or isinstance(noise, bool) or not (0 <= noise <= 1 and math.isfinite(noise)):
        raise RecipeError(f"{where}: action_noise must be a number in [0, 1] (a fraction of the action range), got {noise!r}")
    if not isinstance(s.keep_failed, bool) or not isinstance(s.no_images, bool):
        raise RecipeError(f"{where}: keep_failed and no_images must be true or false")


def _plan_one(env_id: str, s: GenerationSettings, where: str) -> EnvPlan:
    import envs
    from generators.experts.base import expert_factory

    spec = envs.spec(env_id)
    reason = spec.unavailable_reason()
    if reason:
        raise RecipeError(f"{where}: {reason}")
    try:
        factory = expert_factory(env_id)
    except KeyError as exc:
        raise RecipeError(f"{where}: {exc.args[0]}; drop {env_id!r} or add an expert in generators/experts/") from None
    overrides = dict(s.config)
    overrides["render_images"] = not s.no_images
    if s.image_size is not None:
        overrides["image_size"] = s.image_size
    if s.cameras is not None and not s.no_images:
        overrides["cameras"] = list(s.cameras)
    try:
        config = envs.resolve_config(spec, overrides)
    except ValueError as exc:
        raise RecipeError(f"{where}: {exc}") from None
    if config["render_images"] and config["cameras"] is None:
        config["cameras"] = list(spec.embodiment.cameras)  # explicit in the manifest: what was recorded
    expert = {"name": getattr(factory, "name", getattr(factory, "__name__", "expert")),
              "version": str(getattr(factory, "version", "1")), "action_noise": float(s.action_noise)}
    return EnvPlan(
        env_id=env_id, config=config, episodes=s.episodes,
        max_attempts=s.max_attempts or default_max_attempts(s.episodes), seed=s.seed,
        keep_failed=s.keep_failed, action_noise=float(s.action_noise), expert=expert,
    )


def _check_unique(plans: list[EnvPlan], path: Path) -> None:
    seen: set[str] = set()
    for p in plans:
        if p.env_id in seen:
            raise RecipeError(f"{path}: {p.env_id} is matched by two entries; give each env one entry")
        seen.add(p.env_id)

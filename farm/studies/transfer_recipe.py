"""The transfer study's recipe: loaded, scaled down for --quick, and checked before any work starts.

The format is documented in the header comment of recipes/transfer.yaml. Every error names the
recipe file, the key and the fix; environments are checked by the generation recipe's own loader
(generators.recipe), so a study accepts exactly the entries `farm generate --recipe` accepts.
"""
from __future__ import annotations

import copy
import tempfile
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from envs.seeds import EVALUATION_SEED_BASE, GENERATION_SEED_BASE
from generators.recipe import read_yaml_mapping

TOP_KEYS = {"name", "description", "workers", "image_size", "train", "pretrain", "heldout", "evaluation", "quick"}
SECTION_KEYS = {
    "pretrain": {"episodes", "steps", "scaling", "envs"},
    "heldout": {"embodiment", "tasks", "episodes", "steps", "cameras"},
    "evaluation": {"episodes", "max_steps"},
}
REQUIRED = {"pretrain": ("episodes", "steps", "envs"), "heldout": ("embodiment", "tasks", "episodes", "steps"),
            "evaluation": ("episodes",)}
# What `quick:` may change: sizes and budgets, never which envs or embodiment the study is about.
QUICK_FIXED = {"pretrain": {"envs"}, "heldout": {"embodiment", "tasks"}}
# TrainConfig fields a recipe sets for every run; the study itself decides data, out, steps and the variant.
STUDY_OWNED_TRAIN_FIELDS = {"data", "out", "steps", "init", "freeze_trunk", "no_trunk", "resume", "progress",
                            "val_every", "save_every", "extra"}


class StudyRecipeError(ValueError):
    """A transfer recipe asks for something that cannot run; the message names the key and the fix."""


@dataclass(frozen=True)
class TransferRecipe:
    """A validated transfer recipe (after the --quick scale-down, if asked for)."""

    path: str
    name: str
    quick: bool
    workers: int
    image_size: int
    train: dict[str, Any]  # TrainConfig fields shared by every training run
    pretrain_episodes: int
    pretrain_steps: int
    scaling: list[int]  # numbers of pre-training datasets of the extra (smaller) pre-training runs
    pretrain_entries: list[dict[str, Any]]  # generation recipe entries
    heldout_embodiment: str  # <sim>/<robot>
    heldout_tasks: list[str]
    heldout_episodes: int
    heldout_steps: int
    heldout_cameras: list[str] | None
    eval_episodes: int
    eval_max_steps: int | None
    generation_seed: int = GENERATION_SEED_BASE
    evaluation_seed: int = EVALUATION_SEED_BASE
    raw: dict[str, Any] = field(default_factory=dict, compare=False)

    @property
    def heldout_env_ids(self) -> list[str]:
        return [f"{self.heldout_embodiment}/{t}" for t in self.heldout_tasks]

    def generation_recipe(self) -> dict[str, Any]:
        """The `farm generate --recipe` mapping of every dataset the study needs, pre-training ones first."""
        entries = [{"episodes": self.pretrain_episodes, **e} for e in self.pretrain_entries]
        for env_id in self.heldout_env_ids:
            entry: dict[str, Any] = {"env": env_id, "episodes": self.heldout_episodes}
            if self.heldout_cameras:
                entry["cameras"] = list(self.heldout_cameras)
            entries.append(entry)
        return {"name": f"{self.name}-data", "seed": self.generation_seed, "image_size": self.image_size,
                "envs": entries}

    def identity(self) -> dict[str, Any]:
        """What the outputs of a study directory depend on (the worker count does not change them)."""
        return {k: v for k, v in self.raw.items() if k not in ("workers", "description", "quick")} | {
            "quick": self.quick, "generation_seed": self.generation_seed, "evaluation_seed": self.evaluation_seed}


def load_transfer_recipe(path: str | Path, quick: bool = False) -> TransferRecipe:
    """Read, scale down (quick) and validate the recipe at `path`; environments are checked too."""
    path = Path(path)
    raw = read_yaml_mapping(path, "study recipe", "recipes/transfer.yaml is the shipped one",
                            "a mapping (see recipes/transfer.yaml)", StudyRecipeError)
    _check_keys(raw, TOP_KEYS, path, "")
    for section, keys in SECTION_KEYS.items():
        if not isinstance(raw.get(section), dict):
            raise StudyRecipeError(f"{path}: needs a mapping `{section}:` with {', '.join(REQUIRED[section])}")
        _check_keys(raw[section], keys, path, f"{section}.")
    if quick:
        raw = _scaled_down(raw, path)
    recipe = _build(raw, path, quick)
    plan_datasets(recipe)  # every env, expert and option is checked here, before any work
    return recipe


def plan_datasets(recipe: TransferRecipe):
    """(pre-training plans, held-out plans): generators.recipe EnvPlans of the study's datasets."""
    import yaml

    from generators.recipe import RecipeError, load_recipe

    _check_heldout_not_pretrained(recipe)
    with tempfile.TemporaryDirectory() as tmp:
        generation = Path(tmp) / "generate.yaml"
        generation.write_text(yaml.safe_dump(recipe.generation_recipe(), sort_keys=False))
        try:
            plans = load_recipe(generation)
        except RecipeError as exc:
            message = str(exc).replace(str(generation), f"{recipe.path} (pretrain.envs or heldout)")
            raise StudyRecipeError(message) from None
    heldout = plans[-len(recipe.heldout_env_ids):]
    pretrain = plans[:-len(recipe.heldout_env_ids)]
    bad = [k for k in recipe.scaling if not 1 <= k < len(pretrain)]
    if bad:
        raise StudyRecipeError(f"{recipe.path}: pretrain.scaling {bad}: each must be a number of pre-training "
                               f"datasets from 1 to {len(pretrain) - 1} (the full run on all {len(pretrain)} is always made)")
    return pretrain, heldout


def _check_heldout_not_pretrained(recipe: TransferRecipe) -> None:
    import envs

    for entry in recipe.pretrain_entries:
        try:
            ids = envs.match([str(entry.get("env"))])
        except KeyError:
            continue  # the generation recipe's loader names the unknown id
        for env_id in ids:
            if _embodiment(env_id) == recipe.heldout_embodiment:
                raise StudyRecipeError(
                    f"{recipe.path}: pretrain.envs entry {entry.get('env')!r} matches {env_id}, an env of the held-out "
                    f"embodiment {recipe.heldout_embodiment}; drop it (the held-out embodiment is never pre-trained on)")


def _embodiment(env_id: str) -> str:
    return env_id.rsplit("/", 1)[0]




def _check_keys(mapping: dict[str, Any], known: set[str], path: Path, prefix: str) -> None:
    unknown = sorted(set(mapping) - known)
    if unknown:
        raise StudyRecipeError(f"{path}: unknown key(s) {[prefix + k for k in unknown]}; "
                               f"known: {sorted(prefix + k for k in known)}")


def _scaled_down(raw: dict[str, Any], path: Path) -> dict[str, Any]:
    quick = raw.get("quick")
    if not isinstance(quick, dict):
        raise StudyRecipeError(f"{path}: --quick needs a mapping `quick:` of the values to scale down "
                               "(e.g. quick: {pretrain: {episodes: 4, steps: 200}})")
    _check_keys(quick, TOP_KEYS - {"name", "description", "quick"}, path, "quick.")
    merged = copy.deepcopy(raw)
    for key, value in quick.items():
        if key in SECTION_KEYS or key == "train":
            if not isinstance(value, dict):
                raise StudyRecipeError(f"{path}: quick.{key} must be a mapping, got {value!r}")
            known = SECTION_KEYS.get(key, set(value)) - QUICK_FIXED.get(key, set())
            _check_keys(value, known, path, f"quick.{key}.")
            merged[key] = {**(merged.get(key) or {}), **value}
        else:
            merged[key] = value
    return merged


def _positive_int(raw: dict[str, Any], key: str, path: Path, where: str, default: Any = None) -> int:
    value = raw.get(key, default)
    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        raise StudyRecipeError(f"{path}: {where}{key} must be a positive integer, got {value!r}")
    return value


def _build(raw: dict[str, Any], path: Path, quick: bool) -> TransferRecipe:
    for section, keys in REQUIRED.items():
        missing = [k for k in keys if k not in raw[section]]
        if missing:
            raise StudyRecipeError(f"{path}: {section} needs {', '.join(section + '.' + k for k in missing)}")
    pre, held, ev = raw["pretrain"], raw["heldout"], raw["evaluation"]
    entries = pre["envs"]
    if not isinstance(entries, list) or not entries:
        raise StudyRecipeError(f"{path}: pretrain.envs must be a non-empty list of entries like `- env: metaworld/sawyer/reach-v3`")
    entries = [{"env": e} if isinstance(e, str) else e for e in entries]
    scaling = pre.get("scaling") or []
    if not isinstance(scaling, list) or not all(isinstance(k, int) and not isinstance(k, bool) for k in scaling):
        raise StudyRecipeError(f"{path}: pretrain.scaling must be a list of dataset counts, e.g. [4], got {scaling!r}")
    tasks = held["tasks"]
    if not isinstance(tasks, list) or not tasks or not all(isinstance(t, str) for t in tasks):
        raise StudyRecipeError(f"{path}: heldout.tasks must be a non-empty list of task names, e.g. [pick-cube, place-cube]")
    embodiment = held["embodiment"]
    if not isinstance(embodiment, str) or embodiment.count("/") != 1:
        raise StudyRecipeError(f"{path}: heldout.embodiment must look like <sim>/<robot> (e.g. pybullet/ur5), got {embodiment!r}")
    cameras = held.get("cameras")
    if cameras is not None and (not isinstance(cameras, list) or not cameras):
        raise StudyRecipeError(f"{path}: heldout.cameras must be a non-empty list of camera names, got {cameras!r}")
    max_steps = ev.get("max_steps")
    if max_steps is not None:
        _positive_int(ev, "max_steps", path, "evaluation.")
    return TransferRecipe(
        path=str(path), name=str(raw.get("name") or path.stem), quick=quick,
        workers=_positive_int(raw, "workers", path, "", default=2),
        image_size=_positive_int(raw, "image_size", path, "", default=64),
        train=_train_settings(raw.get("train") or {}, path),
        pretrain_episodes=_positive_int(pre, "episodes", path, "pretrain."),
        pretrain_steps=_positive_int(pre, "steps", path, "pretrain."),
        scaling=sorted(set(scaling)), pretrain_entries=entries,
        heldout_embodiment=embodiment, heldout_tasks=list(tasks),
        heldout_episodes=_positive_int(held, "episodes", path, "heldout."),
        heldout_steps=_positive_int(held, "steps", path, "heldout."),
        heldout_cameras=list(cameras) if cameras else None,
        eval_episodes=_positive_int(ev, "episodes", path, "evaluation."), eval_max_steps=max_steps,
        raw=raw,
    )


def _train_settings(train: dict[str, Any], path: Path) -> dict[str, Any]:
    from hpt.train import TrainConfig

    if not isinstance(train, dict):
        raise StudyRecipeError(f"{path}: train must be a mapping of farm train settings, got {train!r}")
    allowed = {f.name for f in fields(TrainConfig)} - STUDY_OWNED_TRAIN_FIELDS
    _check_keys(train, allowed, path, "train.")
    return dict(train)

"""`farm study transfer`: the HPT paper's transfer experiment, from nothing to one report.

    plan -> generate -> pretrain -> transfer -> evaluate -> report

plan      reads and checks the recipe (recipes/transfer.yaml), writes <out>/plan.json and the
          generation recipe it implies (<out>/generate.yaml, runnable with `farm generate --recipe`)
generate  expert datasets of the pre-training envs and of the held-out embodiment's tasks, in one
          `generators.pipeline.generate` call on the study's one Ray (<out>/data/)
pretrain  HPT on the union of the pre-training datasets, and the same on the first k of them for each
          k of `pretrain.scaling` (<out>/pretrain/datasets-<k>/)
transfer  per held-out task, four runs with the same data, steps and seed (<out>/transfer/<task>/<variant>/):
          from scratch, no trunk, the pre-trained trunk frozen, the pre-trained trunk fine-tuned;
          the held-out embodiment's stem and head are new in every one of them
evaluate  all four on the same evaluation seeds, per task (<out>/eval/<task>/records.jsonl)
report    <out>/report.md, report.json, loss_curves.png, scaling.png

Each stage is done when its output is complete (a dataset's manifest status, a checkpoint at its
final step, a record for every planned episode), so a re-run skips what is done and an interrupted
one goes on where it stopped. Nothing here looks at evaluation scores before the report: every
setting comes from the recipe, and the validation losses come from held-out training episodes.
This module holds the stages; `farm.studies.transfer_run` runs them and the report in order.
"""
from __future__ import annotations

import json
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from farm.studies.transfer_recipe import TransferRecipe, load_transfer_recipe, plan_datasets

PLAN, GENERATION_RECIPE, STAGES = "plan.json", "generate.yaml", "stages.json"


class StudyError(RuntimeError):
    """A stage could not produce its output (the message names it); what was done is kept."""


@dataclass(frozen=True)
class Variant:
    """One way of training on the held-out embodiment's demonstrations."""

    key: str  # the checkpoint directory's name, hence the policy's name in the evaluation records
    label: str
    uses_pretrained: bool = False
    freeze_trunk: bool = False
    no_trunk: bool = False


SCRATCH = Variant("scratch", "From-Scratch")
VARIANTS = (
    SCRATCH,
    Variant("no-trunk", "No-Trunk", no_trunk=True),
    Variant("pretrained-frozen", "Pre-trained trunk, frozen", uses_pretrained=True, freeze_trunk=True),
    Variant("pretrained-finetuned", "Pre-trained trunk, fine-tuned", uses_pretrained=True),
)


@dataclass
class StageResult:
    name: str
    status: str  # "ran" or "skipped" (its output was complete already)
    seconds: float
    detail: dict[str, Any] = field(default_factory=dict)


@dataclass
class Study:
    """A planned study: the recipe, where everything goes, and the datasets it needs."""

    recipe: TransferRecipe
    out: Path
    pretrain_plans: list
    heldout_plans: list
    progress: bool = True

    def dataset_dir(self, env_id: str) -> Path:
        import envs

        return self.out / "data" / envs.spec(env_id).dirname

    @property
    def pretrain_dirs(self) -> list[str]:
        return [str(self.dataset_dir(p.env_id)) for p in self.pretrain_plans]

    @property
    def scaling_counts(self) -> list[int]:
        return sorted(set(self.recipe.scaling) | {len(self.pretrain_plans)})

    def pretrain_checkpoint(self, datasets: int | None = None) -> Path:
        return self.out / "pretrain" / f"datasets-{datasets or len(self.pretrain_plans)}"

    def transfer_checkpoint(self, task: str, variant: Variant) -> Path:
        return self.out / "transfer" / task / variant.key

    def eval_dir(self, task: str) -> Path:
        return self.out / "eval" / task

    def eval_seeds(self) -> list[int]:
        base = self.recipe.evaluation_seed
        return list(range(base, base + self.recipe.eval_episodes))


# ---- plan ----------------------------------------------------------------------------------------
def plan(recipe_path: str | Path, out: str | Path, *, quick: bool = False, workers: int | None = None,
         progress: bool = True) -> Study:
    """Check the recipe and `out` (a new study, or this same study to continue) before any work."""
    import yaml

    recipe = load_transfer_recipe(recipe_path, quick=quick)
    if workers is not None:
        if workers < 1:
            raise ValueError(f"--workers must be >= 1, got {workers}")
        recipe = _with_workers(recipe, workers)
    out = Path(out)
    identity = recipe.identity()
    existing = out / PLAN
    if existing.is_file():
        before = json.loads(existing.read_text())
        if before != json.loads(json.dumps(identity)):
            changed = sorted(k for k in set(before) | set(identity) if before.get(k) != json.loads(json.dumps(identity.get(k))))
            raise ValueError(f"--out {out} holds a study made with other settings ({', '.join(changed)} differ); "
                             "choose another --out, or delete it to start over")
    pretrain_plans, heldout_plans = plan_datasets(recipe)
    out.mkdir(parents=True, exist_ok=True)
    existing.write_text(json.dumps(identity, indent=1))
    (out / GENERATION_RECIPE).write_text(
        f"# The datasets of the study in {out}: farm generate --recipe {out / GENERATION_RECIPE} --out {out / 'data'}\n"
        + yaml.safe_dump(recipe.generation_recipe(), sort_keys=False))
    return Study(recipe=recipe, out=out, pretrain_plans=pretrain_plans, heldout_plans=heldout_plans, progress=progress)


def _with_workers(recipe: TransferRecipe, workers: int) -> TransferRecipe:
    from dataclasses import replace

    return replace(recipe, workers=workers)


# ---- generate ------------------------------------------------------------------------------------
def generate(study: Study, ray: "LazyRay") -> StageResult:
    """Every dataset of the study, pre-training and held-out, in one generation run."""
    from generators.dataset import DatasetError, read_manifest
    from generators.pipeline import GenerationError
    from generators.pipeline import generate as generate_datasets

    plans = study.pretrain_plans + study.heldout_plans

    def complete(p) -> bool:
        try:
            return read_manifest(study.dataset_dir(p.env_id)).get("status") == "complete"
        except DatasetError:
            return False

    todo = [p for p in plans if not complete(p)]
    if not todo:
        return StageResult("generate", "skipped", 0.0, {"datasets": len(plans)})
    ray.ensure()
    say(f"generate: {sum(p.episodes for p in todo)} episodes over {len(todo)} env(s) into {study.out / 'data'}")
    try:
        summary = generate_datasets(plans, study.out / "data", workers=study.recipe.workers, progress=study.progress)
    except GenerationError as exc:
        raise StudyError(f"generate: {exc}") from None
    short = {e: m for e, m in summary.manifests.items() if m["status"] != "complete"}
    if short:
        env_id, m = next(iter(short.items()))
        raise StudyError(f"generate: {len(short)} dataset(s) not complete, e.g. {env_id}: {m['status']} "
                         f"({m.get('status_reason', 'see its manifest.json')}); re-run the same command to continue")
    return StageResult("generate", "ran", 0.0, {"datasets": len(plans), "generated": len(todo),
                                                "episodes_run": summary.episodes_run})


# ---- pretrain and transfer -----------------------------------------------------------------------
def pretrain(study: Study, ray: "LazyRay") -> StageResult:
    """HPT on all the pre-training datasets, and on the first k of them for each scaling point."""
    ran = [train_once(study, study.pretrain_dirs[:k], study.pretrain_checkpoint(k), study.recipe.pretrain_steps)
           for k in study.scaling_counts]
    return StageResult("pretrain", "ran" if any(ran) else "skipped", 0.0,
                       {"runs": len(ran), "trained": sum(ran), "steps": study.recipe.pretrain_steps})


def transfer(study: Study, ray: "LazyRay") -> StageResult:
    """The four variants on each held-out task: same demonstrations, steps and seed."""
    ran = []
    for plan_ in study.heldout_plans:
        task = plan_.env_id.rsplit("/", 1)[1]
        for v in VARIANTS:
            ran.append(train_once(
                study, [str(study.dataset_dir(plan_.env_id))], study.transfer_checkpoint(task, v),
                study.recipe.heldout_steps, init=str(study.pretrain_checkpoint()) if v.uses_pretrained else None,
                freeze_trunk=v.freeze_trunk, no_trunk=v.no_trunk))
    return StageResult("transfer", "ran" if any(ran) else "skipped", 0.0,
                       {"runs": len(ran), "trained": sum(ran), "steps": study.recipe.heldout_steps})


def train_once(study: Study, data: list[str], out: Path, steps: int, **variant: Any) -> bool:
    """Train `out` to `steps` unless it is there already (resuming a run that stopped); True if it trained."""
    from hpt.train import METRICS, TrainConfig, train

    done_steps = checkpoint_step(out)
    if done_steps is not None and done_steps >= steps:
        return False
    resume = done_steps is not None
    _drop_metrics_after(out / METRICS, done_steps or 0)
    if resume:
        variant["init"] = None  # the checkpoint itself holds the pre-trained weights now
    # A checkpoint every quarter of the run (at least 50 steps apart: each save also draws the loss curve)
    # bounds what an interruption loses; ten validations draw the curves of the report.
    cfg = TrainConfig(data=data, out=str(out), steps=steps, val_every=max(1, steps // 10),
                      save_every=max(50, steps // 4), resume=resume, progress=study.progress,
                      **study.recipe.train, **variant)
    say(f"train {out} ({len(data)} dataset(s), {steps} steps{', resuming at ' + str(done_steps) if resume else ''})")
    train(cfg)
    return True


def checkpoint_step(directory: Path) -> int | None:
    """The step a checkpoint directory was saved at (None: no complete checkpoint there)."""
    from hpt.checkpoint import CONFIG, load_train_state

    if not (directory / CONFIG).is_file():
        return None
    state = load_train_state(directory)
    return int(state["step"]) if state is not None else None


def _drop_metrics_after(path: Path, step: int) -> None:
    """Steps logged after the last save are trained again on resume: keep each step's line once."""
    if not path.is_file():
        return
    kept = [line for line in path.read_text().splitlines() if line.strip() and json.loads(line)["step"] <= step]
    path.write_text("".join(line + "\n" for line in kept))


# ---- evaluate ------------------------------------------------------------------------------------
def evaluate(study: Study, ray: "LazyRay") -> StageResult:
    """Every variant of each task on the same evaluation seeds (the records make a re-run skip them)."""
    from evaluation.plan import EvalConfig
    from evaluation.scheduler import evaluate as evaluate_policies

    ran = 0
    for plan_ in study.heldout_plans:
        task = plan_.env_id.rsplit("/", 1)[1]
        if not missing_episodes(study, task, plan_.env_id):
            continue
        ray.ensure()
        config = EvalConfig(
            policies=[str(study.transfer_checkpoint(task, v)) for v in VARIANTS], envs=[plan_.env_id],
            episodes=study.recipe.eval_episodes, out=str(study.eval_dir(task)), workers=study.recipe.workers,
            base_seed=study.recipe.evaluation_seed, max_steps=study.recipe.eval_max_steps,
            image_size=study.recipe.image_size,
        )
        say(f"evaluate {plan_.env_id}: {len(VARIANTS)} policies x {config.episodes} seeds from {config.base_seed}")
        ran += evaluate_policies(config).ran
    return StageResult("evaluate", "ran" if ran else "skipped", 0.0, {"episodes_run": ran})


def missing_episodes(study: Study, task: str, env_id: str) -> int:
    """Planned (variant, seed) episodes of `task` without a record yet."""
    from evaluation.store import read_records

    directory = study.eval_dir(task)
    have = {(r.policy, r.env, r.seed) for r in read_records(directory)} if (directory / "records.jsonl").is_file() else set()
    return sum((v.key, env_id, s) not in have for v in VARIANTS for s in study.eval_seeds())


# ---- bookkeeping ---------------------------------------------------------------------------------
class LazyRay:
    """One Ray for the whole study, connected when a stage first needs it (a finished study needs
    none); on exit it disconnects only what it connected."""

    def __init__(self, address: str | None, workers: int):
        self.address, self.workers, self.connected = address, workers, False

    def __enter__(self) -> "LazyRay":
        return self

    def ensure(self) -> None:
        import ray

        import cluster

        if self.connected or ray.is_initialized():
            return
        remote = self.address or os.environ.get("RAY_ADDRESS")
        cluster.connect(self.address, num_cpus=None if remote else max(self.workers, os.cpu_count() or 1))
        self.connected = True

    def __exit__(self, *exc) -> None:
        if self.connected:
            import cluster

            cluster.shutdown()


def say(message: str) -> None:
    print(f"farm study transfer: {message}", file=sys.stderr, flush=True)

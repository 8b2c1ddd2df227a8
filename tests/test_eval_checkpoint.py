"""Evaluating an HPT checkpoint from `farm train`: batched inference in a policy server, mismatch errors."""
import asyncio
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

import envs
import envs._template.template as template
from evaluation import EvalConfig, PolicyMismatch, build_plan, evaluate
from evaluation.policy_kinds.checkpoint import checkpoint_files
from evaluation.policy_server import PolicyServer
from evaluation.records import OK
from farm.cli import main as farm
from generators.dataset import DatasetWriter
from generators.experts.base import expert_for, rollout

ENV = "template/planar2/reach"
TINY = ["--num-blocks", "1", "--batch-size", "8", "--no-progress", "--threads", "1", "--action-horizon", "4",
        "--steps", "3", "--encoder", "cnn"]


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """A tiny image+state HPT policy trained for 3 steps on 2 template expert episodes."""
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("ckpt")
    spec = envs.spec(ENV)
    config = {"render_images": True, "image_size": 32, "max_episode_steps": 30, "cameras": ["top"]}
    env = envs.make(ENV, **config)
    expert = expert_for(ENV)
    writer = DatasetWriter(root / "data" / spec.dirname, env_id=ENV, env_config=config,
                           embodiment=spec.embodiment.to_json(), instruction=spec.task.instruction, cameras=["top"],
                           generator=expert.describe(), base_seed=0, target_episodes=2, max_attempts=2,
                           keep_failed=True)
    for i in range(2):
        writer.add(i, rollout(env, expert, writer.seed_of(i))[0])
    writer.finish()
    env.close()
    ckpt = root / "tiny-hpt"
    assert farm(["train", "--data", str(root / "data" / spec.dirname), "--out", str(ckpt), *TINY]) == 0
    return ckpt


def test_a_checkpoint_is_evaluated_with_batched_inference(ray_local, checkpoint, tmp_path):
    cfg = EvalConfig(policies=[str(checkpoint), "random"], envs=[ENV], out=str(tmp_path), episodes=3, workers=2,
                     max_steps=15, videos=1, env_modules=["envs._template.template"])
    summary = evaluate(cfg)
    mine = [r for r in summary.records if r.policy == "tiny-hpt"]
    assert len(mine) == 3 and all(r.status == OK and 1 <= r.length <= 15 for r in mine)
    assert summary.policy_batches["tiny-hpt"]["rows"] >= sum(r.length for r in mine)
    assert summary.policy_batches["tiny-hpt"]["mean_batch"] > 1.0  # two envs shared forward passes
    assert any(r.video and r.video.startswith("videos/tiny-hpt/") for r in mine)
    run = json.loads((tmp_path / "run.json").read_text())
    assert run["policies"]["tiny-hpt"]["kind"] == "checkpoint" and len(run["policies"]["tiny-hpt"]["sha256"]) == 64
    assert evaluate(cfg).ran == 0  # resume


def test_the_policy_server_batches_every_active_env_into_one_forward_pass(checkpoint):
    files = {f.name: f.read_bytes() for f in checkpoint_files(checkpoint)}
    server = PolicyServer(files, device="cpu", max_wait_s=5.0)
    env = envs.make(ENV, image_size=32, cameras=["top"])
    obs = [env.reset(seed=s)[0] for s in (0, 1, 2)]
    env.close()
    domain = "template_planar2"

    async def episode_step():
        for slot in (0, 1, 2):
            await server.begin(slot, domain)
        actions = await asyncio.gather(*(server.act(slot, domain, obs[slot]) for slot in (0, 1, 2)))
        await server.end(2, domain)
        # With slot 2 gone, two requests make a full batch: no waiting for the 5 s timeout.
        loop = asyncio.get_running_loop()
        start = loop.time()
        await asyncio.gather(server.act(0, domain, obs[0]), server.act(1, domain, obs[1]))
        return actions, loop.time() - start

    actions, waited = asyncio.run(episode_step())
    assert [a.shape for a in actions] == [(2,)] * 3 and all(np.all(np.isfinite(a)) for a in actions)
    stats = asyncio.run(server.stats())
    assert stats["batches"] == 2 and stats["rows"] == 5 and waited < 2.0


def test_checkpoint_mismatches_fail_before_any_rollout(checkpoint, tmp_path, clean_registry):
    def plan(env_id):
        return build_plan(EvalConfig(policies=[str(checkpoint)], envs=[env_id], out=str(tmp_path), episodes=1))

    other = replace(template.PLANAR2, sim="mismatch")
    envs.register(other, template.TASKS, requires=("mujoco",))(template.Planar2Env)
    with pytest.raises(PolicyMismatch, match=r"'tiny-hpt' has no stem/head for embodiment 'mismatch_planar2' "
                                             r"\(env mismatch/planar2/reach\); it was trained on \['template_planar2'\]"):
        plan("mismatch/planar2/reach")

    # Same embodiment name, another proprioception definition (as after a change to the env's state).
    fewer_states = replace(template.PLANAR2, state_names=template.PLANAR2.state_names[:4])
    envs.register(fewer_states, [template.TaskSpec("reach-4d", "reach", 50)], requires=("mujoco",))(
        template.Planar2Env)
    with pytest.raises(PolicyMismatch, match=r"expects state_dim=6 for template_planar2, env "
                                             r"template/planar2/reach-4d has state_dim=4"):
        plan("template/planar2/reach-4d")
    side_only = replace(template.PLANAR2, cameras=("side",))
    envs.register(side_only, [template.TaskSpec("reach-side", "reach", 50)], requires=("mujoco",))(
        template.Planar2Env)
    with pytest.raises(PolicyMismatch, match=r"uses camera\(s\) \['top'\] for template_planar2, "
                                             r"env template/planar2/reach-side has cameras \['side'\]"):
        plan("template/planar2/reach-side")
    assert not (Path(tmp_path) / "records.jsonl").exists()


def test_a_lock_left_by_a_killed_train_does_not_change_the_checkpoint_identity(checkpoint, tmp_path):
    import shutil

    from evaluation.policy_kinds.checkpoint import checkpoint_digest
    from generators.dataset.lock import LOCK_FILE

    copy = tmp_path / "ckpt"
    shutil.copytree(checkpoint, copy)
    before = checkpoint_digest(copy)
    (copy / LOCK_FILE).write_text("12345 farm train\n")  # what a SIGKILLed training leaves behind
    assert checkpoint_digest(copy) == before
    (copy / "normalizers.json").write_text((copy / "normalizers.json").read_text() + " ")
    assert checkpoint_digest(copy) != before

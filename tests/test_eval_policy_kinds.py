"""Policy kinds: the registry, and a Python entry point evaluated beside expert and random in one run."""
import json
import re
import sys

import pytest

import envs
import envs._template.template  # noqa: F401  (registers template/planar2/reach here)
from evaluation import EvalConfig, PolicyMismatch, build_plan, read_records
from evaluation.policies import PolicyKind, parse_policy, policy_kinds, register_policy
from evaluation.records import OK
from farm.cli import main as farm

ENV = "template/planar2/reach"
EXAMPLE = "evaluation.examples.batched_random:make_policy"


def test_an_entry_point_is_evaluated_beside_expert_and_random_on_paired_seeds(ray_local, tmp_path, monkeypatch,
                                                                                 capsys):
    monkeypatch.setenv("FARM_ENV_MODULES", "envs._template.template")
    out = tmp_path / "run"
    code = farm(["eval", "--policy", "expert", "--policy", "random", "--policy", EXAMPLE, "--env", ENV,
                 "--episodes", "4", "--workers", "2", "--max-steps", "30", "--out", str(out)])
    assert code == 0
    records = read_records(out)
    by_policy = {p: {r.seed: r for r in records if r.policy == p} for p in ("expert", "random", EXAMPLE)}
    assert {p: sorted(seeds) for p, seeds in by_policy.items()} == {p: list(range(1000000, 1000004))
                                                                     for p in by_policy}  # paired seeds
    assert all(r.status == OK for r in records)
    # The example draws the built-in random policy's actions, batched in a policy server: the same
    # episodes, seed for seed, prove each row's action reached its own env.
    outcome = lambda r: (r.success, r.length, round(r.episode_return, 9))  # noqa: E731
    assert {s: outcome(r) for s, r in by_policy[EXAMPLE].items()} == {s: outcome(r) for s, r in by_policy["random"].items()}
    assert all(r.success for r in by_policy["expert"].values())
    printed = capsys.readouterr().out
    assert f"| {EXAMPLE} | {ENV} |" in printed and "| expert | template/planar2/reach | 100.0 |" in printed
    pair = rf"\| ({re.escape(EXAMPLE)} \| random|random \| {re.escape(EXAMPLE)}) \| {ENV} \| 4 \|"
    assert re.search(pair, printed), printed  # one report: the paired comparison on the same 4 seeds
    run = json.loads((out / "run.json").read_text())
    assert run["policies"][EXAMPLE] == {"kind": "entry_point", "entry_point": EXAMPLE}


@pytest.fixture
def policy_module(tmp_path, monkeypatch):
    """Write `mylab_policy.py` with the given source, importable in this process (the driver)."""
    monkeypatch.syspath_prepend(str(tmp_path))

    def write(source: str) -> str:
        (tmp_path / "mylab_policy.py").write_text(source)
        sys.modules.pop("mylab_policy", None)
        return "mylab_policy:make"

    yield write
    sys.modules.pop("mylab_policy", None)


GOOD = """
import numpy as np
class P:
    cameras = {cameras!r}
    def reset(self, episodes): pass
    def act(self, obs, episodes): return np.zeros((len(episodes), 2), np.float32)
    {check}
def make(): return P()
"""


@pytest.mark.parametrize("source, message", [
    (None, r"cannot import 'nowhere\.mod'.*PYTHONPATH"),
    ("x = 1", r"module 'mylab_policy' has no callable 'make'"),
    ("class P:\n    def reset(self, e): pass\ndef make(): return P()", r"make\(\) returned a P without act\(\)"),
    (GOOD.format(cameras=["side"], check=""), r"reads camera\(s\) \['side'\], env template/planar2/reach has "
                                              r"cameras \['top'\]"),
    (GOOD.format(cameras=[], check="def check(self, spec): raise ValueError('no planar arms')"),
     r"'mylab_policy:make' cannot act in env template/planar2/reach: no planar arms"),
])
def test_a_bad_entry_point_is_refused_before_ray_starts(policy_module, tmp_path, capsys, source, message):
    target = "nowhere.mod:make" if source is None else policy_module(source)
    code = farm(["eval", "--policy", target, "--env", ENV, "--episodes", "1", "--out", str(tmp_path / "out")])
    assert code == 2
    err = capsys.readouterr().err
    assert re.search(message, err), err
    assert not (tmp_path / "out" / "run.json").exists()


def test_an_entry_point_reads_the_cameras_it_declares(policy_module, tmp_path):
    target = policy_module(GOOD.format(cameras=["top"], check=""))
    plan = build_plan(EvalConfig(policies=[target, "random"], envs=[ENV], out=str(tmp_path), episodes=1,
                                 image_size=24))
    configs = {t.policy: t.env_config for t in plan.tasks}
    assert (configs[target]["cameras"], configs[target]["render_images"], configs[target]["image_size"]) == (
        ["top"], True, 24)
    assert configs["random"]["render_images"] is False


def test_every_registered_kind_parses_its_own_form_and_nothing_else(policy_module, checkpoint_dir):
    entry = policy_module(GOOD.format(cameras=[], check=""))
    kinds = {k.name: k for k in policy_kinds()}
    examples = {"expert": "expert", "random": "random", "checkpoint": str(checkpoint_dir), "entry_point": entry}
    assert set(examples) <= set(kinds)
    for name, text in examples.items():
        assert parse_policy(text).kind == name
        claimed = [k.name for k in kinds.values() if k.name in examples and k.parse(text, None) is not None]
        assert claimed == [name]


def test_register_policy_refuses_a_kind_without_a_form_or_a_taken_name():
    with pytest.raises(TypeError, match="needs a non-empty string `form`"):
        register_policy(type("NoForm", (PolicyKind,), {"name": "no-form"}))
    with pytest.raises(ValueError, match="policy kind 'expert' is registered twice"):
        register_policy(type("Expert2", (PolicyKind,), {"name": "expert", "form": "'expert'"}))
    with pytest.raises(TypeError, match="takes a PolicyKind subclass"):
        register_policy(object)


def test_a_checkpoint_kind_mismatch_is_still_a_policy_mismatch(checkpoint_dir, tmp_path, clean_registry):
    from dataclasses import replace

    import envs._template.template as template

    other = replace(template.PLANAR2, sim="elsewhere")
    envs.register(other, template.TASKS, requires=("mujoco",))(template.Planar2Env)
    with pytest.raises(PolicyMismatch, match="has no stem/head for embodiment 'elsewhere_planar2'"):
        build_plan(EvalConfig(policies=[str(checkpoint_dir)], envs=["elsewhere/planar2/reach"], out=str(tmp_path),
                              episodes=1))


@pytest.fixture
def checkpoint_dir(untrained_template_checkpoint):
    return untrained_template_checkpoint

"""A dataset's manifest records the git SHA of the code that wrote it and whether that working tree had
uncommitted changes (then the SHA alone does not say which code it was)."""
import json
import subprocess

from repo_copy import copy_repo, run_in

WRITE_ONE_EPISODE = """
import sys
import envs, envs._template.template
from generators.dataset import DatasetWriter
from generators.experts import expert_for, rollout

env_id = "template/planar2/reach"
spec = envs.spec(env_id)
config = envs.resolve_config(spec, {"render_images": False})
writer = DatasetWriter(sys.argv[1], env_id=env_id, env_config=config, embodiment=spec.embodiment.to_json(),
                       instruction=spec.task.instruction, cameras=[], generator={"name": "t"}, base_seed=0,
                       target_episodes=1, max_attempts=5, episodes_per_shard=1)
env = envs.make(env_id, **config)
while not writer.done:
    i = writer.next_attempt
    writer.add(i, rollout(env, expert_for(env_id), writer.seed_of(i))[0])
writer.finish()
"""


def _git(repo, *args: str) -> str:
    return subprocess.run(["git", "-c", "user.name=farm", "-c", "user.email=farm@localhost", *args], cwd=repo,
                          capture_output=True, text=True, check=True).stdout.strip()


def _manifest(repo, out) -> dict:
    done = run_in(repo, "-c", WRITE_ONE_EPISODE, str(out))
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads((out / "manifest.json").read_text())


def test_manifest_records_the_sha_and_a_dirty_working_tree(tmp_path):
    repo = copy_repo(tmp_path / "repo")
    files = [str(p.relative_to(repo)) for p in repo.rglob("*") if p.is_file()]
    _git(repo, "init", "-q")
    _git(repo, "add", "--", *files)
    _git(repo, "commit", "-q", "-m", "copy")
    clean = _manifest(repo, tmp_path / "clean")
    assert clean["git_sha"] == _git(repo, "rev-parse", "HEAD") and clean["git_dirty"] is False
    template = repo / "envs" / "_template" / "template.py"
    template.write_text(template.read_text() + "\n# an uncommitted change\n")
    dirty = _manifest(repo, tmp_path / "dirty")
    assert dirty["git_sha"] == clean["git_sha"] and dirty["git_dirty"] is True

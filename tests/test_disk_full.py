"""A full disk stops generation at the first write that does not fit, with "no space left on <path>",
keeps everything committed, leaves no temporary shard behind, and the same command continues later.

The real thing runs on a small tmpfs (mounting one needs root: those tests are skipped otherwise);
a simulated write failure (the space reservation refused) runs everywhere.
"""
import errno
import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from generators.dataset import space
from generators.dataset import MANIFEST, DatasetWriter, DiskFullError, Episode, FarmDataset, sha256_file

ENV = "template/planar2/reach"
DIRNAME = "template__planar2__reach"


@pytest.fixture
def small_disk(tmp_path):
    """`mount(size)`: a tmpfs of `size` (e.g. "1m") at tmp_path/disk, remountable larger; unmounted after."""
    disk = tmp_path / "disk"
    disk.mkdir()
    mounted = []

    def mount(size, remount=False):
        options = f"remount,size={size}" if remount else f"size={size}"
        proc = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(disk)], capture_output=True,
                              text=True)
        if proc.returncode:
            pytest.skip(f"cannot mount a tmpfs here ({proc.stderr.strip() or proc.returncode}); the simulated "
                        "write failure test covers the same path")
        mounted.append(disk)
        return disk

    yield mount
    if mounted:
        subprocess.run(["umount", str(disk)], check=True)


def _episode(seed, steps=20, size=32):
    rng = np.random.default_rng(seed)  # random pixels: incompressible, so the disk fills predictably
    return Episode(seed=seed, success=True, states=rng.normal(size=(steps, 3)).astype(np.float32),
                   actions=rng.normal(size=(steps, 2)).astype(np.float32), rewards=np.zeros(steps, np.float32),
                   dones=np.eye(steps)[-1].astype(np.uint8), sim_states=rng.normal(size=(steps, 5)),
                   images={"cam": rng.integers(0, 255, (steps, size, size, 3), np.uint8)})


def _writer(directory, target=30, episodes_per_shard=4):
    return DatasetWriter(directory, env_id="toy/bot/t", env_config={"image_size": 32}, embodiment={"name": "toy/bot"},
                         instruction="x", cameras=["cam"], generator={"name": "test"}, base_seed=0,
                         target_episodes=target, max_attempts=target, episodes_per_shard=episodes_per_shard)


def _write_all(writer):
    while not writer.done:
        i = writer.next_attempt
        writer.add(i, _episode(writer.seed_of(i)))
    return writer.finish()


def _arrays(directory):
    return [(e.seed, e.states.tobytes(), e.images["cam"].tobytes()) for e in FarmDataset(directory).episodes()]


def _committed_shards_intact(directory):
    manifest = json.loads((directory / MANIFEST).read_text())
    assert all(sha256_file(directory / s["file"]) == s["sha256"] for s in manifest["shards"])
    assert not list(directory.glob("*.tmp"))
    return manifest


WRITE_UNTIL_FULL = textwrap.dedent("""
    import sys
    sys.path.insert(0, "tests")
    from test_disk_full import _write_all, _writer
    writer = _writer(sys.argv[1])
    try:
        _write_all(writer)
    except Exception as exc:
        writer.flush()  # what `farm generate` does on any error: commit what was written
        print(type(exc).__name__, exc)
""")


def test_a_full_tmpfs_stops_the_writer_cleanly_and_resume_completes(small_disk, tmp_path):
    disk = small_disk("1m")
    out = disk / "ds"
    proc = subprocess.run([sys.executable, "-c", WRITE_UNTIL_FULL, str(out)], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]  # no segfault, no abort
    assert proc.stdout.startswith(f"DiskFullError no space left on {out} "), proc.stdout
    assert "Traceback" not in proc.stderr  # and no error messages HDF5 ignored along the way
    manifest = _committed_shards_intact(out)
    assert 0 < manifest["counts"]["kept"] < 30
    small_disk("16m", remount=True)
    _write_all(_writer(out))
    _write_all(_writer(tmp_path / "reference"))
    assert _arrays(out) == _arrays(tmp_path / "reference")


def test_a_simulated_write_failure_gives_the_same_clean_stop(tmp_path, monkeypatch):
    reserve = os.posix_fallocate

    def a_disk_of_1500_kib(fd, offset, length):  # each shard file may grow to 1500 KiB
        if offset + length > 1500 * 2**10:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        reserve(fd, offset, length)

    monkeypatch.setattr(space.os, "posix_fallocate", a_disk_of_1500_kib)
    out = tmp_path / "ds"
    writer = _writer(out, episodes_per_shard=25)  # 25 episodes of 60 KiB do not fit
    with pytest.raises(DiskFullError, match=f"^no space left on {out} .No space left on device writing shard-0000"):
        _write_all(writer)
    writer.flush()  # what `farm generate` does on any error: keep what was written
    assert 0 < _committed_shards_intact(out)["counts"]["kept"] < 25
    monkeypatch.undo()
    _write_all(_writer(out, episodes_per_shard=25))
    _write_all(_writer(tmp_path / "reference", episodes_per_shard=25))
    assert _arrays(out) == _arrays(tmp_path / "reference")


def test_a_disk_without_room_for_one_episode_is_refused_before_ray_starts(small_disk, monkeypatch, capsys):
    from farm.cli import main

    import cluster
    import envs._template.template  # noqa: F401

    def no_ray(*args, **kwargs):
        raise AssertionError("Ray started")

    monkeypatch.setattr(cluster, "connect", no_ray)
    disk = small_disk("64k")
    code = main(["generate", "--env", ENV, "--episodes", "5", "--image-size", "64", "--workers", "1",
                 "--out", str(disk / "out"), "--no-progress"])
    assert code == 2
    assert f"farm generate: error: no space left on {disk / 'out'}: 0.1 MB free, one episode and its shard " \
           "needs at least" in capsys.readouterr().err


@pytest.mark.slow
def test_farm_generate_on_a_full_tmpfs_stops_keeps_and_resumes(small_disk, tmp_path):
    import envs
    import envs._template.template  # noqa: F401
    from generators.experts import expert_for, rollout

    disk = small_disk("3m")
    command = [sys.executable, "-m", "farm", "generate", "--env", ENV, "--episodes", "40", "--image-size", "64",
               "--workers", "1", "--out", str(disk), "--no-progress"]
    environment = {**os.environ, "FARM_ENV_MODULES": "envs._template.template"}
    full = subprocess.run(command, env=environment, capture_output=True, text=True, timeout=600)
    assert full.returncode == 2, full.stderr[-3000:]
    assert f"farm generate: error: no space left on {disk / DIRNAME} " in full.stderr
    assert "Traceback" not in full.stderr and "Segmentation" not in full.stderr
    kept = _committed_shards_intact(disk / DIRNAME)["counts"]["kept"]
    assert 0 < kept < 40
    small_disk("64m", remount=True)
    again = subprocess.run(command, env=environment, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-3000:]
    verify = subprocess.run([sys.executable, "-m", "farm", "verify", str(disk)], capture_output=True, text=True)
    assert verify.returncode == 0, verify.stdout
    env = envs.make(ENV, image_size=64)
    try:
        episodes = list(FarmDataset(disk / DIRNAME).episodes())
        assert len(episodes) == 40
        for ep in episodes:
            alone, _ = rollout(env, expert_for(ENV), ep.seed)
            assert ep.images["top"].tobytes() == alone.images["top"].tobytes()
            assert ep.states.tobytes() == alone.states.tobytes()
    finally:
        env.close()


WRITERS = {  # every other command that writes a directory, its arguments before --out
    "export-hpt-zarr": lambda data: ["export", data, "--format", "hpt-zarr"],
    "export-lerobot": lambda data: ["export", data, "--format", "lerobot"],
    "train": lambda data: ["train", "--data", data, "--encoder", "none", "--steps", "2", "--num-blocks", "1",
                           "--no-progress"],
}


@pytest.mark.parametrize("command", WRITERS)
def test_a_full_disk_is_one_clear_error_for_every_writing_command(command, small_disk, write_template_dataset,
                                                                  tmp_path, capsys):
    from farm.cli import main

    import envs._template.template  # noqa: F401

    data = write_template_dataset(tmp_path / DIRNAME, 3, 16, 3, ENV)
    disk = small_disk("8k")
    code = main([str(a) for a in WRITERS[command](data)] + ["--out", str(disk / "out")])
    err = capsys.readouterr().err
    assert code == 2, err
    assert f"error: no space left on {disk / 'out'}" in err and "Traceback" not in err

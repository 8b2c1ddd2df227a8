"""One output directory, one writer: the lock every writing command takes (generators.dataset.lock),
and two real `farm generate` processes started at once into one --out."""
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from generators.dataset import MANIFEST, FarmDataset
from generators.dataset.lock import LOCK_FILE, OutputLock, OutputLockedError

ENV = "template/planar2/reach"
DIRNAME = "template__planar2__reach"
HOLD = ("import sys, time; from generators.dataset.lock import OutputLock; "
        "OutputLock(sys.argv[1], 'farm generate').acquire(); print('locked', flush=True); time.sleep(600)")


@pytest.fixture
def holder():
    """`hold(directory)`: another process that holds the directory's lock until it is killed."""
    procs = []

    def hold(directory):
        proc = subprocess.Popen([sys.executable, "-c", HOLD, str(directory)], stdout=subprocess.PIPE, text=True)
        procs.append(proc)
        assert proc.stdout.readline().strip() == "locked"
        return proc

    yield hold
    for proc in procs:
        proc.kill()
        proc.wait()


def test_a_second_writer_is_refused_naming_the_directory_and_the_holder(holder, tmp_path):
    proc = holder(tmp_path / "out")
    with pytest.raises(OutputLockedError) as refused:
        OutputLock(tmp_path / "out", "farm train").acquire()
    assert str(refused.value).startswith(f"{tmp_path / 'out'} is in use by another `farm generate` (PID {proc.pid} ")


def test_the_lock_of_a_killed_process_is_free_at_once(holder, tmp_path):
    proc = holder(tmp_path / "out")
    os.kill(proc.pid, signal.SIGKILL)  # as `kill -9` would: no handler, no clean-up
    proc.wait()
    assert (tmp_path / "out" / LOCK_FILE).exists()  # the file stays behind, its lock does not
    with OutputLock(tmp_path / "out", "farm generate"):
        assert json.loads((tmp_path / "out" / LOCK_FILE).read_text())["pid"] == os.getpid()
    assert not (tmp_path / "out" / LOCK_FILE).exists() and (tmp_path / "out").is_dir()


def test_a_lock_leaves_no_directory_it_made_if_nothing_was_written(tmp_path):
    with OutputLock(tmp_path / "a" / "b", "farm eval"):
        pass
    assert not (tmp_path / "a" / "b").exists()
    with OutputLock(tmp_path / "a" / "b", "farm eval"):
        (tmp_path / "a" / "b" / "records.jsonl").write_text("")
    assert sorted(p.name for p in (tmp_path / "a" / "b").iterdir()) == ["records.jsonl"]


def test_a_file_where_the_directory_should_be_is_named(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(NotADirectoryError, match=f"{tmp_path / 'f'} is a file, not a directory"):
        OutputLock(tmp_path / "f", "farm export").acquire()
    with pytest.raises(NotADirectoryError, match=f"{tmp_path / 'f' / 'x'}: {tmp_path / 'f'} is a file"):
        OutputLock(tmp_path / "f" / "x", "farm export").acquire()


def test_generate_into_a_dataset_in_use_touches_nothing(holder, tmp_path, capsys):
    from farm.cli import main

    import envs._template.template  # noqa: F401

    dataset = tmp_path / DIRNAME
    proc = holder(dataset)
    (dataset / "shard-00000.hdf5.tmp").write_bytes(b"the other run's open shard")
    code = main(["generate", "--env", ENV, "--episodes", "2", "--no-images", "--workers", "1", "--out",
                 str(tmp_path), "--no-progress"])
    assert code == 2
    assert f"{dataset} is in use by another `farm generate` (PID {proc.pid} " in capsys.readouterr().err
    assert (dataset / "shard-00000.hdf5.tmp").read_bytes() == b"the other run's open shard"
    assert not (dataset / MANIFEST).exists()


def _generate(out):
    return subprocess.Popen([sys.executable, "-m", "farm", "generate", "--env", ENV, "--episodes", "20",
                             "--no-images", "--seed", "3", "--workers", "1", "--out", str(out), "--no-progress"],
                            env={**os.environ, "FARM_ENV_MODULES": "envs._template.template"},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.mark.slow
def test_two_generate_processes_into_one_out_one_refused_one_complete(tmp_path):
    import envs
    import envs._template.template  # noqa: F401
    from generators.experts import expert_for, rollout

    procs = [_generate(tmp_path), _generate(tmp_path)]  # started at once
    results = [(p.wait(timeout=600), *p.communicate()) for p in procs]
    codes = sorted(code for code, _, _ in results)
    assert codes == [0, 2], results
    refused = next(err for code, _, err in results if code == 2)
    winner = next(p for p, (code, _, _) in zip(procs, results) if code == 0)
    assert f"farm generate: error: {tmp_path / DIRNAME} is in use by another `farm generate` (PID {winner.pid} " \
        in refused
    assert "Traceback" not in refused
    verify = subprocess.run([sys.executable, "-m", "farm", "verify", str(tmp_path)], capture_output=True, text=True)
    assert verify.returncode == 0, verify.stdout
    episodes = list(FarmDataset(tmp_path / DIRNAME).episodes())
    assert len(episodes) == 20
    env = envs.make(ENV, render_images=False)
    try:
        for ep in episodes:  # every episode is the one a single run records for its seed
            alone, _ = rollout(env, expert_for(ENV), ep.seed)
            assert np.abs(ep.states).sum() > 0
            assert ep.states.tobytes() == alone.states.tobytes() and ep.actions.tobytes() == alone.actions.tobytes()
            assert ep.sim_states.tobytes() == alone.sim_states.tobytes()
    finally:
        env.close()


def test_an_hpt_zarr_export_keeps_the_lock_of_its_directory(write_template_dataset, tmp_path):
    from generators.dataset.export_zarr import export_hpt_zarr

    import envs._template.template  # noqa: F401

    data = write_template_dataset(tmp_path / DIRNAME, 2, 16, 1, ENV, render_images=False)
    target = tmp_path / "zarr"
    target.mkdir()
    (target / "left-by-an-earlier-export").write_text("x")
    with OutputLock(target, "farm export"):
        export_hpt_zarr(data, target)  # zarr's own mode "w" would delete everything there, the lock too
        assert (target / LOCK_FILE).exists() and not (target / "left-by-an-earlier-export").exists()
        with pytest.raises(OutputLockedError):
            OutputLock(target, "farm export").acquire()

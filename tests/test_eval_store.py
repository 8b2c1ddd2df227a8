import json

import pytest

from evaluation.records import OK, SIM_ERROR, EpisodeRecord
from evaluation.store import RECORDS, ResultsStore, StoreError, read_records

SETTINGS = {"base_seed": 0, "max_steps": None, "image_size": 32, "render_images": False, "env_options": {},
            "policies": {"expert": {"kind": "expert"}}}


def _record(seed, policy="expert", status=OK):
    return EpisodeRecord(policy=policy, env="template/planar2/reach", seed=seed, episode=seed, status=status,
                         success=True if status == OK else None, episode_return=-1.0, length=10,
                         wall_time_s=0.1, worker="w")


def test_records_are_never_duplicated(tmp_path):
    with ResultsStore(tmp_path, SETTINGS) as store:
        assert store.append(_record(0)) and store.append(_record(1))
        assert not store.append(_record(0))  # same key: skipped
    with ResultsStore(tmp_path, SETTINGS) as store:
        assert set(store.done) == {_record(0).key, _record(1).key}
        assert not store.append(_record(1)) and store.append(_record(2, status=SIM_ERROR))
    lines = (tmp_path / RECORDS).read_text().splitlines()
    assert len(lines) == 3 and len({(json.loads(x)["policy"], json.loads(x)["seed"]) for x in lines}) == 3
    assert [r.status for r in read_records(tmp_path)] == [OK, OK, SIM_ERROR]


def test_a_line_torn_by_a_crash_is_dropped_and_cut(tmp_path):
    with ResultsStore(tmp_path, SETTINGS) as store:
        store.append(_record(0))
    with (tmp_path / RECORDS).open("a") as f:
        f.write('{"policy": "expert", "env": "templ')  # the process died mid-write
    assert len(read_records(tmp_path)) == 1
    with ResultsStore(tmp_path, SETTINGS) as store:
        assert store.append(_record(1))
    assert [r.seed for r in read_records(tmp_path)] == [0, 1]


def test_a_corrupt_complete_line_is_an_error_naming_the_line(tmp_path):
    (tmp_path / RECORDS).write_text('{"policy": "expert"}\n')
    with pytest.raises(StoreError, match=r"records.jsonl:1: not an episode record"):
        read_records(tmp_path)


def test_a_second_writer_is_refused(tmp_path):
    with ResultsStore(tmp_path, SETTINGS):
        with pytest.raises(StoreError, match="in use by another"):
            ResultsStore(tmp_path, SETTINGS).__enter__()


def test_incompatible_settings_are_refused_before_anything_runs(tmp_path):
    with ResultsStore(tmp_path, SETTINGS) as store:
        store.append(_record(0))
    with pytest.raises(StoreError, match=r"max_steps=None, this run asks max_steps=50"):
        ResultsStore(tmp_path, {**SETTINGS, "max_steps": 50}).__enter__()
    ckpt = {**SETTINGS, "policies": {"ckpt": {"kind": "checkpoint", "sha256": "aa"}}}
    with ResultsStore(tmp_path, ckpt) as store:
        store.begin()  # a new policy joins the run once it has started
    other = {**SETTINGS, "policies": {"ckpt": {"kind": "checkpoint", "sha256": "bb"}}}
    with pytest.raises(StoreError, match="policy name 'ckpt' was"):
        ResultsStore(tmp_path, other).__enter__()


def test_records_that_finish_together_share_one_fsync_and_round_trip(tmp_path, monkeypatch):
    import os

    synced = []
    real_fsync = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (synced.append(fd), real_fsync(fd))[1])
    first = _record(3)
    first.retry_reasons.append("worker died (ActorDiedError)")
    with ResultsStore(tmp_path, SETTINGS) as store:
        store.append(_record(0))
        synced.clear()
        written = store.append_group([first, _record(4, status=SIM_ERROR), _record(3), _record(0)])
        assert [r.seed for r in written] == [3, 4] and len(synced) == 1  # duplicates dropped, one fsync
        assert store.append_group([]) == [] and len(synced) == 1
    back = {r.seed: r for r in read_records(tmp_path)}
    assert sorted(back) == [0, 3, 4] and back[3] == first and back[4].status == SIM_ERROR


def test_a_store_opened_for_a_run_that_never_started_writes_nothing(tmp_path):
    out = tmp_path / "run"
    with ResultsStore(out, SETTINGS):
        pass  # e.g. Ray could not be reached: the run never began
    assert not out.exists()
    with ResultsStore(out, {**SETTINGS, "base_seed": 5}) as store:  # so another seed is not refused
        assert store.append(_record(5))
    assert json.loads((out / "run.json").read_text())["base_seed"] == 5


def test_report_says_that_it_left_out_a_torn_last_line(tmp_path, capsys):
    from farm.cli import main

    with ResultsStore(tmp_path, SETTINGS) as store:
        store.append(_record(0))
        store.append(_record(1))
    assert main(["report", str(tmp_path)]) == 0
    assert "incomplete" not in capsys.readouterr().err
    with (tmp_path / RECORDS).open("a") as f:
        f.write('{"policy": "expert", "env": "templ')  # the process died mid-write
    assert main(["report", str(tmp_path)]) == 0
    captured = capsys.readouterr()
    assert f"warning: {tmp_path / RECORDS}:3: the last line is incomplete" in captured.err
    assert "Re-running the same `farm eval` command removes it" in captured.err
    assert "| expert | template/planar2/reach | 100.0 | 34.2-100.0 | 2 |" in captured.out  # the complete two

import json

import h5py
import numpy as np
import pytest

from generators.dataset import MANIFEST, DatasetError, DatasetWriter, Episode, FarmDataset


def _episode(seed, success=True, steps=4):
    rng = np.random.default_rng(seed)
    return Episode(
        seed=seed, success=success,
        states=rng.normal(size=(steps, 3)).astype(np.float32),
        actions=rng.normal(size=(steps, 2)).astype(np.float32),
        rewards=np.zeros(steps, np.float32), dones=np.eye(steps)[-1].astype(np.uint8),
        sim_states=rng.normal(size=(steps, 5)), images={"cam": rng.integers(0, 255, (steps, 8, 8, 3), np.uint8)},
    )


def _writer(d, **kw):
    args = dict(env_id="toy/bot/t", env_config={"image_size": 8}, embodiment={"name": "toy/bot"}, instruction="x",
                cameras=["cam"], generator={"name": "test", "version": 1}, base_seed=100, target_episodes=6,
                max_attempts=30, episodes_per_shard=2)
    args.update(kw)
    return DatasetWriter(d, **args)


def _run(w, stop_after=None, fail=lambda i: i % 3 == 2, order=None):
    i = w.next_attempt
    pending = []
    while not w.done:
        pending.append(i)
        i += 1
        if len(pending) == 3 or w.next_attempt + len(pending) >= w.manifest["max_attempts"]:
            for j in (order(pending) if order else pending):
                w.add(j, None if fail(j) else _episode(w.seed_of(j)))
            pending = []
        if stop_after is not None and w.kept >= stop_after:
            return None
    return w.finish()


def _arrays(d):
    return [(e.seed, e.states.tolist(), e.images["cam"].sum()) for e in FarmDataset(d).episodes()]


def test_out_of_order_results_give_the_same_dataset(tmp_path):
    _run(_writer(tmp_path / "a"))
    _run(_writer(tmp_path / "b"), order=lambda p: list(reversed(p)))
    assert _arrays(tmp_path / "a") == _arrays(tmp_path / "b")
    m = json.loads((tmp_path / "a" / MANIFEST).read_text())
    assert m["status"] == "complete" and m["counts"] == {"attempted": 8, "kept": 6, "failed": 2}


def test_resume_after_interruption_equals_uninterrupted(tmp_path):
    _run(_writer(tmp_path / "full"))
    _run(_writer(tmp_path / "cut"), stop_after=3)  # dies with one episode buffered, unflushed
    assert json.loads((tmp_path / "cut" / MANIFEST).read_text())["status"] == "in_progress"
    _run(_writer(tmp_path / "cut"))
    assert _arrays(tmp_path / "full") == _arrays(tmp_path / "cut")


def test_stats_come_from_the_committed_rows_and_equal_the_shards_read_back(tmp_path, monkeypatch):
    from generators.dataset import writer
    from generators.dataset import STATS, compute_stats

    read_back = []
    original = FarmDataset.state_actions

    def counted(self):
        read_back.append(self.directory.name)
        return original(self)

    monkeypatch.setattr(FarmDataset, "state_actions", counted)
    _run(_writer(tmp_path / "fresh"))
    assert read_back == []  # a fresh dataset's stats.json comes from the rows the writer committed
    stats = json.loads((tmp_path / "fresh" / STATS).read_text())
    assert stats == json.loads(json.dumps(compute_stats(original(FarmDataset(tmp_path / "fresh")))))
    assert stats["episodes"] == 6 and stats["samples"] == 24
    monkeypatch.setattr(writer, "STATS_ROWS_BYTES", 100)  # the rows of one episode: the rest is read back
    _run(_writer(tmp_path / "big"))
    monkeypatch.setattr(writer, "STATS_ROWS_BYTES", 16 * 2**20)
    _run(_writer(tmp_path / "cut"), stop_after=3)
    _run(_writer(tmp_path / "cut"))  # resumed: the first run's rows are on disk only
    assert read_back == ["big", "cut"]
    for name in ("big", "cut"):
        assert json.loads((tmp_path / name / STATS).read_text()) == stats


def test_corrupt_shard_is_regenerated_not_kept(tmp_path):
    _run(_writer(tmp_path / "d"))
    before = _arrays(tmp_path / "d")
    shard = tmp_path / "d" / "shard-00001.hdf5"
    shard.write_bytes(shard.read_bytes()[:100])  # truncated
    w = _writer(tmp_path / "d")
    assert w.repaired == ["shard-00001.hdf5", "shard-00002.hdf5"] and not w.done
    _run(w)
    assert _arrays(tmp_path / "d") == before
    with h5py.File(shard) as f:
        assert f["data"].attrs["total"] > 0


def test_changed_settings_refuse_to_mix(tmp_path):
    _run(_writer(tmp_path / "e"))
    with pytest.raises(DatasetError, match="base_seed"):
        _writer(tmp_path / "e", base_seed=7)


def test_max_attempts_marks_incomplete(tmp_path):
    m = _run(_writer(tmp_path / "f", max_attempts=4), fail=lambda i: i != 0)
    assert m["status"] == "incomplete" and "max-attempts" in m["status_reason"]


def _write_demo_high_level(data, k, ep):
    """The shard layout written with h5py's high-level calls only: the reference for the fast writer."""
    g = data.create_group(f"demo_{k}")
    g.attrs["num_samples"] = ep.num_samples
    g.attrs["seed"] = int(ep.seed)
    g.attrs["success"] = bool(ep.success)
    g.attrs["info"] = json.dumps(ep.info)
    obs = g.create_group("obs")
    obs.create_dataset("state", data=ep.states)
    for cam, frames in ep.images.items():
        obs.create_dataset(cam + "_image", data=frames, chunks=(1,) + frames.shape[1:], compression="lzf")
    g.create_dataset("actions", data=ep.actions)
    if ep.executed_actions is not None:
        g.create_dataset("executed_actions", data=ep.executed_actions)
    g.create_dataset("rewards", data=ep.rewards)
    g.create_dataset("dones", data=ep.dones)
    g.create_dataset("states", data=ep.sim_states)
    for name, source in obs.items():  # next_obs: obs a step later, the last repeated, mapped, not copied
        layout = h5py.VirtualLayout(shape=source.shape, dtype=source.dtype)
        rows = h5py.VirtualSource(".", source.name, shape=source.shape)
        layout[: len(source) - 1] = rows[1:]
        layout[len(source) - 1] = rows[len(source) - 1]
        g.require_group("next_obs").create_virtual_dataset(name, layout)


def test_shard_bytes_equal_h5py_high_level_writes(tmp_path):
    from generators.dataset.hdf5 import write_demo

    episodes = [_episode(s, success=s % 2 == 0, steps=3 + s) for s in range(4)]
    episodes[1].info = {"note": "caf\u00e9", "n": 3}
    episodes[2].executed_actions = episodes[2].actions + 0.5
    episodes[3].images = {}
    for name, write in (("fast", write_demo), ("reference", _write_demo_high_level)):
        with h5py.File(tmp_path / f"{name}.hdf5", "w") as f:
            data = f.create_group("data")
            for k, ep in enumerate(episodes):
                write(data, k, ep)
    assert (tmp_path / "fast.hdf5").read_bytes() == (tmp_path / "reference.hdf5").read_bytes()
    with h5py.File(tmp_path / "fast.hdf5", "r") as f:
        g = f["data/demo_1"]
        assert json.loads(g.attrs["info"]) == {"note": "caf\u00e9", "n": 3} and g.attrs["seed"] == 1
        assert g.attrs["success"] == False and g["obs/state"].dtype == np.float32  # noqa: E712
        np.testing.assert_array_equal(g["states"][()], episodes[1].sim_states)
        for key in ("state", "cam_image"):  # robomimic's next_obs: a step later, the last step repeated
            np.testing.assert_array_equal(g[f"next_obs/{key}"][:-1], g[f"obs/{key}"][1:])
            np.testing.assert_array_equal(g[f"next_obs/{key}"][-1], g[f"obs/{key}"][-1])

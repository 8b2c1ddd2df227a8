"""A demo group of a shard (`data/demo_<k>`) written and read: the robomimic-style HDF5 layout.

    demo_<k>/obs/state, obs/<camera>_image   what the env observed before step t, row t
    demo_<k>/next_obs/<key>                  obs/<key> one step later, the last step repeated, as
                                             robomimic's dataset_states_to_obs writes it (its training
                                             reads next_obs/<key> of every obs key it uses by default)
    demo_<k>/actions, rewards, dones, states (simulator state), executed_actions (when noise was added)
    mask/train, mask/valid                   robomimic's filter keys: the names of the demos of each split
"""
from __future__ import annotations

import json
from typing import Any

import h5py
import numpy as np

from generators.dataset.episode import Episode
from generators.dataset.layout import IMAGE_SUFFIX


def write_demo(data: h5py.Group, k: int, ep: Episode) -> None:
    """Write `ep` into `data` as the group demo_<k>."""
    g = _group(data.id, f"demo_{k}")
    _attr(g, "num_samples", ep.num_samples)
    _attr(g, "seed", int(ep.seed))
    _attr(g, "success", bool(ep.success))
    _attr(g, "info", json.dumps(ep.info))
    obs = _group(g, "obs")
    _dataset(obs, "state", np.asarray(ep.states, np.float32))
    for cam, frames in ep.images.items():
        frames = np.asarray(frames, np.uint8)
        h5py.Group(obs).create_dataset(cam + IMAGE_SUFFIX, data=frames, chunks=(1,) + frames.shape[1:],
                                       compression="lzf")
    _dataset(g, "actions", np.asarray(ep.actions, np.float32))
    if ep.executed_actions is not None:
        _dataset(g, "executed_actions", np.asarray(ep.executed_actions, np.float32))
    _dataset(g, "rewards", np.asarray(ep.rewards, np.float32))
    _dataset(g, "dones", np.asarray(ep.dones, np.uint8))
    _dataset(g, "states", np.asarray(ep.sim_states, np.float64))
    _next_obs(h5py.Group(g))


def _next_obs(demo: h5py.Group) -> None:
    """next_obs/<key> for every obs/<key>, as HDF5 virtual datasets over the rows of obs/<key> (same
    file, "."): the shifted copy robomimic reads costs no bytes of frames stored twice."""
    next_obs = demo.create_group("next_obs")
    for name, source in demo["obs"].items():
        t = source.shape[0]
        layout = h5py.VirtualLayout(shape=source.shape, dtype=source.dtype)
        rows = h5py.VirtualSource(".", source.name, shape=source.shape)
        if t > 1:
            layout[: t - 1] = rows[1:]
        layout[t - 1] = rows[t - 1]
        next_obs.create_virtual_dataset(name, layout)


# robomimic's split: demo_<k> is a validation demo when k % VALID_EVERY == VALID_EVERY - 1 (k counts the
# kept episodes of the whole dataset), so 10% of the demos, every tenth, whatever the sharding, and a
# dataset of fewer than ten demos has none (robomimic's split_train_val also rounds 10% down).
VALID_EVERY = 10


def split_of(k: int) -> str:
    """The filter key ("train" or "valid") of demo_<k>."""
    return "valid" if k % VALID_EVERY == VALID_EVERY - 1 else "train"


def write_masks(file: h5py.File, demos: list[int]) -> None:
    """mask/train and mask/valid of a shard holding demo_<k> for every k of `demos`, as robomimic's
    create_hdf5_filter_key writes them (fixed-length byte strings)."""
    for split in ("train", "valid"):
        names = [f"demo_{k}" for k in demos if split_of(k) == split]
        file.create_dataset(f"mask/{split}", data=np.array(names, dtype="S") if names else np.zeros(0, "S1"))


# An episode's groups, attributes and small datasets through h5py's low-level API, with the
# property lists h5py's high-level calls use (no timestamps, intermediate groups, ASCII names): the
# file is byte-for-byte what `create_group`/`attrs[...]`/`create_dataset` write (tests/test_dataset_writer.py
# checks), at a third of the cost, which the driver pays for every episode of a fast env.
def _property_lists():
    lcpl = h5py.h5p.create(h5py.h5p.LINK_CREATE)
    lcpl.set_create_intermediate_group(True)
    lcpl.set_char_encoding(h5py.h5t.CSET_ASCII)
    gcpl = h5py.h5p.create(h5py.h5p.GROUP_CREATE)
    gcpl.set_obj_track_times(False)
    dcpl = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
    dcpl.set_obj_track_times(False)
    return lcpl, gcpl, dcpl


_LCPL, _GCPL, _DCPL = _property_lists()
_STR = h5py.string_dtype("utf-8")
_TYPES: dict[np.dtype, tuple[Any, Any]] = {}


def _types(dtype: np.dtype) -> tuple[Any, Any]:
    """(file type, memory type) of `dtype`, as h5py makes them."""
    pair = _TYPES.get(dtype)
    if pair is None:
        pair = _TYPES[dtype] = (h5py.h5t.py_create(dtype, logical=True), h5py.h5t.py_create(dtype))
    return pair


def _group(parent, name: str):
    return h5py.h5g.create(parent, name.encode("ascii"), lcpl=_LCPL, gcpl=_GCPL)


def _dataset(parent, name: str, array: np.ndarray) -> None:
    array = np.ascontiguousarray(array)
    space = h5py.h5s.create_simple(array.shape)
    dset = h5py.h5d.create(parent, name.encode("ascii"), _types(array.dtype)[0], space, dcpl=_DCPL)
    dset.write(h5py.h5s.ALL, h5py.h5s.ALL, array)


def _attr(obj, name: str, value: Any) -> None:
    """A scalar attribute (a str becomes a variable-length UTF-8 string, as h5py stores it)."""
    data = np.array(value, dtype=_STR) if isinstance(value, str) else np.asarray(value)
    file_type, memory_type = _types(data.dtype)
    attr = h5py.h5a.create(obj, name.encode("ascii"), file_type, h5py.h5s.create_simple(()))
    try:
        attr.write(data, mtype=memory_type)
    finally:
        attr.close()


def read_array(group: h5py.Group, name: str) -> np.ndarray:
    """A whole dataset, through the low-level API (a fifth of `group[name][()]`'s cost)."""
    dset = h5py.h5d.open(group.id, name.encode("ascii"))
    out = np.empty(dset.shape, dset.dtype)
    dset.read(h5py.h5s.ALL, h5py.h5s.ALL, out)
    return out


def read_episode(group: h5py.Group, images: bool = True) -> Episode:
    obs = group["obs"]
    cams = {k[: -len(IMAGE_SUFFIX)]: obs[k][()] for k in obs if k.endswith(IMAGE_SUFFIX)} if images else {}
    return Episode(
        seed=int(group.attrs["seed"]),
        success=bool(group.attrs["success"]),
        states=obs["state"][()],
        actions=group["actions"][()],
        rewards=group["rewards"][()],
        dones=group["dones"][()],
        sim_states=group["states"][()],
        images=cams,
        executed_actions=group["executed_actions"][()] if "executed_actions" in group else None,
        info=json.loads(group.attrs.get("info", "{}")),
    )


def demo_keys(data: h5py.Group) -> list[str]:
    """`demo_<k>` keys in numeric order."""
    return sorted((k for k in data if k.startswith("demo_")), key=lambda k: int(k.split("_", 1)[1]))

"""Export a farm dataset in the official HPT code's zarr replay-buffer layout (zarr format 2).

    OUT/data/state         (N, S) float32   proprioception, every step of every episode back to back
    OUT/data/action        (N, A) float32   the expert's (clean) action label
    OUT/data/image         (N, V, H, W, 3) uint8, the V cameras in the manifest's order (when recorded)
    OUT/meta/episode_ends  (E,) int64       exclusive end index of each episode in data/*

HPT's `ReplayBuffer.copy_from_path(OUT)` reads this; root attributes name the env, embodiment,
cameras and instruction so the export stays self-describing.
"""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from generators.dataset.lock import LOCK_FILE
from generators.dataset.reader import FarmDataset

STEPS_PER_CHUNK = 4096  # rows of state/action per zarr chunk


def export_hpt_zarr(dataset_dir: str | Path, out: str | Path) -> Path:
    """Write the HPT zarr layout of one farm dataset to `out` (see the module docstring)."""
    import zarr

    ds = FarmDataset(dataset_dir)
    out = Path(out)
    emb, cams = ds.embodiment, ds.cameras
    size = ds.manifest["env_config"]["image_size"]
    _clear(out)
    root = zarr.open_group(str(out), mode="a", zarr_format=2)
    root.attrs.update({"env_id": ds.env_id, "domain": emb["domain"], "cameras": cams,
                       "instruction": ds.manifest["instruction"], "state_names": emb["state_names"],
                       "action_names": emb["action_names"], "source": str(ds.directory)})
    data, meta = root.create_group("data"), root.create_group("meta")
    arrays = {
        "state": data.create_array("state", shape=(0, len(emb["state_names"])), dtype="float32",
                                   chunks=(STEPS_PER_CHUNK, len(emb["state_names"]))),
        "action": data.create_array("action", shape=(0, len(emb["action_names"])), dtype="float32",
                                    chunks=(STEPS_PER_CHUNK, len(emb["action_names"]))),
    }
    if cams:
        arrays["image"] = data.create_array("image", shape=(0, len(cams), size, size, 3), dtype="uint8",
                                            chunks=(1, len(cams), size, size, 3))
    ends = []
    for ep in ds.episodes(images=bool(cams)):
        arrays["state"].append(np.asarray(ep.states, np.float32), axis=0)
        arrays["action"].append(np.asarray(ep.actions, np.float32), axis=0)
        if cams:
            arrays["image"].append(np.stack([ep.images[c] for c in cams], axis=1), axis=0)
        ends.append((ends[-1] if ends else 0) + ep.num_samples)
    meta.create_array("episode_ends", shape=(len(ends),), dtype="int64")[:] = np.asarray(ends, np.int64)
    return out


def _clear(out: Path) -> None:
    """Empty `out` of an earlier export, as zarr's mode "w" would, but keep the lock `farm export`
    holds there (mode "w" deletes it too, and a second export could then take the directory)."""
    if not out.is_dir():
        return
    for path in out.iterdir():
        if path.name == LOCK_FILE:
            continue
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        else:
            path.unlink()

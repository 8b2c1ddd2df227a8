"""The dataset format: what a farm dataset directory holds, and everything that writes, reads,
checks or exports one. Every part of the project may import it (`hpt` imports nothing else of
`generators`); it imports no simulator, no Ray and no torch, so `import generators.dataset` is cheap.

    <out>/<sim>__<robot>__<task>/
      manifest.json     env, config, generator, git SHA/dirty, seeds, shards {file, episodes, sha256}, counts
      stats.json        per-dim min/max/mean/std/q01/q99 of state and action (normalisation source)
      shard-00000.hdf5  data.attrs{total, env_args}; data/demo_<k>{obs/state, obs/<cam>_image,
                        actions, rewards, dones, states}, attrs{num_samples, seed, success}

Shards are written under a temporary name and renamed when complete; the manifest is replaced
atomically after each shard, so an interrupted run never leaves a partial file that looks complete.
Episode k of a run is attempt `base_seed + attempt_index`; results are committed in attempt order,
so a resumed run produces the same arrays as an uninterrupted one.

Modules, by job: episode (the in-memory Episode), hdf5 (a demo group written and read), shard (a
shard file being written), space (disk space reserved ahead of HDF5), manifest (manifest rules),
writer (DatasetWriter), reader (FarmDataset), stats (stats.json), verify (`farm verify`), lock (the
lock of an output directory), atomic (all-or-nothing file writes), video (mp4 and camera tiling),
export_lerobot and export_zarr (`farm export`; import them by module).
"""
from generators.dataset.atomic import write_json_atomic
from generators.dataset.episode import Episode
from generators.dataset.errors import DatasetError
from generators.dataset.hdf5 import demo_keys, read_episode
from generators.dataset.layout import FORMAT, FORMAT_VERSION, IMAGE_SUFFIX, MANIFEST, SHARD_PATTERN, STATS
from generators.dataset.lock import LOCK_FILE, OutputLock, OutputLockedError, lock_outputs, make_output_directory
from generators.dataset.manifest import (
    clear_unfinished,
    code_version,
    git_dirty,
    git_sha,
    new_manifest,
    read_json_file,
    read_manifest,
    recount,
    save_manifest,
    sha256_file,
    utc_now,
    verified_shards,
)
from generators.dataset.reader import FarmDataset
from generators.dataset.shard import ShardFile, shard_env_args
from generators.dataset.space import (
    NO_SPACE_ERRNOS,
    RESERVE_BYTES,
    DiskFullError,
    check_free_space,
    episode_bytes,
    free_bytes,
    no_space_error,
)
from generators.dataset.stats import compute_stats
from generators.dataset.verify import DatasetReport, episode_problems, find_datasets, verify_dataset, verify_tree
from generators.dataset.writer import STATS_ROWS_BYTES, DatasetWriter

__all__ = [
    "FORMAT", "FORMAT_VERSION", "IMAGE_SUFFIX", "LOCK_FILE", "MANIFEST", "NO_SPACE_ERRNOS", "RESERVE_BYTES",
    "SHARD_PATTERN", "STATS", "STATS_ROWS_BYTES", "DatasetError", "DatasetReport", "DatasetWriter",
    "DiskFullError", "Episode", "FarmDataset", "OutputLock", "OutputLockedError", "ShardFile",
    "check_free_space", "clear_unfinished", "code_version", "compute_stats", "demo_keys", "episode_bytes", "episode_problems", "find_datasets",
    "free_bytes", "git_dirty", "git_sha", "lock_outputs", "make_output_directory", "new_manifest",
    "no_space_error", "read_episode", "read_json_file", "read_manifest", "recount", "save_manifest",
    "sha256_file", "shard_env_args", "utc_now", "verified_shards", "verify_dataset", "verify_tree",
    "write_json_atomic",
]

"""The names of the files and keys of a dataset directory (see the package docstring)."""
from __future__ import annotations

FORMAT = "hpt-farm-dataset"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"
STATS = "stats.json"
SHARD_PATTERN = "shard-{:05d}.hdf5"
IMAGE_SUFFIX = "_image"  # obs/<camera>_image, as robomimic names image observations

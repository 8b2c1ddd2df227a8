"""Export a farm dataset as a LeRobotDataset v3.0 directory (parquet + mp4), written with pyarrow + ffmpeg.

    OUT/meta/info.json                               codebase_version v3.0, fps, features, path templates
    OUT/meta/stats.json                              per feature min/max/mean/std/count/q01/q10/q50/q90/q99
    OUT/meta/tasks.parquet                           task string (index) -> task_index
    OUT/meta/episodes/chunk-000/file-000.parquet     one row per episode: length, tasks, data/video offsets
    OUT/data/chunk-000/file-000.parquet              one row per frame: observation.state, action, indices
    OUT/videos/observation.images.<cam>/chunk-000/file-000.mp4   every episode's frames, back to back

Episodes are grouped into files of at most EPISODES_PER_FILE; each group gets one data file and one
video per camera, so episode rows point at the same (chunk, file) for data and videos. Statistics have
the keys and shapes LeRobot's compute_stats gives (vectors (D,), scalars (1,), images (3, 1, 1) in
[0, 1]), for every feature, per episode and over the dataset. `scripts/check-lerobot.sh` opens the
result with LeRobot's own LeRobotDataset and compares every frame with the farm dataset.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from generators.dataset.reader import FarmDataset

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000  # files per chunk directory, as LeRobot's default
DATA_FILES_SIZE_MB = 100
VIDEO_FILES_SIZE_MB = 200  # LeRobot's default
EPISODES_PER_FILE = 500
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_CODEC = "libx264"  # decodable by LeRobot's pyav/torchcodec backends; av1 encoders are rarely installed
IMAGE_STATS_EVERY = 5  # image statistics from every 5th frame: per-channel moments need few samples
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)  # LeRobot's DEFAULT_QUANTILES, stored as q01 ... q99
FRAME_COLUMNS = ("observation.state", "action", "next.reward", "next.done", "timestamp", "frame_index",
                 "episode_index", "index", "task_index")


def image_key(camera: str) -> str:
    return f"observation.images.{camera}"


def features(ds: FarmDataset, fps: int) -> dict[str, Any]:
    """The `features` block of info.json for this dataset."""
    emb, size = ds.embodiment, ds.manifest["env_config"]["image_size"]
    feats: dict[str, Any] = {
        "observation.state": {"dtype": "float32", "shape": [len(emb["state_names"])], "names": emb["state_names"]},
        "action": {"dtype": "float32", "shape": [len(emb["action_names"])], "names": emb["action_names"]},
        "next.reward": {"dtype": "float32", "shape": [1], "names": None},
        "next.done": {"dtype": "bool", "shape": [1], "names": None},
    }
    for cam in ds.cameras:
        feats[image_key(cam)] = {
            "dtype": "video", "shape": [size, size, 3], "names": ["height", "width", "channels"],
            "info": {"video.height": size, "video.width": size, "video.codec": "h264", "video.pix_fmt": "yuv420p",
                     "video.is_depth_map": False, "video.fps": fps, "video.channels": 3, "has_audio": False},
        }
    for name in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
        feats[name] = {"dtype": "float32" if name == "timestamp" else "int64", "shape": [1], "names": None}
    return feats


def export_lerobot(dataset_dir: str | Path, out: str | Path) -> Path:
    """Write the LeRobot v3 layout of one farm dataset to `out` (see the module docstring)."""
    ds = FarmDataset(dataset_dir)
    out = Path(out)
    hz = float(ds.embodiment["control_hz"])
    if hz != round(hz):  # timestamps are frame_index / fps and the video runs at fps: both need the true rate
        raise ValueError(f"{dataset_dir}: control rate {hz} Hz is not a whole number; LeRobot v3 stores an "
                         f"integer fps (choose a frame_skip that gives a whole-Hz control rate)")
    fps = int(hz)
    size = ds.manifest["env_config"]["image_size"]
    if ds.cameras and size % 2:
        raise ValueError(f"{dataset_dir}: image_size {size} is odd; H.264 (yuv420p) video needs even sizes")
    out.mkdir(parents=True, exist_ok=True)
    writer = _LeRobotWriter(ds, out, fps)
    for i, episode in enumerate(ds.episodes(images=True)):
        writer.add(i, episode)
    writer.close()
    _write_meta(ds, out, fps, writer)
    return out


class _LeRobotWriter:
    """Streams episodes into data parquet files and per-camera mp4 files, one group of episodes per file."""

    def __init__(self, ds: FarmDataset, out: Path, fps: int):
        self.ds, self.out, self.fps = ds, out, fps
        self.episode_rows: list[dict[str, Any]] = []
        self.frames = 0
        self.image_samples: dict[str, list[np.ndarray]] = {c: [] for c in ds.cameras}
        self.frame_values: dict[str, list[np.ndarray]] = {k: [] for k in FRAME_COLUMNS}  # for stats.json
        self._file = -1
        self._columns: dict[str, list[np.ndarray]] = {}  # this file's frame columns, one array per episode
        self._videos: dict[str, Any] = {}
        self._video_frames = 0

    def add(self, index: int, ep) -> None:
        if index % EPISODES_PER_FILE == 0:
            self._next_file()
        t = ep.num_samples
        chunk, file = divmod(self._file, CHUNKS_SIZE)
        row = {"episode_index": index, "tasks": [self.ds.manifest["instruction"]], "length": t,
               "data/chunk_index": chunk, "data/file_index": file,
               "dataset_from_index": self.frames, "dataset_to_index": self.frames + t,
               "seed": ep.seed, "success": bool(ep.success)}
        for cam in self.ds.cameras:
            start = self._video_frames / self.fps
            row.update({f"videos/{image_key(cam)}/chunk_index": chunk, f"videos/{image_key(cam)}/file_index": file,
                        f"videos/{image_key(cam)}/from_timestamp": start,
                        f"videos/{image_key(cam)}/to_timestamp": start + t / self.fps})
            for frame in ep.images[cam]:
                self._videos[cam].append_data(frame)
            samples = ep.images[cam][::IMAGE_STATS_EVERY]
            self.image_samples[cam].append(samples)
            row.update(_flat_stats(image_key(cam), _image_stats([samples])))
        values = self._frame_values(index, ep)
        for key, v in values.items():
            self._columns[key].append(v)
            self.frame_values[key].append(v)
            row.update(_flat_stats(key, feature_stats(v)))
        row.update({"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0})
        self.episode_rows.append(row)
        self.frames += t
        self._video_frames += t

    def _frame_values(self, index: int, ep) -> dict[str, np.ndarray]:
        """One episode's frame columns, typed as info.json declares them."""
        t = ep.num_samples
        return {
            "observation.state": np.asarray(ep.states, np.float32),
            "action": np.asarray(ep.actions, np.float32),
            "next.reward": np.asarray(ep.rewards, np.float32),
            "next.done": np.asarray(ep.dones, bool),
            "timestamp": (np.arange(t) / self.fps).astype(np.float32),
            "frame_index": np.arange(t, dtype=np.int64),
            "episode_index": np.full(t, index, np.int64),
            "index": np.arange(self.frames, self.frames + t, dtype=np.int64),
            "task_index": np.zeros(t, np.int64),
        }

    def _next_file(self) -> None:
        self._flush()
        self._file += 1
        chunk, file = divmod(self._file, CHUNKS_SIZE)
        self._columns = {k: [] for k in FRAME_COLUMNS}
        self._video_frames = 0
        for cam in self.ds.cameras:
            path = self.out / VIDEO_PATH.format(video_key=image_key(cam), chunk_index=chunk, file_index=file)
            self._videos[cam] = _video_writer(path, self.fps)

    def _flush(self) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        if self._file < 0:
            return
        for video in self._videos.values():
            video.close()
        self._videos = {}
        c = {k: np.concatenate(v) for k, v in self._columns.items()}
        table = pa.table({k: _fixed_list(v) if v.ndim == 2 else pa.array(v) for k, v in c.items()})
        chunk, file = divmod(self._file, CHUNKS_SIZE)
        path = self.out / DATA_PATH.format(chunk_index=chunk, file_index=file)
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, path)

    def close(self) -> None:
        self._flush()


def _video_writer(path: Path, fps: int):
    import imageio.v2 as iio

    path.parent.mkdir(parents=True, exist_ok=True)
    # -g 2: a key frame every other frame, as LeRobot encodes, so random access by timestamp is cheap.
    return iio.get_writer(str(path), format="FFMPEG", mode="I", fps=fps, codec=VIDEO_CODEC, quality=None,
                          pixelformat="yuv420p", macro_block_size=1, ffmpeg_log_level="error",
                          output_params=["-crf", "18", "-g", "2"])


def _fixed_list(rows: np.ndarray):
    """(N, D) float32 as a fixed-size list column, the arrow type of LeRobot's Sequence(length=D) feature."""
    import pyarrow as pa

    return pa.FixedSizeListArray.from_arrays(pa.array(rows.reshape(-1)), rows.shape[1])


def feature_stats(values: np.ndarray) -> dict[str, list]:
    """LeRobot's statistics of one frame feature: per dimension for (N, D), shape (1,) for scalars (N,)."""
    x = np.asarray(values, np.float64)
    x = x[:, None] if x.ndim == 1 else x
    stats = {"min": x.min(0), "max": x.max(0), "mean": x.mean(0), "std": x.std(0)}
    stats.update({_quantile_key(q): v for q, v in zip(QUANTILES, np.quantile(x, QUANTILES, axis=0))})
    return {**{k: v.tolist() for k, v in stats.items()}, "count": [len(x)]}


def _quantile_key(q: float) -> str:
    return f"q{int(round(q * 100)):02d}"


def _image_stats(samples: list[np.ndarray]) -> dict[str, Any]:
    """Per-channel statistics of uint8 frames in [0, 1], shaped (3, 1, 1) as LeRobot's image stats."""
    x = np.concatenate(samples)
    per_channel = x.reshape(-1, 3).astype(np.float64) / 255.0
    stats = feature_stats(per_channel)
    stats.pop("count")  # LeRobot counts images, not pixels
    return {**{k: np.reshape(v, (3, 1, 1)).tolist() for k, v in stats.items()}, "count": [len(x)]}


def _flat_stats(key: str, stats: dict[str, list]) -> dict[str, list]:
    """Episode-row columns `stats/<feature>/<stat>`, as LeRobot's episodes metadata names them."""
    return {f"stats/{key}/{stat}": v for stat, v in stats.items()}


def _write_meta(ds: FarmDataset, out: Path, fps: int, writer: _LeRobotWriter) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    n = len(writer.episode_rows)
    info = {
        "codebase_version": CODEBASE_VERSION, "robot_type": ds.embodiment.get("robot_model", ds.embodiment["robot"]),
        "total_episodes": n, "total_frames": writer.frames, "total_tasks": 1, "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": DATA_FILES_SIZE_MB, "video_files_size_in_mb": VIDEO_FILES_SIZE_MB, "fps": fps,
        "splits": {"train": f"0:{n}"}, "data_path": DATA_PATH, "video_path": VIDEO_PATH if ds.cameras else None,
        "features": features(ds, fps),
        "farm": {"env_id": ds.env_id, "generator": ds.manifest["generator"], "source": str(ds.directory)},
    }
    (out / "meta").mkdir(parents=True, exist_ok=True)
    (out / "meta" / "info.json").write_text(json.dumps(info, indent=4))
    stats = {key: feature_stats(np.concatenate(v)) for key, v in writer.frame_values.items()}
    for cam, samples in writer.image_samples.items():
        stats[image_key(cam)] = _image_stats(samples)
    (out / "meta" / "stats.json").write_text(json.dumps(stats, indent=4))
    _write_tasks(out / "meta" / "tasks.parquet", [ds.manifest["instruction"]])
    table = pa.Table.from_pylist(writer.episode_rows)
    path = out / EPISODES_PATH.format(chunk_index=0, file_index=0)
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path)


def _write_tasks(path: Path, tasks: list[str]) -> None:
    """tasks.parquet as pandas writes a frame indexed by task string (LeRobot reads it with pandas)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()), "task": pa.array(tasks, pa.string())})
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode", "numpy_type": "object",
                            "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64",
             "metadata": None},
            {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": None},
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.3",
    }
    table = table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})
    pq.write_table(table, path)

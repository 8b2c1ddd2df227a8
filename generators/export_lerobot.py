"""Export a farm dataset as a LeRobotDataset v3.0 directory (parquet + mp4), written with pyarrow + ffmpeg.

    OUT/meta/info.json                               codebase_version v3.0, fps, features, path templates
    OUT/meta/stats.json                              per feature min/max/mean/std/count (q01/q99 for vectors)
    OUT/meta/tasks.parquet                           task string (index) -> task_index
    OUT/meta/episodes/chunk-000/file-000.parquet     one row per episode: length, tasks, data/video offsets
    OUT/data/chunk-000/file-000.parquet              one row per frame: observation.state, action, indices
    OUT/videos/observation.images.<cam>/chunk-000/file-000.mp4   every episode's frames, back to back

Episodes are grouped into files of at most EPISODES_PER_FILE; each group gets one data file and one
video per camera, so episode rows point at the same (chunk, file) for data and videos.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from generators.dataset import FarmDataset

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000  # files per chunk directory, as LeRobot's default
DATA_FILES_SIZE_MB = 100
VIDEO_FILES_SIZE_MB = 500
EPISODES_PER_FILE = 500
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_CODEC = "libx264"  # decodable by LeRobot's pyav/torchcodec backends; av1 encoders are rarely installed
IMAGE_STATS_EVERY = 5  # image statistics from every 5th frame: per-channel moments need few samples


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
    fps = int(round(ds.embodiment["control_hz"]))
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
        self._file = -1
        self._columns: dict[str, list] = {}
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
            self.image_samples[cam].append(ep.images[cam][::IMAGE_STATS_EVERY])
        row.update(_episode_stats(ep))
        row.update({"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0})
        self.episode_rows.append(row)
        c = self._columns
        c["observation.state"].extend(np.asarray(ep.states, np.float32))
        c["action"].extend(np.asarray(ep.actions, np.float32))
        c["next.reward"].extend(np.asarray(ep.rewards, np.float32).tolist())
        c["next.done"].extend(np.asarray(ep.dones, bool).tolist())
        c["timestamp"].extend((np.arange(t) / self.fps).astype(np.float32).tolist())
        c["frame_index"].extend(range(t))
        c["episode_index"].extend([index] * t)
        c["index"].extend(range(self.frames, self.frames + t))
        c["task_index"].extend([0] * t)
        self.frames += t
        self._video_frames += t

    def _next_file(self) -> None:
        self._flush()
        self._file += 1
        chunk, file = divmod(self._file, CHUNKS_SIZE)
        self._columns = {k: [] for k in ("observation.state", "action", "next.reward", "next.done", "timestamp",
                                         "frame_index", "episode_index", "index", "task_index")}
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
        c = self._columns
        emb = self.ds.embodiment
        table = pa.table({
            "observation.state": _fixed_list(c["observation.state"], len(emb["state_names"])),
            "action": _fixed_list(c["action"], len(emb["action_names"])),
            "next.reward": pa.array(c["next.reward"], pa.float32()),
            "next.done": pa.array(c["next.done"], pa.bool_()),
            "timestamp": pa.array(c["timestamp"], pa.float32()),
            **{k: pa.array(c[k], pa.int64()) for k in ("frame_index", "episode_index", "index", "task_index")},
        })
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


def _fixed_list(rows: list[np.ndarray], dim: int):
    import pyarrow as pa

    flat = pa.array(np.asarray(rows, np.float32).reshape(-1), pa.float32())
    return pa.FixedSizeListArray.from_arrays(flat, dim)


def _vector_stats(x: np.ndarray) -> dict[str, list]:
    x = np.asarray(x, np.float64)
    return {"min": x.min(0).tolist(), "max": x.max(0).tolist(), "mean": x.mean(0).tolist(),
            "std": x.std(0).tolist(), "count": [len(x)]}


def _episode_stats(ep) -> dict[str, list]:
    row = {}
    for key, values in (("observation.state", ep.states), ("action", ep.actions)):
        for stat, v in _vector_stats(values).items():
            row[f"stats/{key}/{stat}"] = v
    return row


def _image_stats(samples: list[np.ndarray]) -> dict[str, Any]:
    x = np.concatenate(samples).astype(np.float64) / 255.0  # (N, H, W, 3) in [0, 1], as LeRobot normalises
    per_channel = x.reshape(-1, 3)

    def shaped(v: np.ndarray) -> list:
        return v.reshape(3, 1, 1).tolist()

    return {"min": shaped(per_channel.min(0)), "max": shaped(per_channel.max(0)),
            "mean": shaped(per_channel.mean(0)), "std": shaped(per_channel.std(0)), "count": [len(x)]}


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
    farm_stats = ds.stats()
    stats: dict[str, Any] = {}
    for key, src in (("observation.state", "state"), ("action", "action")):
        s = farm_stats[src]
        stats[key] = {k: s[k] for k in ("min", "max", "mean", "std", "q01", "q99")}
        stats[key]["count"] = [farm_stats["samples"]]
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

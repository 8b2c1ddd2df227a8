"""Train one of robomimic's own algorithms on one farm shard for a few steps (run in .venv-robomimic
by scripts/check-robomimic.sh).

    python scripts/robomimic_train.py ALGO SHARD.hdf5 OUT_DIR     # ALGO: bc, iql, td3_bc, cql, ...

robomimic's default config of ALGO (config_factory(ALGO)) with only what a farm shard and a smoke run
need changed: the obs keys (the farm's `state` and the shard's `<camera>_image` keys instead of
robosuite's robot0_* keys), two epochs of a few steps, the CPU, validation on the shard's
`mask/valid` demos and training on `mask/train`, and no rollouts: robomimic 0.3.0 builds robosuite
envs through mujoco_py (robosuite <= 1.3) and has no env class for the other families. Everything
else stays robomimic's default, `train.hdf5_load_next_obs` included (True in robomimic's base config
and so for its offline-RL algorithms such as iql; BC's own config sets it False). Prints one JSON
line with what robomimic reported; exits non-zero when its training fails.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import h5py

ROOT = Path(__file__).resolve().parent.parent


def config(algo: str, shard: Path, out: Path) -> dict:
    from robomimic.config import config_factory

    with h5py.File(shard, "r") as f:
        obs = list(f["data"][next(iter(f["data"]))]["obs"])
    cfg = config_factory(algo)
    with cfg.values_unlocked():
        cfg.train.data = str(shard)
        cfg.train.output_dir = str(out)
        cfg.experiment.name = f"farm-{algo}"
        cfg.train.cuda = False
        cfg.train.num_epochs = 2
        cfg.train.batch_size = 16
        cfg.experiment.epoch_every_n_steps = 3
        cfg.experiment.validate = True
        cfg.experiment.validation_epoch_every_n_steps = 2
        cfg.train.hdf5_filter_key = "train"
        cfg.train.hdf5_validation_filter_key = "valid"
        cfg.experiment.rollout.enabled = False
        cfg.experiment.save.every_n_epochs = 2
        cfg.observation.modalities.obs.low_dim = [k for k in obs if not k.endswith("_image")]
        cfg.observation.modalities.obs.rgb = [k for k in obs if k.endswith("_image")]
    return json.loads(cfg.dump())


def main(algo: str, shard: str, out: str) -> int:
    shard_path, out_dir = Path(shard).resolve(), Path(out).resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    cfg_path = out_dir / "config.json"
    cfg = config(algo, shard_path, out_dir)
    cfg_path.write_text(json.dumps(cfg, indent=1))
    import robomimic

    train = Path(robomimic.__file__).parent / "scripts" / "train.py"
    run = subprocess.run([sys.executable, str(train), "--config", str(cfg_path)], capture_output=True, text=True)
    log = run.stdout + run.stderr
    (out_dir / "train.log").write_text(log)
    if run.returncode != 0:
        print(log[-4000:], file=sys.stderr)
        return run.returncode
    import robomimic.utils.file_utils as file_utils

    env_meta = file_utils.get_env_metadata_from_dataset(dataset_path=str(shard_path))
    checkpoints = sorted(str(p) for p in out_dir.rglob("*.pth"))
    epochs = [int(line.split()[-1]) for line in log.splitlines() if line.startswith("Train Epoch ")]
    print(json.dumps({"epochs": epochs, "validated": "Validation Epoch" in log, "checkpoints": checkpoints,
                      "finished": "finished run successfully!" in log, "env_meta": env_meta,
                      "load_next_obs": cfg["train"]["hdf5_load_next_obs"]}))
    return 0


if __name__ == "__main__":
    if len(sys.argv) != 4:
        sys.exit("usage: python scripts/robomimic_train.py ALGO SHARD.hdf5 OUT_DIR")
    sys.exit(main(*sys.argv[1:]))

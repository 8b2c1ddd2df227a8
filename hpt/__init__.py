"""Heterogeneous Pre-trained Transformers (Wang et al., NeurIPS 2024) for the farm.

- `hpt.build_trunk(size)`: the shared trunk alone (state_dict keys as in the official trunk).
- `hpt.Policy`: the whole model; `Policy.load(ckpt_dir)`, `reset()`, `act(obs, embodiment)`.
- `hpt.train.train(TrainConfig)`: what `farm train` runs.
- `hpt.official`: official trunk.pth / model.pth loading and trunk export.

hpt imports no simulator: datasets are read through generators.dataset.FarmDataset.
"""
from hpt.config import TRUNK_SIZES, EmbodimentConfig, ModelConfig
from hpt.policy import Policy
from hpt.trunk import Trunk, build_trunk

__all__ = ["TRUNK_SIZES", "EmbodimentConfig", "ModelConfig", "Policy", "Trunk", "build_trunk"]

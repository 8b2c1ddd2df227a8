"""Trainable vision encoders: the spatial-softmax keypoint encoder's coordinates follow the image."""
import torch

from hpt.config import EmbodimentConfig, ModelConfig
from hpt.encoders import build_encoder
from hpt.policy import Policy

torch.set_num_threads(1)


def _patch_at(x0: int, size: int = 48, patch: int = 12) -> torch.Tensor:
    g = torch.Generator().manual_seed(0)
    img = torch.zeros(1, size, size, 3, dtype=torch.uint8)
    img[0, 18:18 + patch, x0:x0 + patch] = torch.randint(0, 256, (patch, patch, 3), generator=g).to(torch.uint8)
    return img


def test_keypoints_are_coordinates_that_move_with_the_scene():
    torch.manual_seed(0)
    enc = build_encoder("keypoints").eval()
    with torch.no_grad():
        left, right = enc(_patch_at(6)), enc(_patch_at(30))
    k = enc.num_keypoints
    assert left.shape == (1, 1, 2 * k) and enc.num_tokens(48) == 1
    assert left.abs().max() <= 1 and right.abs().max() <= 1
    dx = (right.view(k, 2)[:, 0] - left.view(k, 2)[:, 0]).mean()
    dy = (right.view(k, 2)[:, 1] - left.view(k, 2)[:, 1]).mean()
    assert dx > 0.05 and abs(dy) < dx, (dx, dy)  # the patch moved right: so do the keypoints, not up/down


def test_a_keypoint_policy_saves_loads_and_acts(tmp_path):
    emb = {"toy_arm": EmbodimentConfig(state_dim=3, action_dim=2, cameras=["front"], image_size=32)}
    policy = Policy(ModelConfig(size="small", num_blocks=1, encoder="keypoints", embodiments=emb)).eval()
    policy.save(tmp_path / "ck")
    loaded = Policy.load(tmp_path / "ck", "cpu", optimize=None)
    obs = {"state": torch.zeros(2, 3).numpy(), "images": {"front": _patch_at(4, 32, 8).repeat(2, 1, 1, 1).numpy()}}
    assert (policy.act(obs, "toy/arm") == loaded.act(obs, "toy/arm")).all()

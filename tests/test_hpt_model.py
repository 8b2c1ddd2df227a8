"""The HPT model itself: trunk sizes and key names, stems, heads, normaliser, fused vs reference paths."""
import numpy as np
import pytest
import torch

import hpt
from hpt.config import EmbodimentConfig, ModelConfig
from hpt.normalizer import Normalizer
from hpt.policy import Policy

torch.set_num_threads(1)  # the machine is shared: one thread is the fastest and fairest

# Trunk parameters of the published sizes as the table gives them: (value, unit, decimals shown).
EXPECTED_TRUNK_PARAMS = {"small": (3.18, 1e6, 2), "base": (12.6, 1e6, 1), "large": (50.5, 1e6, 1),
                         "xlarge": (226.9, 1e6, 1), "huge": (1.0, 1e9, 1)}


@pytest.mark.parametrize("size", list(EXPECTED_TRUNK_PARAMS))
def test_trunk_parameter_count_matches_the_published_sizes(size):
    with torch.device("meta"):
        trunk = hpt.build_trunk(size)
    n = sum(p.numel() for p in trunk.parameters())
    value, unit, decimals = EXPECTED_TRUNK_PARAMS[size]
    assert round(n / unit, decimals) == value, n


def test_trunk_keys_are_the_official_ones():
    trunk = hpt.build_trunk("small", num_blocks=2)
    block = ["attn.in_proj_weight", "attn.in_proj_bias", "attn.bias_k", "attn.bias_v", "attn.out_proj.weight",
             "attn.out_proj.bias", "norm_1.weight", "norm_1.bias", "mlp.fc1.weight", "mlp.fc1.bias",
             "mlp.fc2.weight", "mlp.fc2.bias", "norm_2.weight", "norm_2.bias"]
    assert sorted(trunk.state_dict()) == sorted(f"blocks.{i}.{k}" for i in range(2) for k in block)
    assert trunk.state_dict()["blocks.0.attn.bias_k"].shape == (1, 1, 128)
    assert trunk.blocks[0].norm_1.eps == 1e-6
    assert [b.drop_path.p for b in hpt.build_trunk("small", num_blocks=3).blocks[1:]] == [0.05, 0.1]


def test_fused_trunk_equals_eager_multihead_attention():
    trunk = hpt.build_trunk("small", num_blocks=3).eval()
    with torch.no_grad():
        for p in trunk.parameters():
            p.add_(torch.randn_like(p) * 0.05)  # non-trivial biases and bias_k/bias_v
        x = torch.randn(4, 33, 128)
        assert torch.allclose(trunk(x), trunk(x, reference=True), atol=1e-5)


def _policy(**kw):
    emb = {"toy_arm": EmbodimentConfig(6, 3, ["front"], 32)}
    cfg = ModelConfig(size="small", num_blocks=1, encoder="cnn", embodiments=emb, **kw)
    return Policy(cfg)


def test_token_count_does_not_grow_with_history():
    policy = _policy(observation_horizon=4).eval()
    stem = policy.stems["toy_arm_state"]
    for t in (1, 4):
        assert stem(torch.randn(2, t, 1, 6)).shape == (2, 16, 128)
    with torch.no_grad():
        feats = policy.forward_features("toy_arm", torch.randn(2, 4, 6), torch.randint(0, 255, (2, 4, 1, 32, 32, 3),
                                                                                      dtype=torch.uint8))
    assert feats.shape == (2, 1, 128)


@pytest.mark.parametrize("head,pooling", [("mlp", "mean"), ("mlp", "action_token"), ("transformer", "mean"),
                                          ("diffusion", "mean")])
def test_every_head_predicts_a_chunk_and_trains(head, pooling):
    policy = _policy(head=head, pooling=pooling, action_horizon=4)
    batch = {"state": torch.randn(3, 2, 6), "images": torch.randint(0, 255, (3, 2, 1, 32, 32, 3), dtype=torch.uint8),
             "action": torch.rand(3, 4, 3)}
    loss = policy.compute_loss("toy_arm", batch)
    loss.backward()
    assert torch.isfinite(loss) and policy.heads["toy_arm"].parameters().__next__().grad is not None
    assert policy.trunk["trunk"].blocks[0].attn.in_proj_weight.grad.abs().sum() > 0
    with torch.no_grad():
        chunk = policy.eval().predict("toy_arm", batch["state"], batch["images"])
    assert chunk.shape == (3, 4, 3) and torch.isfinite(chunk).all()


def test_limits_normaliser_maps_the_range_to_unit_interval():
    stats = {"min": [0.0, -2.0, 5.0], "max": [1.0, 2.0, 5.0], "mean": [0.5, 0, 5], "std": [0.3, 1, 0]}
    n = Normalizer.fit(stats, "limits")
    lo, hi = n.normalize(np.array([0.0, -2.0, 5.0])), n.normalize(np.array([1.0, 2.0, 5.0]))
    assert np.allclose(lo[:2], -1) and np.allclose(hi[:2], 1)
    assert lo[2] == 0  # a constant dimension is shifted to 0, not divided by ~0
    x = torch.tensor([[0.3, 1.5, 5.0]])
    assert torch.allclose(n.unnormalize(n.normalize(x)), x)
    assert Normalizer.from_json(n.to_json()).scale.tolist() == n.scale.tolist()
    with pytest.raises(ValueError, match="normaliser mode"):
        Normalizer.fit(stats, "minmax")


def test_bad_config_is_refused_with_the_choices():
    with pytest.raises(ValueError, match="small, base, large, xlarge, huge"):
        ModelConfig(size="tiny")
    with pytest.raises(ValueError, match="mlp, transformer, diffusion"):
        ModelConfig(head="gmm")


def test_check_compatible_names_both_sides():
    policy = _policy()
    assert policy.check_compatible("toy/arm", 6, 3) == "toy_arm"
    with pytest.raises(ValueError, match="7/3.*'toy_arm' has 6/3"):
        policy.check_compatible("toy/arm", 7, 3)
    with pytest.raises(ValueError, match="unknown.*toy_arm"):
        policy.check_compatible("toy/leg", 6, 3)


def test_hpt_imports_no_simulator():
    import subprocess
    import sys

    code = ("import sys, hpt, hpt.train, hpt.official, hpt.data; "
            "print([m for m in sys.modules if m.split('.')[0] in "
            "('envs', 'mujoco', 'metaworld', 'robosuite', 'pybullet', 'mani_skill', 'sapien', 'ray')])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_traced_inference_matches_eager_for_encoder_and_policy():
    emb = {"toy_arm": EmbodimentConfig(6, 3, ["front"], 32)}
    policy = Policy(ModelConfig(size="small", num_blocks=1, encoder="resnet18", embodiments=emb),
                    pretrained_encoder=False).eval()
    images = torch.randint(0, 255, (2, 32, 32, 3), dtype=torch.uint8)
    state = torch.randn(2, 2, 6)
    with torch.inference_mode():
        feats = policy.encode_images(images)
        chunk = policy.predict("toy_arm", state, torch.stack([feats, feats], 1)[:, :, None])
        policy.optimize("trace")
        fast_feats = policy.encode_images(images)
        fast_chunk = policy.predict("toy_arm", state, torch.stack([fast_feats, fast_feats], 1)[:, :, None])
    assert torch.allclose(feats, fast_feats, atol=1e-4) and torch.allclose(chunk, fast_chunk, atol=1e-5)
    assert {k[0] for k in policy.fast.functions} == {"encoder", "toy_arm"} and not policy.fast.failed

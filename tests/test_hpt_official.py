"""Official HPT checkpoints: strict trunk.pth / model.pth loading, export, and ImageNet ResNet18 weights.

The files are built here from the official key layout (liruiw/HPT: the trunk is a ModuleDict entry
"trunk" of SimpleTransformer blocks with nn.MultiheadAttention(add_bias_kv=True)), not from our modules.
"""
import numpy as np
import pytest
import torch
import torch.nn.functional as F
import yaml

from hpt.encoders import build_encoder
from hpt.official import CheckpointMismatch, export_official_trunk, load_official_model, load_official_trunk
from hpt.resnet import RESNET18_FILE, pretrained_resnet18

torch.set_num_threads(1)
D, BLOCKS, HEADS = 64, 2, 4


def official_block_shapes(d):
    return {"norm_1.weight": (d,), "norm_1.bias": (d,), "attn.in_proj_weight": (3 * d, d), "attn.in_proj_bias": (3 * d,),
            "attn.bias_k": (1, 1, d), "attn.bias_v": (1, 1, d), "attn.out_proj.weight": (d, d),
            "attn.out_proj.bias": (d,), "norm_2.weight": (d,), "norm_2.bias": (d,), "mlp.fc1.weight": (4 * d, d),
            "mlp.fc1.bias": (4 * d,), "mlp.fc2.weight": (d, 4 * d), "mlp.fc2.bias": (d,)}


def official_trunk_state(d=D, blocks=BLOCKS, prefix="trunk.", seed=0):
    g = torch.Generator().manual_seed(seed)
    return {f"{prefix}blocks.{i}.{k}": torch.randn(shape, generator=g) * 0.1 + (1.0 if k.startswith("norm") and
            k.endswith("weight") else 0.0) for i in range(blocks) for k, shape in official_block_shapes(d).items()}


def write_official(directory, state, d=D, blocks=BLOCKS, heads=HEADS, file="trunk.pth", extra=None):
    directory.mkdir(parents=True, exist_ok=True)
    torch.save(state, directory / file)
    cfg = {"network": {"_target_": "hpt.models.policy.Policy", "embed_dim": d, "num_blocks": blocks,
                       "num_heads": heads, "drop_path": 0.1, "token_postprocessing": "mean"}, **(extra or {})}
    (directory / "config.yaml").write_text(yaml.safe_dump(cfg))
    return directory


def official_forward(state, x, heads=HEADS, prefix="trunk."):
    """The official trunk computation, written from its definition: (L, B, D) tokens, eager MHA with bias_kv."""
    x = x.transpose(0, 1)
    blocks = len({k[len(prefix):].split(".")[1] for k in state if k.startswith(prefix + "blocks.")})
    for i in range(blocks):
        p = {k[len(f"{prefix}blocks.{i}."):]: v for k, v in state.items() if k.startswith(f"{prefix}blocks.{i}.")}
        y = F.layer_norm(x, (x.shape[-1],), p["norm_1.weight"], p["norm_1.bias"], eps=1e-6)
        attn, _ = F.multi_head_attention_forward(
            y, y, y, x.shape[-1], heads, p["attn.in_proj_weight"], p["attn.in_proj_bias"], p["attn.bias_k"],
            p["attn.bias_v"], False, 0.0, p["attn.out_proj.weight"], p["attn.out_proj.bias"], training=False,
            need_weights=False)
        x = x + attn
        y = F.layer_norm(x, (x.shape[-1],), p["norm_2.weight"], p["norm_2.bias"], eps=1e-6)
        x = x + F.linear(F.gelu(F.linear(y, p["mlp.fc1.weight"], p["mlp.fc1.bias"])), p["mlp.fc2.weight"], p["mlp.fc2.bias"])
    return x.transpose(0, 1)


def test_official_trunk_loads_strictly_and_computes_the_official_outputs(tmp_path):
    state = official_trunk_state()
    trunk = load_official_trunk(write_official(tmp_path / "hpt-tiny", state)).eval()
    assert (trunk.embed_dim, trunk.num_blocks, trunk.num_heads) == (D, BLOCKS, HEADS)
    for k, v in trunk.state_dict().items():
        assert torch.equal(v, state["trunk." + k]), k  # loaded, and nothing re-initialised after
    x = torch.randn(3, 10, D)
    with torch.no_grad():
        assert torch.allclose(trunk(x), official_forward(state, x), atol=1e-5)
        assert torch.allclose(trunk(x, reference=True), official_forward(state, x), atol=1e-5)


def test_depth_and_heads_come_from_the_checkpoint_config(tmp_path):
    state = official_trunk_state(blocks=3)
    trunk = load_official_trunk(write_official(tmp_path / "c", state, blocks=3, heads=8))
    assert trunk.num_blocks == 3 and trunk.num_heads == 8


@pytest.mark.parametrize("damage,message", [
    (lambda s: s.pop("trunk.blocks.1.attn.bias_k"), "missing 1 keys: \\['blocks.1.attn.bias_k'\\]"),
    (lambda s: s.__setitem__("trunk.blocks.0.extra", torch.zeros(1)), "unexpected 1 keys: \\['blocks.0.extra'\\]"),
    (lambda s: s.__setitem__("trunk.blocks.0.mlp.fc1.bias", torch.zeros(7)), "wrong shapes: \\['blocks.0.mlp.fc1.bias"),
])
def test_mismatched_official_trunk_is_refused_with_the_keys(tmp_path, damage, message):
    state = official_trunk_state()
    damage(state)
    with pytest.raises(CheckpointMismatch, match=message):
        load_official_trunk(write_official(tmp_path / "bad", state))


def test_config_deeper_than_the_file_is_refused(tmp_path):
    with pytest.raises(CheckpointMismatch, match="missing 14 keys"):
        load_official_trunk(write_official(tmp_path / "deep", official_trunk_state(), blocks=3))


def test_missing_config_yaml_says_what_is_needed(tmp_path):
    (tmp_path / "x").mkdir()
    torch.save(official_trunk_state(), tmp_path / "x" / "trunk.pth")
    with pytest.raises(FileNotFoundError, match="config.yaml"):
        load_official_trunk(tmp_path / "x")


def test_export_writes_the_official_layout_and_reloads_identically(tmp_path):
    trunk = load_official_trunk(write_official(tmp_path / "a", official_trunk_state(seed=3))).eval()
    export_official_trunk(trunk, tmp_path / "exported")
    saved = torch.load(tmp_path / "exported" / "trunk.pth", weights_only=True)
    assert set(saved) == set(official_trunk_state())
    again = load_official_trunk(tmp_path / "exported").eval()
    x = torch.randn(2, 5, D)
    with torch.no_grad():
        assert torch.equal(trunk(x), again(x))


def official_model_state(domain, state_dim, action_dim, horizon, d=D):
    g = torch.Generator().manual_seed(1)

    def r(*shape):
        return torch.randn(shape, generator=g) * 0.1

    s = official_trunk_state(d, prefix="trunk.trunk.")
    stem = f"stems.{domain}_state."
    s.update({stem + "net.0.weight": r(128, state_dim), stem + "net.0.bias": r(128), stem + "net.2.weight": r(d, 128),
              stem + "net.2.bias": r(d), stem + "tokens": r(1, 16, d), stem + "cross_attention.to_q.weight": r(512, d),
              stem + "cross_attention.to_kv.weight": r(1024, d), stem + "cross_attention.to_out.weight": r(d, 512),
              stem + "cross_attention.to_out.bias": r(d)})
    head = f"heads.{domain}.net."
    s.update({head + "0.weight": r(256, d), head + "0.bias": r(256), head + "2.weight": r(128, 256),
              head + "2.bias": r(128), head + "4.weight": 1 + r(128), head + "4.bias": r(128),
              head + "6.weight": r(horizon * action_dim, 128), head + "6.bias": r(horizon * action_dim)})
    for key, dim in (("action", action_dim), ("state", state_dim)):
        base = f"normalizer.{domain}.params_dict.{key}."
        s.update({base + "scale": 1 + r(dim).abs(), base + "offset": r(dim)})
        s.update({base + f"input_stats.{k}": r(dim) for k in ("min", "max", "mean", "std")})
    s["modalities_tokens.state"] = r(1, 1, d)  # created by the official Policy, never read by its forward
    return s


MODEL_CFG = {"stem": {"modalities": ["state"], "crossattn_heads": 8, "crossattn_dim_head": 64, "normalize_state": True,
                      "state": {"widths": [128]}, "crossattn_latent": {"state": 16}},
             "head": {"widths": [256, 128], "dropout": True, "tanh_end": True}, "dataset": {"action_horizon": 4}}


def test_official_model_pth_loads_every_tensor(tmp_path):
    state = official_model_state("metaworld_sawyer", 4, 4, 4)
    d = write_official(tmp_path / "m", state, file="model.pth", extra=MODEL_CFG)
    policy = load_official_model(d)
    assert policy.embodiments == {"metaworld_sawyer": {"state_dim": 4, "action_dim": 4, "cameras": [], "image_size": 0}}
    mine = policy.state_dict()
    for k, v in state.items():
        if not k.startswith(("normalizer.", "modalities_tokens.")):
            assert torch.equal(mine[k], v), k
    scale = state["normalizer.metaworld_sawyer.params_dict.action.scale"].numpy()
    assert np.allclose(policy.normalizers["metaworld_sawyer"]["action"].scale, scale)
    policy.reset()
    a = policy.act({"state": np.zeros((2, 4), np.float32)}, "metaworld_sawyer")
    assert a.shape == (2, 4) and np.isfinite(a).all()


def test_official_model_pth_with_a_wrong_head_is_refused(tmp_path):
    state = official_model_state("toy_arm", 4, 4, 4)
    state["heads.toy_arm.net.2.weight"] = torch.zeros(64, 256)
    d = write_official(tmp_path / "m", state, file="model.pth", extra=MODEL_CFG)
    with pytest.raises(CheckpointMismatch, match="heads.toy_arm.net.2.weight"):
        load_official_model(d)


def torchvision_resnet18_shapes():
    """torchvision.models.resnet18().state_dict() key names and shapes, written out."""
    shapes = {"conv1.weight": (64, 3, 7, 7), "fc.weight": (1000, 512), "fc.bias": (1000,)}

    def bn(name, c):
        shapes.update({f"{name}.weight": (c,), f"{name}.bias": (c,), f"{name}.running_mean": (c,),
                       f"{name}.running_var": (c,), f"{name}.num_batches_tracked": ()})

    bn("bn1", 64)
    cin = 64
    for layer, c in zip(range(1, 5), (64, 128, 256, 512)):
        for b in range(2):
            pre = f"layer{layer}.{b}"
            shapes[f"{pre}.conv1.weight"] = (c, cin if b == 0 else c, 3, 3)
            shapes[f"{pre}.conv2.weight"] = (c, c, 3, 3)
            bn(f"{pre}.bn1", c)
            bn(f"{pre}.bn2", c)
            if b == 0 and layer > 1:
                shapes[f"{pre}.downsample.0.weight"] = (c, cin, 1, 1)
                bn(f"{pre}.downsample.1", c)
        cin = c
    return shapes


def write_resnet_weights(path):
    g = torch.Generator().manual_seed(0)
    state = {k: (torch.tensor(0) if s == () else torch.rand(s, generator=g) * 0.1 + (0.5 if "running_var" in k else 0))
             for k, s in torchvision_resnet18_shapes().items()}
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(state, path)
    return state


def test_resnet18_loads_the_standard_weight_file_from_the_hub_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))
    monkeypatch.setenv("HPT_OFFLINE", "1")
    state = write_resnet_weights(tmp_path / "torch" / "hub" / "checkpoints" / RESNET18_FILE)
    model = pretrained_resnet18()
    assert all(torch.equal(model.state_dict()[k], v) for k, v in state.items())
    enc = build_encoder("resnet18")
    feats = enc(torch.randint(0, 255, (2, 64, 64, 3), dtype=torch.uint8))
    assert feats.shape == (2, 4, 512) and not any(p.requires_grad for p in enc.parameters())


def test_resnet18_from_an_explicit_file(tmp_path):
    write_resnet_weights(tmp_path / "w.pth")
    assert pretrained_resnet18(tmp_path / "w.pth").conv1.weight.abs().sum() > 0


def test_missing_resnet18_weights_name_the_file_and_where_to_put_it(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "empty"))
    monkeypatch.setenv("HPT_OFFLINE", "1")
    with pytest.raises(FileNotFoundError, match=f"{RESNET18_FILE}.*{tmp_path / 'empty' / 'hub' / 'checkpoints'}"):
        pretrained_resnet18()


def test_wrong_resnet18_file_is_refused(tmp_path):
    torch.save({"conv1.weight": torch.zeros(64, 3, 7, 7)}, tmp_path / "bad.pth")
    with pytest.raises(ValueError, match="torchvision's layout"):
        pretrained_resnet18(tmp_path / "bad.pth")

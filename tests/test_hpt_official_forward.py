"""Official HPT models (model.pth + an OmegaConf config.yaml) act as the official code does.

The reference here is written from the official code (liruiw/HPT: policy.py's forward_features and
get_action, policy_stem.MLP/PolicyStem, policy_head.MLP, transformer.CrossAttention, utils'
get_sinusoid_encoding_table and normalize_image_numpy) in plain torch, independent of hpt/; its
modules' state_dict() gives model.pth its official key layout.
"""
import cv2
import numpy as np
import pytest
import torch
import torch.nn.functional as F
from omegaconf import OmegaConf
from torch import nn

from hpt.official import load_official_model
from test_hpt_official import official_forward, official_trunk_state, torchvision_resnet18_shapes

torch.set_num_threads(1)
D, BLOCKS, HEADS = 64, 2, 4
DOMAIN, STATE_DIM, ACTION_DIM = "mujoco_metaworld", 5, 3


# ---- the official modules, as written there -----------------------------------------------------
class OfficialMLP(nn.Module):
    """policy_head.MLP (policy_stem.MLP is the same without dropout)."""

    def __init__(self, input_dim, output_dim, widths, dropout=False, tanh_end=False, ln=True):
        super().__init__()
        modules = [nn.Linear(input_dim, widths[0]), nn.SiLU()]
        for i in range(len(widths) - 1):
            modules.extend([nn.Linear(widths[i], widths[i + 1])])
            if dropout:
                modules.append(nn.Dropout(p=0.1))
            if ln:
                modules.append(nn.LayerNorm(widths[i + 1]))
            modules.append(nn.SiLU())
        modules.append(nn.Linear(widths[-1], output_dim))
        if tanh_end:
            modules.append(nn.Tanh())
        self.net = nn.Sequential(*modules)

    def forward(self, x):
        return self.net(x)


class OfficialCrossAttention(nn.Module):
    def __init__(self, query_dim, heads, dim_head, dropout):
        super().__init__()
        inner = dim_head * heads
        self.scale, self.heads = dim_head ** -0.5, heads
        self.to_q = nn.Linear(query_dim, inner, bias=False)
        self.to_kv = nn.Linear(query_dim, inner * 2, bias=False)
        self.to_out = nn.Linear(inner, query_dim)
        self.dropout = nn.Dropout(dropout)

    def forward(self, x, context):
        h = self.heads
        q = self.to_q(x)
        k, v = self.to_kv(context).chunk(2, dim=-1)
        q, k, v = (t.reshape(t.shape[0], t.shape[1], h, -1).permute(0, 2, 1, 3).reshape(-1, t.shape[1], t.shape[2] // h)
                   for t in (q, k, v))  # "b n (h d) -> (b h) n d"
        attn = self.dropout((torch.einsum("bid,bjd->bij", q, k) * self.scale).softmax(dim=-1))
        out = torch.einsum("bij,bjd->bid", attn, v)
        out = out.reshape(x.shape[0], h, x.shape[1], -1).permute(0, 2, 1, 3).reshape(x.shape[0], x.shape[1], -1)
        return self.to_out(out)


class OfficialStem(OfficialMLP):
    def __init__(self, input_dim, stem_cfg, modality):
        super().__init__(input_dim, stem_cfg["modality_embed_dim"], stem_cfg[modality]["widths"])
        self.tokens = nn.Parameter(torch.randn(1, stem_cfg["crossattn_latent"][modality], stem_cfg["modality_embed_dim"]) * 0.02)
        self.cross_attention = OfficialCrossAttention(stem_cfg["modality_embed_dim"], stem_cfg["crossattn_heads"],
                                                      stem_cfg["crossattn_dim_head"], stem_cfg["crossattn_modality_dropout"])

    def compute_latent(self, x):
        feat = self(x)
        feat = feat.reshape(feat.shape[0], -1, feat.shape[-1])
        return self.cross_attention(self.tokens.repeat(len(feat), 1, 1), feat)


def official_sinusoid(position_start, position_end, d_hid):
    d_vec = (1. / torch.pow(10000, 2 * (torch.arange(d_hid) / 2).floor_() / d_hid)).unsqueeze(0).float()
    table = torch.arange(position_start, position_end).unsqueeze(1) * d_vec
    table[:, 0::2] = torch.sin(table[:, 0::2])
    table[:, 1::2] = torch.cos(table[:, 1::2])
    return table.unsqueeze(0)


class OfficialModel(nn.Module):
    """One domain of the official Policy: stems, heads, modality tokens, normaliser and trunk tensors."""

    def __init__(self, cfg, seed=0):
        super().__init__()
        torch.manual_seed(seed)
        self.cfg = cfg
        stem, head = cfg["stem"], cfg["head"]
        self.modalities = list(stem["modalities"])
        inputs = {"state": STATE_DIM, "image": 512}
        self.stems = nn.ModuleDict({f"{DOMAIN}_{m}": OfficialStem(inputs[m], stem, m) for m in self.modalities})
        self.heads = nn.ModuleDict({DOMAIN: OfficialMLP(head["input_dim"], head["output_dim"], head["widths"],
                                                        head["dropout"], head["tanh_end"], head["ln"])})
        self.modalities_tokens = nn.ParameterDict({m: nn.Parameter(torch.randn(1, 1, D) * 0.02) for m in self.modalities})
        with torch.no_grad():  # LayerNorms away from identity, so a misplaced one changes the result
            for name, p in self.named_parameters():
                if "net." in name:
                    p.add_(torch.randn_like(p) * 0.3)
        self.trunk = official_trunk_state(D, BLOCKS, prefix="trunk.trunk.", seed=seed)
        g = torch.Generator().manual_seed(seed + 1)
        self.norm = {k: (1 + torch.rand(dim, generator=g), torch.randn(dim, generator=g) * 0.1)
                     for k, dim in (("state", STATE_DIM), ("action", ACTION_DIM))}
        self.eval()

    def model_pth(self):
        state = {**self.state_dict(), **self.trunk}
        for key, (scale, offset) in self.norm.items():
            base = f"normalizer.{DOMAIN}.params_dict.{key}."
            state.update({base + "scale": scale, base + "offset": offset})
            state.update({base + f"input_stats.{s}": torch.zeros_like(scale) for s in ("min", "max", "mean", "std")})
        return state

    @torch.no_grad()
    def forward(self, data):
        """Policy.forward(domain, data): data {"state": (1, T, S), "image": (1, T, V, 49, 512)} -> (1, H*A)."""
        data = dict(data)
        scale, offset = self.norm["state"]
        data["state"] = (data["state"] * scale + offset)[:, :, None]  # preprocess_states
        feats = []
        for modality in self.modalities:  # stem_process
            shape = data[modality].shape
            pos = official_sinusoid(0, shape[1] * int(np.prod(shape[2:-1])), shape[-1])
            x = data[modality] + pos.repeat(shape[0], 1, 1).view(data[modality].shape)
            feats.append(self.stems[f"{DOMAIN}_{modality}"].compute_latent(x))
        tokens = torch.cat(feats, dim=-2)  # preprocess_tokens
        tokens = tokens + official_sinusoid(0, tokens.shape[1], D)
        tokens = official_forward(self.trunk, tokens, HEADS, prefix="trunk.trunk.")
        action = self.heads[DOMAIN](tokens.mean(dim=1))  # token_postprocessing "mean"
        scale, offset = self.norm["action"]
        return ((action.reshape(-1, ACTION_DIM) - offset) / scale).reshape(action.shape)  # unnormalize


def official_get_action(model, steps, observation_horizon, action_horizon, features=None):
    """The official get_action loop over an episode: a deque of the last T observations (not padded),
    a forward pass every `action_horizon` steps, then the chunk's actions in order."""
    history, actions = {"state": [], "image": []}, []
    openloop_traj_step = action_horizon - 1
    for t, state in enumerate(steps):
        history["state"].append(torch.as_tensor(state, dtype=torch.float32)[None, None])
        if features is not None:
            history["image"].append(features[t])
        for key in history:
            if len(history[key]) > observation_horizon:
                history[key].pop(0)
        data = {"state": torch.cat(history["state"], dim=1)}
        if features is not None:
            data["image"] = torch.stack(history["image"], dim=0).float()[None]
        if openloop_traj_step != action_horizon - 1:
            openloop_traj_step += 1
        else:
            action_traj = model(data).numpy()[0].reshape(-1, ACTION_DIM)
            openloop_traj_step = 0
        actions.append(action_traj[openloop_traj_step])
    return np.stack(actions)


# ---- config.yaml as the official code writes it ---------------------------------------------------
def official_cfg(horizon=4, observation_horizon=1, action_horizon=1, modalities=("image", "state"),
                 dropout=True, tanh_end=True, ln=True, widths=(48, 32, 24)):
    """The official config.yaml's structure, with its interpolations, shrunk to a small model."""
    return {
        "seed": 42,
        "output_dir": "${hydra:runtime.output_dir}",  # a Hydra run-time resolver, unknown outside Hydra
        "dataset": {"horizon": observation_horizon, "action_horizon": horizon, "observation_horizon": 1,
                    "normalize_state": True, "image_encoder": "resnet", "action_multiple_horizon": True,
                    "dataset_postfix": "_traj${dataset.episode_cnt}", "episode_cnt": 10},
        "network": {"_target_": "hpt.models.policy.Policy", "embed_dim": D, "num_blocks": BLOCKS,
                    "num_heads": HEADS, "drop_path": 0.1, "observation_horizon": "${dataset.horizon}",
                    "action_horizon": action_horizon, "token_postprocessing": "mean", "no_trunk": False},
        "stem": {"modalities": list(modalities), "modality_embed_dim": "${network.embed_dim}",
                 "normalize_state": "${dataset.normalize_state}", "image_encoder": "${dataset.image_encoder}",
                 "crossattn_dim_head": 16, "crossattn_heads": 2, "crossattn_modality_dropout": 0.1,
                 "observation_horizon": "${dataset.observation_horizon}", "crossattn_latent": {"image": 6, "state": 6},
                 "image": {"_target_": "hpt.models.policy_stem.MLP", "input_dim": 512,
                           "output_dim": "${network.embed_dim}", "widths": [40], "num_of_copy": 1},
                 "state": {"_target_": "hpt.models.policy_stem.MLP", "input_dim": STATE_DIM,
                           "output_dim": "${network.embed_dim}", "widths": [40]}},
        "head": {"_target_": "hpt.models.policy_head.MLP", "input_dim": "${network.embed_dim}", "tanh_end": tanh_end,
                 "output_dim": ACTION_DIM * horizon, "widths": list(widths), "normalize_action": "${head.tanh_end}",
                 "dropout": dropout, "ln": ln},
        "lr_scheduler": {"T_max": "${train.total_epochs}"}, "train": {"total_epochs": 500},
    }


def write_official_model(directory, cfg, seed=0):
    """config.yaml by OmegaConf.save (interpolations kept), model.pth of random official weights."""
    directory.mkdir(parents=True, exist_ok=True)
    conf = OmegaConf.create(cfg)
    OmegaConf.save(conf, directory / "config.yaml")
    assert "${dataset.horizon}" in (directory / "config.yaml").read_text()
    model = OfficialModel({k: OmegaConf.to_container(conf[k], resolve=True) for k in ("stem", "head")}, seed)
    torch.save(model.model_pth(), directory / "model.pth")
    return model


@pytest.fixture(scope="module")
def resnet_weights(tmp_path_factory):
    """A torchvision-layout ResNet18 file whose features stay of order one (He-scaled convolutions,
    identity BatchNorms), so image tokens do not saturate the policy."""
    g = torch.Generator().manual_seed(0)
    state = {}
    for k, shape in torchvision_resnet18_shapes().items():
        if k.endswith("num_batches_tracked"):
            state[k] = torch.tensor(0)
        elif len(shape) == 4:
            state[k] = torch.randn(shape, generator=g) * (2.0 / np.prod(shape[1:])) ** 0.5
        elif k.endswith(("running_var", ".weight")) and "fc" not in k:
            state[k] = torch.ones(shape)
        else:
            state[k] = torch.randn(shape, generator=g) * 0.01
    path = tmp_path_factory.mktemp("resnet") / "resnet18.pth"
    torch.save(state, path)
    return str(path)


def episode(steps=7, seed=0):
    return np.random.default_rng(seed).normal(size=(steps, STATE_DIM)).astype(np.float32)


def frames(steps=7, size=128, seed=1):
    return np.random.default_rng(seed).integers(0, 256, (steps, size, size, 3), dtype=np.uint8)


def act_episode(policy, states, images=None):
    policy.reset()
    out = []
    for t, s in enumerate(states):
        obs = {"state": s[None]}
        if images is not None:
            obs["images"] = {"image": images[t][None]}
        out.append(policy.act(obs, DOMAIN)[0])
    return np.stack(out)


@pytest.mark.parametrize("head", [dict(dropout=True, tanh_end=True, ln=True), dict(dropout=False, tanh_end=False, ln=True),
                                  dict(dropout=True, tanh_end=False, ln=False)], ids=["official", "no-dropout-tanh", "no-ln"])
def test_an_omegaconf_config_with_interpolations_loads_and_acts_as_the_official_forward(tmp_path, head):
    cfg = official_cfg(modalities=["state"], **head)
    model = write_official_model(tmp_path / "m", cfg)
    policy = load_official_model(tmp_path / "m")
    c = policy.config
    assert (c.embed_dim, c.num_blocks, c.stem_tokens, c.crossattn_heads, c.head_widths) == (D, BLOCKS, 6, 2, [48, 32, 24])
    assert (c.head_dropout, c.head_tanh, c.head_ln) == (head["dropout"], head["tanh_end"], head["ln"])
    assert c.execution.label == "replan:1"
    states = episode()
    ours = act_episode(policy, states)
    assert np.allclose(ours, official_get_action(model, states, 1, 1), atol=1e-5)


@pytest.mark.parametrize("observation_horizon,action_horizon", [(1, 1), (3, 1), (2, 3)])
def test_re_planning_gives_the_official_get_action_sequence(tmp_path, observation_horizon, action_horizon):
    cfg = official_cfg(horizon=4, observation_horizon=observation_horizon, action_horizon=action_horizon,
                       modalities=["state"])
    model = write_official_model(tmp_path / "m", cfg, seed=3)
    policy = load_official_model(tmp_path / "m")
    assert policy.execution.label == f"replan:{action_horizon}"
    states = episode(9, seed=4)
    want = official_get_action(model, states, observation_horizon, action_horizon)
    assert np.allclose(act_episode(policy, states), want, atol=1e-5)
    if action_horizon == 1:  # our own default (half the chunk open-loop) is not the official sequence
        policy.set_execution("replan:2")
        assert not np.allclose(act_episode(policy, states), want, atol=1e-3)


@pytest.mark.parametrize("modalities", [["image", "state"], ["state", "image"]])
def test_stem_order_and_224px_resize_follow_the_official_code(tmp_path, resnet_weights, modalities):
    model = write_official_model(tmp_path / "m", official_cfg(modalities=modalities), seed=5)
    policy = load_official_model(tmp_path / "m", encoder_weights=resnet_weights)
    assert policy.config.modalities == modalities
    states, small = episode(3, seed=6), frames(3, 128)
    resized = np.stack([cv2.resize(f, (224, 224)) for f in small])  # normalize_image_numpy's resize
    ours = act_episode(policy, states, small)
    assert np.allclose(ours, act_episode(policy, states, resized), atol=1e-6)
    with torch.no_grad():  # ResNet18 feature map of each 224 px frame: 7 x 7 = 49 tokens of 512
        feats = [policy.encode_images(torch.from_numpy(f[None])) for f in resized]
    assert feats[0].shape == (1, 49, 512)
    assert np.allclose(ours, official_get_action(model, states, 1, 1, features=feats), atol=1e-5)


def test_unsupported_official_settings_are_refused_by_name(tmp_path):
    cfg = official_cfg(modalities=["state"])
    write_official_model(tmp_path / "m", cfg)
    cfg["network"]["token_postprocessing"] = "max"
    OmegaConf.save(OmegaConf.create(cfg), tmp_path / "m" / "config.yaml")
    with pytest.raises(ValueError, match="network.token_postprocessing = 'max' is not supported"):
        load_official_model(tmp_path / "m")
    cfg["network"]["token_postprocessing"] = "mean"
    cfg["network"]["embed_dim"] = "${dataset.missing}"
    OmegaConf.save(OmegaConf.create(cfg), tmp_path / "m" / "config.yaml")
    with pytest.raises(ValueError, match="section 'network' does not resolve"):
        load_official_model(tmp_path / "m")


def test_an_official_model_saved_as_a_farm_checkpoint_keeps_the_official_behaviour(tmp_path):
    from hpt.policy import Policy

    model = write_official_model(tmp_path / "m", official_cfg(modalities=["state"], observation_horizon=2), seed=7)
    load_official_model(tmp_path / "m").save(tmp_path / "farm")
    again = Policy.load(tmp_path / "farm")
    assert again.execution.label == "replan:1" and not again.config.pad_history
    states = episode(5, seed=8)
    assert np.allclose(act_episode(again, states), official_get_action(model, states, 2, 1), atol=1e-5)

"""`farm train`: pre-train HPT on farm datasets, or transfer a pre-trained trunk to new embodiments."""
from __future__ import annotations

import json

NAME = "train"
HELP = "train an HPT policy on one or more farm datasets (pre-training, transfer, resume)"


def add_arguments(parser) -> None:
    from hpt.config import TRUNK_SIZES
    from hpt.heads import HEADS

    p = parser
    p.add_argument("--data", action="append", required=True, metavar="DIR",
                   help="dataset directory, or a `farm generate --out` directory of several (repeatable; one stem and head per embodiment)")
    p.add_argument("--out", required=True, metavar="CKPT", help="checkpoint directory to write")
    p.add_argument("--model", default="small", choices=list(TRUNK_SIZES), help="trunk size (default small)")
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--lr", type=float, default=1e-4)
    p.add_argument("--weight-decay", type=float, default=1e-4)
    p.add_argument("--warmup-steps", type=int, default=None, help="default: 10%% of --steps, at most 1000")
    p.add_argument("--grad-clip", type=float, default=1.0, help="max gradient norm; 0 disables clipping")
    p.add_argument("--val-every", type=int, default=200, help="validation loss on held-out episodes every N steps")
    p.add_argument("--save-every", type=int, default=1000)
    p.add_argument("--init", metavar="CKPT", help="pre-trained checkpoint: ours, or official (trunk.pth + config.yaml)")
    p.add_argument("--freeze-trunk", action="store_true", help="train only stems and heads (needs --init)")
    p.add_argument("--no-trunk", action="store_true", help="baseline: stem -> head, no trunk")
    p.add_argument("--head", default="mlp", choices=list(HEADS),
                   help="action head (hpt.heads: one class per head, registered with @register_head)")
    p.add_argument("--head-option", action="append", default=[], metavar="KEY=VALUE",
                   help="a setting of the head's config, VALUE in JSON (repeatable), e.g. inference_steps=20")
    p.add_argument("--encoder", default="resnet18", help="vision encoder: resnet18 (frozen, ImageNet), cnn, keypoints (spatial softmax), none")
    p.add_argument("--encoder-weights", metavar="FILE", help="resnet18-f37072fd.pth when not in the torch hub cache")
    p.add_argument("--pooling", default="mean", choices=["mean", "action_token"])
    p.add_argument("--obs-horizon", type=int, default=2, help="observation history T")
    p.add_argument("--action-horizon", type=int, default=8, help="predicted action chunk H")
    p.add_argument("--num-blocks", type=int, default=None, help="override the trunk depth (tiny models)")
    p.add_argument("--device", default=None, help="cpu, cuda, cuda:1 (default: cuda when present)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None,
                   help="torch CPU threads (default: the cores the last minute left idle, at least 1)")
    p.add_argument("--augment", default=None, choices=["none", "shift"],
                   help="training image augmentation: shift = random 4 px shift per sample and camera "
                        "(default: shift with a trainable encoder such as cnn, none otherwise)")
    p.add_argument("--resume", action="store_true", help="continue --out from its train_state.pt")
    p.add_argument("--no-tensorboard", action="store_true",
                   help="no TensorBoard event files (default: written in --out; `tensorboard --logdir CKPT`)")
    p.add_argument("--wandb", action="store_true",
                   help="also log to Weights & Biases (needs `pip install wandb`; WANDB_MODE=offline works)")
    p.add_argument("--wandb-project", default="hpt-farm", metavar="NAME", help="W&B project (default hpt-farm)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--export-trunk", metavar="DIR", help="also write the trained trunk as an official trunk.pth + config.yaml")


def parse_options(items: list[str], flag: str) -> dict:
    """`KEY=VALUE` strings as a dict; VALUE is read as JSON (20, true, [512,256]), else kept as text."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"{flag} {item!r}: write KEY=VALUE, e.g. {flag} inference_steps=20")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def run(args) -> int:
    from hpt.data import expand_dataset_dirs
    from hpt.train import TrainConfig, train

    cfg = TrainConfig(
        data=expand_dataset_dirs(args.data), out=args.out, model=args.model, steps=args.steps,
        batch_size=args.batch_size, lr=args.lr,
        weight_decay=args.weight_decay, warmup_steps=args.warmup_steps, grad_clip=args.grad_clip or None,
        val_every=args.val_every, save_every=args.save_every, seed=args.seed, device=args.device, init=args.init,
        freeze_trunk=args.freeze_trunk, no_trunk=args.no_trunk, head=args.head,
        head_options=parse_options(args.head_option, "--head-option"), encoder=args.encoder,
        encoder_weights=args.encoder_weights, pooling=args.pooling, observation_horizon=args.obs_horizon,
        action_horizon=args.action_horizon, num_blocks=args.num_blocks, resume=args.resume,
        progress=not args.no_progress, threads=args.threads, augment=args.augment,
        tensorboard=not args.no_tensorboard, wandb=args.wandb, wandb_project=args.wandb_project,
    )
    summary = train(cfg)
    if args.export_trunk:
        from hpt import Policy
        from hpt.official import export_official_trunk

        export_official_trunk(Policy.load(args.out, "cpu", optimize=None).trunk["trunk"], args.export_trunk)
        summary["exported_trunk"] = args.export_trunk
    print(json.dumps(summary))
    return 0

"""An HPT checkpoint directory from `farm train` (official weights too, once saved as one), served by a
PolicyServer actor that batches the steps of every env running it."""
from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

from evaluation.policies import PolicyKind, PolicyMismatch, PolicyRef, register_policy

# Not part of what a checkpoint acts with: optimizer state (often the largest file) and the lock a
# running or killed `farm train` leaves in its --out.
CHECKPOINT_SKIP = {"train_state.pt", ".lock"}


@register_policy
class CheckpointKind(PolicyKind):
    """A directory with config.json, model.safetensors and normalizers.json."""

    name = "checkpoint"
    form = "a checkpoint directory with config.json (e.g. the --out of `farm train`)"
    has_training_seeds = True

    def parse(self, text: str, execution: str | None) -> PolicyRef | None:
        path = Path(text).expanduser()
        if not path.is_dir() or not (path / "config.json").exists():
            return None
        return load_checkpoint_ref(path, execution)

    def check_fits(self, ref: PolicyRef, env_spec) -> None:
        emb = env_spec.embodiment
        have = ref.embodiments.get(emb.domain)
        if have is None:
            raise PolicyMismatch(
                f"checkpoint {ref.name!r} has no stem/head for embodiment {emb.domain!r} (env {env_spec.id}); "
                f"it was trained on {sorted(ref.embodiments)}. Train or fine-tune it on {emb.domain} data"
            )
        for what, ours in (("state_dim", emb.state_dim), ("action_dim", emb.action_dim)):
            if int(have.get(what, -1)) != ours:
                raise PolicyMismatch(
                    f"checkpoint {ref.name!r} expects {what}={have.get(what)} for {emb.domain}, "
                    f"env {env_spec.id} has {what}={ours}; the checkpoint was trained on a different "
                    f"{'proprioception' if what == 'state_dim' else 'action space'} definition"
                )
        cameras, _ = self.image_config(ref, emb.domain)
        missing = [c for c in cameras if c not in emb.cameras]
        if missing:
            raise PolicyMismatch(
                f"checkpoint {ref.name!r} uses camera(s) {missing} for {emb.domain}, "
                f"env {env_spec.id} has cameras {list(emb.cameras)}"
            )

    def image_config(self, ref: PolicyRef, domain: str) -> tuple[list[str], int | None]:
        """The cameras and image size it was trained with on `domain` (None too when it resizes frames)."""
        emb = ref.embodiments.get(domain, {})
        return list(emb.get("cameras") or []), None if ref.resizes_images else emb.get("image_size")

    def identity(self, ref: PolicyRef) -> dict[str, Any]:
        return {"kind": ref.kind, "sha256": ref.sha256, "execution": ref.execution}

    def server_payload(self, ref: PolicyRef) -> dict[str, bytes]:
        # The checkpoint travels as bytes through the object store (put once), so servers on other
        # nodes need no shared filesystem.
        return {f.name: f.read_bytes() for f in checkpoint_files(Path(ref.path))}

    def load_adapter(self, payload: dict[str, bytes], device: str | None, execution: str | None) -> "HptAdapter":
        import tempfile

        from hpt.policy import Policy  # by module, as in load_checkpoint_ref

        directory = Path(tempfile.mkdtemp(prefix="farm-ckpt-"))
        for name, data in payload.items():
            (directory / name).write_bytes(data)
        return HptAdapter(Policy.load(str(directory), device=device, execution=execution))  # None: its own


class HptAdapter:
    """hpt.Policy behind the served-policy interface: per-slot histories and chunk execution are its own."""

    def __init__(self, policy):
        self.policy = policy

    def reset(self, episodes: list[dict[str, Any]]) -> None:
        self.policy.reset(slots=[e["slot"] for e in episodes])

    def act(self, obs: dict[str, Any], episodes: list[dict[str, Any]]):
        return self.policy.act(obs, episodes[0]["domain"], slots=[e["slot"] for e in episodes])


def load_checkpoint_ref(path: Path, execution: str | None = None) -> PolicyRef:
    """Read a checkpoint's embodiments (and check `execution` fits its chunks) through hpt's loader,
    before any simulator starts."""
    from evaluation.policies import policy_kinds

    try:
        # hpt.Policy by its module: `import hpt` alone can resolve to a bare namespace package in an
        # editable install made before hpt/__init__.py existed.
        from hpt.policy import Policy
    except ImportError as exc:
        raise ImportError(f"evaluating checkpoint {str(path)!r} needs the hpt package: {exc}") from None
    try:
        policy = Policy.load(str(path), device="cpu", execution=execution)
    except ValueError as exc:
        if execution is None or "execution" not in str(exc):
            raise
        raise ValueError(f"--execution {execution}: checkpoint {str(path)!r}: {exc}") from None
    embodiments = {d: dict(v) for d, v in policy.embodiments.items()}
    name = path.resolve().name
    if name in {k.name for k in policy_kinds() if k.exact}:
        raise ValueError(f"checkpoint directory {str(path)!r} is named like a built-in policy; rename it")
    return PolicyRef(name=name, kind=CheckpointKind.name, path=str(path.resolve()), embodiments=embodiments,
                     sha256=checkpoint_digest(path), execution=policy.execution.label,
                     resizes_images=policy.config.resize_images)


def checkpoint_digest(path: Path) -> str:
    """sha256 over the files a checkpoint acts with (names and contents)."""
    digest = hashlib.sha256()
    for file in checkpoint_files(path):
        digest.update(file.name.encode())
        digest.update(file.read_bytes())
    return digest.hexdigest()


def checkpoint_files(path: Path) -> list[Path]:
    """The files of a checkpoint directory that its identity and its policy server are made of."""
    return sorted(p for p in Path(path).iterdir() if p.is_file() and p.name not in CHECKPOINT_SKIP)

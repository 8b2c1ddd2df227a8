"""Checkpoint directories: config.json, model.safetensors, normalizers.json, train_state.pt (optional).

Nothing in a checkpoint is code: the weights are safetensors, the config and normalisers JSON, and
train_state.pt (optimiser and scheduler state: tensors, numbers, strings, lists, dicts) is read by
torch's weights-only loader, which refuses any other object instead of building it. Every reader
here turns a damaged or foreign file into a ValueError naming the file and what to do.
"""
from __future__ import annotations

import json
import os
import types
import typing
from dataclasses import fields, is_dataclass
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file, save_file

from generators.dataset.atomic import atomic_path
from hpt.config import ModelConfig
from hpt.heads import head_class
from hpt.normalizer import Normalizer
from hpt.tensor_files import CheckpointMismatch, check_keys, torch_load_safely

FORMAT = "hpt-farm-policy"
FORMAT_VERSION = 1
CONFIG, WEIGHTS, NORMALIZERS, TRAIN_STATE = "config.json", "model.safetensors", "normalizers.json", "train_state.pt"


def _write_atomic(path: Path, write) -> None:
    with atomic_path(path) as tmp:
        write(tmp)


def save_checkpoint(policy, directory: str | os.PathLike, train_state: dict[str, Any] | None = None,
                    trained_on: dict[str, Any] | None = None) -> Path:
    """Write the policy (and optionally the optimiser/scheduler state) to `directory`; `trained_on`
    (hpt.provenance) goes into config.json."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().contiguous().cpu() for k, v in policy.state_dict().items()}
    _write_atomic(d / WEIGHTS, lambda p: save_file(state, str(p), metadata={"format": FORMAT}))
    norms = {dom: {k: n.to_json() for k, n in v.items()} for dom, v in policy.normalizers.items()}
    _write_atomic(d / NORMALIZERS, lambda p: p.write_text(json.dumps(norms, indent=1)))
    if train_state is not None:
        _write_atomic(d / TRAIN_STATE, lambda p: torch.save(train_state, p))
    # config.json last: a directory with a config.json is a complete checkpoint.
    config = {"format": FORMAT, "format_version": FORMAT_VERSION, "model": policy.config.to_json()}
    if trained_on is not None:
        config["trained_on"] = trained_on
    _write_atomic(d / CONFIG, lambda p: p.write_text(json.dumps(config, indent=1)))
    return d


def damaged(directory: str | os.PathLike) -> str:
    """What to do about a damaged file of checkpoint `directory`."""
    return (f"copy the checkpoint {directory} again from where it came from, or re-run the `farm train` "
            "that wrote it")


def _read_json(path: Path, fix: str) -> dict[str, Any]:
    """A JSON object from `path`, or ValueError naming the file and `fix`."""
    try:
        data = json.loads(path.read_bytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: not valid JSON ({exc}); {fix}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: holds a JSON {type(data).__name__}, not an object; {fix}")
    return data


def _type_problem(value: Any, hint: Any, where: str) -> str | None:
    """Why `value` (read from JSON) is not of type `hint`, or None when it is."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        problems = [_type_problem(value, a, where) for a in args]
        return None if None in problems else next(p for p in problems if p)
    if is_dataclass(hint):
        return _fields_problem(value, hint, where)
    if origin in (list, tuple):  # JSON has no tuples
        if not isinstance(value, list):
            return f"{where} is {value!r}, expected a list"
        if origin is tuple:
            return None
        problems = (_type_problem(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        return next((p for p in problems if p), None)
    if origin is dict:
        if not isinstance(value, dict):
            return f"{where} is {value!r}, expected an object"
        problems = (_type_problem(v, args[1], f"{where}.{k}") for k, v in value.items())
        return next((p for p in problems if p), None)
    if hint is Any or not isinstance(hint, type):
        return None  # a form this check does not know (Literal, ...): ModelConfig's own checks judge it
    expected = {float: (int, float)}.get(hint, (hint,))
    if isinstance(value, bool) and hint is not bool or not isinstance(value, expected):
        return f"{where} is {value!r} ({type(value).__name__}), expected {getattr(hint, '__name__', hint)}"
    return None


def _fields_problem(value: Any, cls: type, where: str) -> str | None:
    """The first field of `value` (a JSON object for dataclass `cls`) with the wrong type."""
    if not isinstance(value, dict):
        return f"{where} is {value!r}, expected an object"
    hints = typing.get_type_hints(cls)
    problems = (_type_problem(value[f.name], hints[f.name], f"{where}.{f.name}")
                for f in fields(cls) if f.name in value)
    return next((p for p in problems if p), None)


def read_config(directory: str | os.PathLike) -> ModelConfig:
    """The ModelConfig of checkpoint `directory`, every field checked against its type."""
    path = Path(directory) / CONFIG
    if not path.is_file():
        raise FileNotFoundError(f"{path}: missing; {directory} is not an HPT checkpoint directory (farm train --out writes one)")
    data = _read_json(path, damaged(directory))
    if data.get("format") != FORMAT:
        raise ValueError(f"{path}: format {data.get('format')!r} is not {FORMAT!r}")
    model = data.get("model")
    try:
        if isinstance(model, dict):
            model = ModelConfig.upgrade_json(model)  # flat head fields of older checkpoints: nested
        problem = _fields_problem(model, ModelConfig, "model") or head_problem(model.get("head"), "model.head")
        if problem:
            raise ValueError(f"{problem}; {damaged(directory)}")
        return ModelConfig.from_json(model)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


def head_problem(head: Any, where: str) -> str | None:
    """The first setting of a head's JSON form ({"kind": ..., settings}) with the wrong type for its
    head's Config, named `where`.<setting>."""
    if not isinstance(head, dict):
        return None  # absent or a name: the head's defaults
    return _fields_problem(head, head_class(head.get("kind")).Config, where)


def read_normalizers(directory: str | os.PathLike) -> dict[str, dict[str, Normalizer]]:
    """Per-embodiment state/action normalisers of checkpoint `directory`."""
    path = Path(directory) / NORMALIZERS
    if not path.is_file():
        raise FileNotFoundError(f"{path}: missing; {damaged(directory)}")
    data = _read_json(path, damaged(directory))
    try:
        return {dom: {k: Normalizer.from_json(n) for k, n in v.items()} for dom, v in data.items()}
    except (AttributeError, KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{path}: not per-embodiment normalisers ({type(exc).__name__}: {exc}); "
                         f"{damaged(directory)}") from None


def check_weights(directory: str | os.PathLike) -> None:
    """Read model.safetensors' header (cheap): a truncated or foreign file raises ValueError naming it."""
    path = Path(directory) / WEIGHTS
    try:
        with safe_open(str(path), "pt"):
            pass
    except (SafetensorError, OSError) as exc:
        raise ValueError(f"{path}: not a readable safetensors file ({exc}); {damaged(directory)}") from None


def check_checkpoint(directory: str | os.PathLike) -> None:
    """Read config.json, normalizers.json and model.safetensors' header of `directory` (cheap), so a
    damaged checkpoint is refused, naming its file, before any data is loaded."""
    read_config(directory)
    read_normalizers(directory)
    check_weights(directory)


def check_weights_fit(module: torch.nn.Module, state: dict[str, torch.Tensor],
                      directory: str | os.PathLike) -> None:
    """Every tensor of `state` (read from `directory`) by name and shape against `module`, before
    loading: load_state_dict reports a mis-shaped tensor as a bare RuntimeError."""
    try:
        check_keys(module.state_dict(), state, str(Path(directory) / WEIGHTS), "its config.json")
    except CheckpointMismatch as exc:
        raise CheckpointMismatch(f"{exc}; {damaged(directory)}") from None


def read_weights(directory: str | os.PathLike) -> dict[str, torch.Tensor]:
    """Every tensor of model.safetensors, or ValueError naming the file."""
    check_weights(directory)
    path = Path(directory) / WEIGHTS
    try:
        return load_file(str(path))
    except (SafetensorError, OSError) as exc:
        raise ValueError(f"{path}: not a readable safetensors file ({exc}); {damaged(directory)}") from None


def pick_device(device: str | torch.device | None) -> torch.device:
    """`device`, or CUDA when present and CPU otherwise when None."""
    if device is None:
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


def load_train_state(directory: str | os.PathLike) -> dict[str, Any] | None:
    """The optimiser/scheduler state `farm train --resume` continues from, or None if there is none."""
    path = Path(directory) / TRAIN_STATE
    if not path.is_file():
        return None
    fix = (f"to go on from the checkpoint's weights, train into a new --out with --init {directory}; "
           f"or {damaged(directory)}")
    state = torch_load_safely(path, fix)
    kinds = {"step": int, "optimizer": dict, "scheduler": dict}
    if not isinstance(state, dict) or not all(isinstance(state.get(k), t) for k, t in kinds.items()):
        raise ValueError(f"{path}: not a train state (a dict with step, optimizer, scheduler); {fix}")
    return state

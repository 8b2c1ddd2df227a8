"""Optimised inference for closed-loop rollouts: the policy's predict, traced or compiled per input shape.

"trace" (TorchScript trace, frozen and optimised for inference) builds in about a second and removes most per-op Python
overhead, which dominates small batches on CPU; "compile" (torch.compile) fuses kernels further but
takes minutes to build on a small CPU, so it pays off on GPUs and long evaluations. Every optimised
function is checked against the eager output once; on any failure it falls back to eager, so an
optimisation can make a policy faster but never wrong. Weights are frozen into traced functions:
`Policy.train()` drops them.
"""
from __future__ import annotations

import warnings

import torch
from torch import nn

MODES = ("trace", "compile")
CHECK_ATOL = 1e-4


class _Predict(nn.Module):
    def __init__(self, policy, domain: str):
        super().__init__()
        self.policy, self.domain = policy, domain

    def forward(self, state: torch.Tensor, images: torch.Tensor | None = None) -> torch.Tensor:
        return self.policy.predict_eager(self.domain, state, images)


class FastInference:
    """Per (domain, input shapes, device) optimised predict functions."""

    def __init__(self, mode: str):
        if mode not in MODES:
            raise ValueError(f"unknown inference optimisation {mode!r}; choose one of {', '.join(MODES)}")
        self.mode = mode
        self.functions: dict[tuple, object] = {}
        self.failed: dict[tuple, str] = {}

    def clear(self) -> None:
        self.functions.clear()

    def __call__(self, policy, domain: str, state: torch.Tensor, images: torch.Tensor | None):
        if policy.heads[domain].iterative:
            return None  # iterative sampling stays eager
        key = (domain, tuple(state.shape), None if images is None else (tuple(images.shape), images.dtype), str(state.device))
        if key in self.failed:
            return None
        fn = self.functions.get(key) or self._build(policy, domain, key, state, images)
        if fn is None:
            return None
        return fn(state) if images is None else fn(state, images)

    def encode(self, encoder: nn.Module, images: torch.Tensor):
        """Optimised frozen-encoder features of flat uint8 images (N, H, W, 3), or None to stay eager."""
        key = ("encoder", tuple(images.shape), str(images.device))
        if key in self.failed:
            return None
        fn = self.functions.get(key) or self._build_module(encoder.eval(), key, (images,), "the vision encoder")
        return None if fn is None else fn(images)

    def _build(self, policy, domain, key, state, images):
        module = _Predict(policy, domain).eval()
        args = (state,) if images is None else (state, images)
        return self._build_module(module, key, args, domain)

    def _build_module(self, module, key, args, what: str):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # TorchScript's deprecation notices
                if self.mode == "trace":
                    # optimize_for_inference freezes the weights and moves linears to fused oneDNN kernels.
                    fn = torch.jit.optimize_for_inference(torch.jit.trace(module, args, check_trace=False))
                else:
                    fn = torch.compile(module, dynamic=False)
                got, want = fn(*args), module(*args)
            if not torch.allclose(got, want, atol=CHECK_ATOL, rtol=CHECK_ATOL):
                raise RuntimeError(f"optimised output differs from eager by {(got - want).abs().max().item():.2e}")
        except Exception as exc:  # noqa: BLE001 - any failure means: stay eager for these shapes
            self.failed[key] = str(exc)
            warnings.warn(f"{self.mode} inference unavailable for {what} {key[1]}: {exc}; running eager")
            return None
        self.functions[key] = fn
        return fn

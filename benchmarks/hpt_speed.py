"""HPT policy-step latency/throughput and training samples/s, ours against the official way.

    .venv/bin/python benchmarks/hpt_speed.py [--sizes small base] [--batches 1 8 64] [--compile]

For HPT-small and HPT-base (one embodiment: 8-d state, 4-d actions, one 128 px camera, T=2, H=8):
- "features": one policy step from precomputed ResNet18 features (the trunk and stems dominate);
- "encoder": the vision encoder in the loop (the new frame encoded, history features reused).
Implementations on the same weights: "official" (eager nn.MultiheadAttention with add_bias_kv on
sequence-first tokens, einsum-style cross-attention, no_grad), "fused" (SDPA, inference_mode),
"traced" (hpt.fast trace), and "compiled" with --compile. Outputs are checked equal to the official
way (max abs difference reported, must be <= 1e-5). On CPU, latency is CPU time per step with one
thread (robust on a machine shared with other jobs); wall time is reported beside it. Prints JSON.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import torch

from hpt.config import EmbodimentConfig, ModelConfig
from hpt.policy import Policy

DOMAIN = "bench_arm"
TOLERANCE = 1e-5


def build(size: str, image_size: int, device: torch.device) -> Policy:
    emb = {DOMAIN: EmbodimentConfig(state_dim=8, action_dim=4, cameras=["front"], image_size=image_size)}
    # Random ResNet18 weights: the speed is that of the ImageNet ones (no weights file needed here).
    return Policy(ModelConfig(size=size, encoder="resnet18", embodiments=emb), pretrained_encoder=False).to(device).eval()


def timed(fn, device: torch.device, reps: int) -> dict[str, float]:
    for _ in range(3):
        fn()
    cpu, wall = [], []
    for _ in range(reps):
        if device.type == "cuda":
            torch.cuda.synchronize()
        w, c = time.perf_counter(), time.process_time()
        fn()
        if device.type == "cuda":
            torch.cuda.synchronize()
        wall.append(time.perf_counter() - w)
        cpu.append(time.process_time() - c)
    return {"wall_ms": 1e3 * statistics.median(wall), "cpu_ms": 1e3 * statistics.median(cpu)}


def step_functions(policy: Policy, state, feats, frame, compile_too: bool):
    """name -> (context, fn) computing one policy step; "official" first."""
    def official():
        policy.fast = None
        with torch.no_grad():
            return policy.predict_eager(DOMAIN, state, feats if frame is None else with_new_frame(policy, feats, frame,
                                                                                                 reference=True),
                                        reference=True)

    def ours(fast):
        def step():
            with torch.inference_mode():
                policy.fast = fast
                f = feats if frame is None else with_new_frame(policy, feats, frame)
                return policy.predict(DOMAIN, state, f)
        return step

    from hpt.fast import FastInference

    fns = {"official": official, "fused": ours(None), "traced": ours(FastInference("trace"))}
    if compile_too:
        fns["compiled"] = ours(FastInference("compile"))
    return fns


def with_new_frame(policy: Policy, feats: torch.Tensor, frame: torch.Tensor, reference: bool = False) -> torch.Tensor:
    """History features with the newest step replaced by the encoded new frame (what a rollout step does)."""
    new = policy.encode_images(frame)  # (B, V, L, C)
    return torch.cat([feats[:, :-1], new[:, None]], dim=1)


def bench_size(size: str, batches: list[int], image_size: int, device: torch.device, reps: int, compile_too: bool):
    policy = build(size, image_size, device)
    t = policy.config.observation_horizon
    tokens = policy.encoders["image"].num_tokens(image_size)
    rows = []
    for b in batches:
        g = torch.Generator().manual_seed(b)
        state = torch.randn(b, t, 8, generator=g).to(device)
        feats = torch.randn(b, t, 1, tokens, 512, generator=g).to(device)
        frame = torch.randint(0, 255, (b, 1, image_size, image_size, 3), dtype=torch.uint8, generator=g).to(device)
        for mode, fr in (("features", None), ("encoder", frame)):
            fns = step_functions(policy, state, feats, fr, compile_too)
            ref = fns["official"]()
            for impl, fn in fns.items():
                diff = (fn() - ref).abs().max().item()
                r = timed(fn, device, max(3, reps // max(1, b // 8)))
                lat = r["cpu_ms"] if device.type == "cpu" else r["wall_ms"]
                rows.append({"size": size, "mode": mode, "batch": b, "impl": impl, **{k: round(v, 3) for k, v in r.items()},
                             "steps_per_s": round(1e3 / lat, 1), "env_steps_per_s": round(b * 1e3 / lat, 1),
                             "max_abs_diff": diff, "equal": diff <= TOLERANCE})
    policy.fast = None
    return rows, training_rate(policy, tokens, device, reps)


def training_rate(policy: Policy, tokens: int, device: torch.device, reps: int, batch: int = 32) -> dict[str, float]:
    """Training samples/s from precomputed features (forward, backward, AdamW step)."""
    policy.train()
    opt = torch.optim.AdamW([p for p in policy.parameters() if p.requires_grad], lr=1e-4)
    t, h = policy.config.observation_horizon, policy.config.action_horizon
    data = {"state": torch.randn(batch, t, 8, device=device), "images": torch.randn(batch, t, 1, tokens, 512, device=device),
            "action": torch.rand(batch, h, 4, device=device)}

    def step():
        loss = policy.compute_loss(DOMAIN, data)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    r = timed(step, device, max(3, reps // 4))
    policy.eval()
    lat = r["cpu_ms"] if device.type == "cpu" else r["wall_ms"]
    return {"batch": batch, **{k: round(v, 2) for k, v in r.items()}, "samples_per_s": round(batch * 1e3 / lat, 1)}


def summary(rows: list[dict]) -> dict[str, dict]:
    """Speed-up over the official way, per size/mode/batch, for each of our implementations."""
    out: dict[str, dict] = {}
    for r in rows:
        if r["impl"] == "official":
            continue
        ref = next(x for x in rows if x["impl"] == "official" and x["size"] == r["size"] and x["mode"] == r["mode"]
                   and x["batch"] == r["batch"])
        lat_key = "cpu_ms" if r.get("cpu_timing") else "wall_ms"
        out.setdefault(f"{r['size']}/{r['mode']}/b{r['batch']}", {})[r["impl"]] = round(ref[lat_key] / r[lat_key], 2)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", nargs="+", default=["small", "base"])
    p.add_argument("--batches", nargs="+", type=int, default=[1, 8, 64])
    p.add_argument("--image-size", type=int, default=128)
    p.add_argument("--reps", type=int, default=30)
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (1: robust timing on a shared machine)")
    p.add_argument("--device", default=None, help="cpu or cuda (default: cuda when present)")
    p.add_argument("--compile", action="store_true", help="also time torch.compile (minutes to build on CPU)")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device(args.device or ("cuda" if torch.cuda.is_available() else "cpu"))
    rows, train = [], {}
    for size in args.sizes:
        r, train[size] = bench_size(size, args.batches, args.image_size, device, args.reps, args.compile)
        rows += r
    for r in rows:
        r["cpu_timing"] = device.type == "cpu"
    report = {
        "device": torch.cuda.get_device_name(device) if device.type == "cuda" else platform.processor() or "cpu",
        "torch": torch.__version__, "threads": torch.get_num_threads(), "load_avg": os.getloadavg(),
        "latency": "cpu time per step (median)" if device.type == "cpu" else "wall time per step (median)",
        "all_equal_to_official": all(r["equal"] for r in rows),
        "speedup_over_official": summary(rows), "training": train, "steps": rows,
    }
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()

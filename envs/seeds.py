"""Seed ranges: which episode seeds are for generating data, choosing settings and measuring.

An episode's initial state is a function of its seed, so a policy scored on the seeds of its own
demonstrations is scored in-sample. The farm's commands therefore start from disjoint bases:

- `GENERATION_SEED_BASE` (0): the default of `farm generate --seed` (attempt k uses seed 0 + k).
- `VALIDATION_SEED_BASE` (500_000): for choosing settings (steps, model size, data mix) by their
  success rate: `farm eval --seed 500000`.
- `EVALUATION_SEED_BASE` (1_000_000): the default of `farm eval --seed` and `farm experts --seed`;
  the numbers to report. Never choose settings by their score on these seeds; use the validation range.

Each range holds 500_000 seeds: a dataset of more attempts than that, started at the default, would
reach the next range (and `farm eval` refuses a checkpoint's training seeds whatever their range).

This module imports nothing itself; generators, evaluation and the CLI use it. `hpt` does not: it
imports no part of `envs` (importing `envs.seeds` runs envs/__init__.py, which sets the simulators'
rendering defaults and fills the env registry), and it needs none of these constants: a checkpoint
records the seeds it was trained on, whatever their range (hpt/provenance.py).
"""
from __future__ import annotations

GENERATION_SEED_BASE = 0
VALIDATION_SEED_BASE = 500_000
EVALUATION_SEED_BASE = 1_000_000
RANGE_SIZE = 500_000

RANGES = {
    "generation": GENERATION_SEED_BASE,
    "validation": VALIDATION_SEED_BASE,
    "evaluation": EVALUATION_SEED_BASE,
}


def range_of(seed: int) -> str:
    """Name of the range `seed` falls in ("generation", "validation", "evaluation"), or "other"."""
    for name, base in RANGES.items():
        if base <= seed < base + RANGE_SIZE:
            return name
    return "other"

"""Shared fixtures: a real local Ray (2 CPUs), the project's headless rendering settings."""
from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import pytest  # noqa: E402


@pytest.fixture(scope="session")
def ray_local():
    """One local Ray for the whole test session (num_cpus=2, as on the CI machine)."""
    import ray

    import cluster

    cluster.connect(num_cpus=2)
    yield ray
    cluster.shutdown()


@pytest.fixture
def clean_registry():
    """Envs a test registers are removed after it."""
    from envs.registry import _REGISTRY

    before = dict(_REGISTRY)
    yield
    _REGISTRY.clear()
    _REGISTRY.update(before)

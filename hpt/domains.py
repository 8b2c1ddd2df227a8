"""Embodiments by name: the HPT domain (`<sim>_<robot>`) that owns an embodiment's stems and head.

The name is made in one place, envs.spec.domain_name, and travels as data: env specs, dataset
manifests (`embodiment.domain`) and checkpoints carry it. hpt derives it only for an embodiment given
by its `<sim>/<robot>` name, importing envs.spec then (importing hpt imports no envs).
"""
from __future__ import annotations

from typing import Any


def resolve_domain(embodiment: str) -> str:
    """The HPT domain of `embodiment`, given as a domain (`<sim>_<robot>`) or an embodiment name
    (`<sim>/<robot>`)."""
    if "/" not in embodiment:
        return embodiment
    sim, _, robot = embodiment.partition("/")
    return embodiment_domain({"sim": sim, "robot": robot})


def embodiment_domain(embodiment: dict[str, Any]) -> str:
    """The domain of an embodiment record (EmbodimentSpec.to_json(), as manifests hold it): its own
    `domain`, or the one envs.spec.domain_name gives its sim and robot."""
    if embodiment.get("domain"):
        return embodiment["domain"]
    from envs.spec import domain_name as spec_domain_name

    return spec_domain_name(embodiment["sim"], embodiment["robot"])

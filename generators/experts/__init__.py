"""Scripted experts, one per task family, behind one interface (`ExpertPolicy`).

Each family module (`generators/experts/<family>.py`) registers its experts with
`@register_expert("<glob of env ids>")`; `expert_for(env_id)` finds the one that covers an env.
"""
from generators.experts.base import (
    ExpertPolicy,
    ExpertResult,
    expert_for,
    has_expert,
    register_expert,
    rollout,
)

__all__ = ["ExpertPolicy", "ExpertResult", "expert_for", "has_expert", "register_expert", "rollout"]

"""Ray start/connect, the one actor pool every Ray job shares, resource defaults, fault-tolerance settings."""
from cluster.connect import (ACTOR_DEFAULTS, LOCAL_SYSTEM_CONFIG, RUNTIME_ENV_VARS, actor_options, connect,
                             ray_session, render_threads_per_worker, shutdown, simulator_pool)

__all__ = ["ACTOR_DEFAULTS", "LOCAL_SYSTEM_CONFIG", "RUNTIME_ENV_VARS", "actor_options", "connect",
           "ray_session", "render_threads_per_worker", "shutdown", "simulator_pool"]

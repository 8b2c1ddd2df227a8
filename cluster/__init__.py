"""Ray start/connect and the one place for resource defaults and fault-tolerance settings."""
from cluster.connect import (ACTOR_DEFAULTS, LOCAL_SYSTEM_CONFIG, RUNTIME_ENV_VARS, actor_options, connect,
                             render_threads_per_worker, shutdown)

__all__ = ["ACTOR_DEFAULTS", "LOCAL_SYSTEM_CONFIG", "RUNTIME_ENV_VARS", "actor_options", "connect",
           "render_threads_per_worker", "shutdown"]

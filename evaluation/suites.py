"""Named suites of env ids for `--suite`; any simulator name is also a suite (`metaworld`)."""
from __future__ import annotations

SUITES: dict[str, list[str]] = {
    "metaworld-basic": ["metaworld/sawyer/reach-v3", "metaworld/sawyer/push-v3", "metaworld/sawyer/pick-place-v3",
                        "metaworld/sawyer/drawer-open-v3", "metaworld/sawyer/door-open-v3"],
    "robosuite-lift": ["robosuite/*/Lift"],
    "smoke": ["metaworld/sawyer/reach-v3", "robosuite/panda/Lift"],  # one quick env of two families
}


def expand_suites(names: list[str]) -> list[str]:
    """Env ids/globs of the named suites; an unknown name is an error listing the known ones."""
    import envs

    sims = sorted({s.sim for s in envs.all_specs()})
    out: list[str] = []
    for name in names:
        if name in SUITES:
            out.extend(SUITES[name])
        elif name in sims:
            out.append(f"{name}/*/*")
        else:
            raise KeyError(f"unknown suite {name!r}; known: {sorted(SUITES)} or a simulator {sims}")
    return out


def suite_of(env_id: str) -> str:
    """The report's grouping of an env: its simulator family."""
    return env_id.split("/", 1)[0]

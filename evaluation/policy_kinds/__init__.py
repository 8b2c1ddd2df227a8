"""The policy kinds of `farm eval --policy`, one file each (see evaluation.policies.PolicyKind).

Importing this package imports every module in it, so a new kind is one file here with one
`@register_policy` class. `parse_policy` tries the built-ins first, in the order below, then the
other modules' kinds in file-name order.
"""
import importlib
import pkgutil

# 'expert'/'random', a `farm train` directory, pkg.module:factory, ws://HOST:PORT
BUILT_IN = ("scripted", "checkpoint", "entry_point", "remote")


def _import_all() -> None:
    others = sorted(m.name for m in pkgutil.iter_modules(__path__) if m.name not in BUILT_IN)
    for name in (*BUILT_IN, *others):
        importlib.import_module(f"{__name__}.{name}")


_import_all()

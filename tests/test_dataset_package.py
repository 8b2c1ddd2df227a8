"""The dataset format is one package every part may import: importing it (and all its modules) loads
no Ray, no torch, no simulator and no other package of the project."""
import pkgutil
import subprocess
import sys

import generators.dataset

FORBIDDEN = ("ray", "torch", "mujoco", "robosuite", "metaworld", "pybullet", "mani_skill", "sapien", "gymnasium",
         "envs", "evaluation", "hpt", "cluster", "generators.experts", "generators.pipeline")


def test_importing_every_module_of_the_dataset_package_loads_nothing_heavy_or_above_it():
    modules = [f"generators.dataset.{m.name}" for m in pkgutil.iter_modules(generators.dataset.__path__)]
    assert {"generators.dataset.writer", "generators.dataset.reader", "generators.dataset.verify"} <= set(modules)
    code = ("import sys, importlib\n"
            f"for m in {modules!r}: importlib.import_module(m)\n"
            f"print(sorted(h for h in {FORBIDDEN!r} if h in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout

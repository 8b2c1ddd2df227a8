"""A copy of this repository's working tree in a temporary directory, and commands run inside it,
for tests that add files the way a user would and run the project's own tests on the result."""
import os
import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def copy_repo(dest: Path) -> Path:
    """Copy the tracked and untracked (not ignored) files of the working tree to `dest`."""
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=REPO, capture_output=True,
                           text=True, check=True).stdout.split()
    for name in files:
        if (REPO / name).is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / name, dest / name)
    return dest


def run_in(repo: Path, *args: str, **env: str) -> subprocess.CompletedProcess:
    """`python *args` inside `repo`, importing the project from it (ahead of the editable install)."""
    path = os.pathsep.join(filter(None, [str(repo), env.pop("PYTHONPATH", "")]))
    return subprocess.run([sys.executable, *args], cwd=repo, capture_output=True, text=True,
                          env={**os.environ, **env, "PYTHONPATH": path})


def passed_tests(result: subprocess.CompletedProcess) -> list[str]:
    """The node ids `pytest -v` reported as PASSED."""
    return [line.split(" PASSED")[0] for line in result.stdout.splitlines() if " PASSED" in line]

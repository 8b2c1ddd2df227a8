"""The docs' env tables and counts are generated from the registry and must match it."""
import shutil
import subprocess
import sys

import envs
from envs import catalog


def test_docs_env_tables_match_the_registry():
    stale = catalog.stale_docs()
    assert not stale, f"{', '.join(map(str, stale))} out of date with the registry; run " \
                      f"`{catalog.WRITE_COMMAND}`"
    result = subprocess.run([sys.executable, "-m", "farm", "envs", "--check-docs"], capture_output=True,
                            text=True)
    assert result.returncode == 0, result.stderr


def test_counts_come_from_the_registry():
    specs = envs.registry.shipped_specs()
    text = (catalog.DOCS / "environments.md").read_text()
    embodiments = {s.embodiment.name for s in specs}
    assert f"{len(specs)} environments, {len(embodiments)} embodiments," in text
    for sim in {s.sim for s in specs}:
        family = [s for s in specs if s.sim == sim]
        page = catalog.DOCS / "envs" / f"{sim}.md"
        if page.is_file():
            assert all(f"`{s.embodiment.name}`" in page.read_text() for s in family)


def test_a_stale_block_is_named_and_regenerated(tmp_path):
    docs = tmp_path / "docs"
    shutil.copytree(catalog.DOCS, docs)
    page = docs / "envs" / "pybullet.md"
    page.write_text(page.read_text().replace(catalog.END, "| a row no registry entry made |\n" + catalog.END))
    assert catalog.stale_docs(docs) == [page]
    assert catalog.write_docs(docs) == [page] and catalog.stale_docs(docs) == []
    assert page.read_text() == (catalog.DOCS / "envs" / "pybullet.md").read_text()

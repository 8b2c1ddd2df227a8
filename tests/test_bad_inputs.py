"""Every command, every bad input: exit code 2 and one line naming the input and the fix, found
before Ray starts (a guard fails the test if any of them reaches `cluster.connect`) and before the
output directory is touched.

Each case builds its inputs in a fresh directory from one small state-only dataset of the template
env: `C` gives the paths a case may use.
"""
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import pytest

import cluster
import envs._template.template  # noqa: F401
from farm.cli import main
from generators.dataset.lock import OutputLock

ENV = "template/planar2/reach"
DIRNAME = "template__planar2__reach"


@dataclass
class C:
    """The paths of one case: a good dataset, a parent of it, a plain file, a fresh output path."""

    data: Path  # a complete dataset (a copy, free to spoil)
    parent: Path  # its parent directory (a `farm generate --out`)
    file: Path  # an ordinary file
    out: Path  # a path that does not exist yet
    locks: list  # held by the case, released after it

    def manifest(self, content: bytes) -> Path:
        """Replace the dataset's manifest.json with `content`; returns its path."""
        return _write(self.data / "manifest.json", content)

    def lock(self, directory: Path) -> Path:
        """Hold `directory`'s output lock (as a run in progress would) until the test ends."""
        self.locks.append(OutputLock(directory, "farm test").acquire())
        return directory


RANDOM_BYTES = bytes(range(256)) * 4  # not UTF-8
JSON_LIST = b'["not", "a", "manifest"]'


@pytest.fixture(scope="module")
def good_dataset(tmp_path_factory, write_template_dataset):
    return write_template_dataset(tmp_path_factory.mktemp("good") / DIRNAME, 2, 16, 1, ENV, render_images=False)


@pytest.fixture
def c(good_dataset, tmp_path, monkeypatch):
    def no_ray(*args, **kwargs):
        raise AssertionError("a bad input reached Ray: it must be refused before Ray starts")

    monkeypatch.setattr(cluster, "connect", no_ray)
    monkeypatch.setenv("FARM_ENV_MODULES", "envs._template.template")
    parent = tmp_path / "datasets"
    shutil.copytree(good_dataset, parent / DIRNAME)
    (tmp_path / "file.txt").write_text("not a directory\n")
    case = C(data=parent / DIRNAME, parent=parent, file=tmp_path / "file.txt", out=tmp_path / "new", locks=[])
    yield case
    for lock in case.locks:
        lock.release()


def _refused(argv: list, expected: str, capsys) -> None:
    code = main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert code == 2, err
    lines = [line for line in err.splitlines() if line.startswith("farm ")]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert expected in lines[0], lines[0]


def _write(path: Path, content: bytes) -> Path:
    path.write_bytes(content)
    return path


def _locked(directory: Path) -> str:
    return f"{directory} is in use by another `farm test` (PID {os.getpid()} "


GENERATE = {
    "out-is-a-file": lambda c: (["--out", c.file], f"--out {c.file} is a file, not a directory"),
    "out-under-a-file": lambda c: (["--out", c.file / "x"], f"--out {c.file / 'x'} lies under {c.file}"),
    "unknown-env": lambda c: (["--out", c.out, "--env", "template/planar2/rech"],
                              "did you mean 'template/planar2/reach'"),
    "zero-workers": lambda c: (["--out", c.out, "--workers", "0"], "--workers must be >= 1, got 0"),
    "dataset-in-use": lambda c: (["--out", c.parent], _locked(c.lock(c.data))),
    "manifest-not-text": lambda c: (["--out", c.parent], f"{c.manifest(RANDOM_BYTES)}: not text"),
    "manifest-a-list": lambda c: (["--out", c.parent], f"{c.manifest(JSON_LIST)}: holds a JSON list"),
    "manifest-field-missing": lambda c: (["--out", c.parent],
                                         f"{c.manifest(json.dumps({'format': 'hpt-farm-dataset'}).encode())}: "
                                         "'env_id' is NoneType, not str"),
}


@pytest.mark.parametrize("case", GENERATE)
def test_generate(case, c, capsys):
    args, expected = GENERATE[case](c)
    if "--env" not in args:
        args += ["--env", ENV]
    _refused(["generate", "--episodes", "2", "--no-images", "--no-progress", *args], expected, capsys)


RENDER = {
    "out-is-a-file": lambda c: ([c.data, "--out", c.file], f"--out {c.file} is a file"),
    "source-missing": lambda c: ([c.out, "--out", c.out / "x"], f"{c.out} does not exist"),
    "manifest-not-text": lambda c: ([c.data, "--out", c.out], f"{c.manifest(RANDOM_BYTES)}: not text"),
    "manifest-a-list": lambda c: ([c.data, "--out", c.out], f"{c.manifest(JSON_LIST)}: holds a JSON list"),
    "out-is-the-source": lambda c: ([c.data, "--out", c.data], f"--out {c.data} is the source dataset itself"),
    "unknown-camera": lambda c: ([c.data, "--out", c.out, "--cameras", "nope"], "unknown camera(s) ['nope']"),
    "zero-workers": lambda c: ([c.data, "--out", c.out, "--workers", "0"], "--workers must be >= 1, got 0"),
    "out-in-use": lambda c: ([c.data, "--out", c.out], _locked(c.lock(c.out))),
}


@pytest.mark.parametrize("case", RENDER)
def test_render(case, c, capsys):
    args, expected = RENDER[case](c)
    _refused(["render", *args, "--image-size", "16"], expected, capsys)


EXPORT = {
    "out-is-a-file": lambda c: ([c.data, "--out", c.file], f"--out {c.file} is a file"),
    "source-missing": lambda c: ([c.out, "--out", c.out / "x"], f"{c.out} does not exist"),
    "manifest-not-text": lambda c: ([c.data, "--out", c.out], f"{c.manifest(RANDOM_BYTES)}: not text"),
    "manifest-a-list": lambda c: ([c.parent, "--out", c.out], f"{c.manifest(JSON_LIST)}: holds a JSON list"),
    "out-is-the-dataset": lambda c: ([c.data, "--out", c.data], f"--out {c.data} is the dataset {c.data} itself"),
    "out-in-use": lambda c: ([c.data, "--out", c.out], _locked(c.lock(c.out))),
}


@pytest.mark.parametrize("case", EXPORT)
def test_export(case, c, capsys):
    args, expected = EXPORT[case](c)
    _refused(["export", *args, "--format", "hpt-zarr"], expected, capsys)


TRAIN = {
    "out-is-a-file": lambda c: (["--data", c.data, "--out", c.file], f"--out {c.file} is a file"),
    "data-missing": lambda c: (["--data", c.out / "x", "--out", c.out], f"--data {c.out / 'x'}: no manifest.json"),
    "manifest-not-text": lambda c: (["--data", c.data, "--out", c.out], f"{c.manifest(RANDOM_BYTES)}: not text"),
    "manifest-a-list": lambda c: (["--data", c.data, "--out", c.out], f"{c.manifest(JSON_LIST)}: holds a JSON list"),
    "stats-a-list": lambda c: (["--data", c.data, "--out", c.out], f"{_write(c.data / 'stats.json', JSON_LIST)}: "
                               "not a JSON object of dataset statistics"),
    "zero-steps": lambda c: (["--data", c.data, "--out", c.out, "--steps", "0"], "--steps (0)"),
    "out-in-use": lambda c: (["--data", c.data, "--out", c.out], _locked(c.lock(c.out))),
}


@pytest.mark.parametrize("case", TRAIN)
def test_train(case, c, capsys):
    args, expected = TRAIN[case](c)
    _refused(["train", "--encoder", "none", "--steps", "2", "--no-progress", *args], expected, capsys)
    if case != "out-in-use":
        assert not c.out.exists()  # a refused run leaves no checkpoint directory behind


VERIFY = {
    "missing": lambda c: ([c.out], f"{c.out} does not exist"),
    "a-file": lambda c: ([c.file], f"{c.file}: no manifest.json in it or below it"),
    "no-dataset-below": lambda c: ([c.file.parent / "new-empty"], "no manifest.json in it or below it"),
}


@pytest.mark.parametrize("case", VERIFY)
def test_verify(case, c, capsys):
    args, expected = VERIFY[case](c)
    (c.file.parent / "new-empty").mkdir(exist_ok=True)
    _refused(["verify", *args], expected, capsys)


REPLAY = {
    "missing": lambda c: ([c.out], f"{c.out} does not exist"),
    "manifest-not-text": lambda c: ([c.data, "--out", c.out], f"{c.manifest(RANDOM_BYTES)}: not text"),
    "manifest-a-list": lambda c: ([c.data, "--out", c.out], f"{c.manifest(JSON_LIST)}: holds a JSON list"),
    "out-is-a-file": lambda c: ([c.data, "--out", c.file], f"--out {c.file} is a file"),
    "episode-out-of-range": lambda c: ([c.data, "--out", c.out, "--episodes", "9"],
                                       f"episode(s) [9] out of range: {c.data} has 2 episodes"),
}


@pytest.mark.parametrize("case", REPLAY)
def test_replay(case, c, capsys):
    args, expected = REPLAY[case](c)
    _refused(["replay", *args], expected, capsys)


def _records(c, text: str) -> Path:
    c.out.mkdir()
    (c.out / "records.jsonl").write_text(text)
    return c.out / "records.jsonl"


REPORT = {
    "missing": lambda c: ([c.out], f"{c.out} has no evaluation records"),
    "not-a-record": lambda c: ([c.out], f"{_records(c, '[1, 2]' + chr(10))}:1: not an episode record"),
}


@pytest.mark.parametrize("case", REPORT)
def test_report(case, c, capsys):
    args, expected = REPORT[case](c)
    _refused(["report", *args], expected, capsys)


def _run_json(c, content: bytes) -> Path:
    record = {"policy": "expert", "env": ENV, "seed": 0, "episode": 0, "status": "ok", "success": True,
              "episode_return": 0.0, "length": 1, "wall_time_s": 0.1, "worker": "w"}
    _records(c, json.dumps(record) + "\n")
    (c.out / "run.json").write_bytes(content)
    return c.out / "run.json"


EVAL = {
    "out-is-a-file": lambda c: (["--out", c.file], f"--out {c.file} is a file"),
    "unknown-env": lambda c: (["--out", c.out, "--env", "template/planar2/rech"], "did you mean 'template/planar2/reach'"),
    "unknown-policy": lambda c: (["--out", c.out, "--policy", "expret"], "did you mean 'expert'"),
    "out-in-use": lambda c: (["--out", c.out], _locked(c.lock(c.out))),
    "run-settings-not-text": lambda c: (["--out", c.out], f"{_run_json(c, RANDOM_BYTES)}: not a JSON object"),
    "other-seed-than-its-records": lambda c: (["--out", c.out, "--seed", "5"],
                                              f"{c.out} holds episodes run with base_seed=0, this run asks "
                                              f"base_seed=5" * bool(_run_json(c, b'{"base_seed": 0}'))),
}


@pytest.mark.parametrize("case", EVAL)
def test_eval(case, c, capsys):
    args, expected = EVAL[case](c)
    if "--env" not in args:
        args += ["--env", ENV]
    if "--policy" not in args:
        args += ["--policy", "expert"]
    _refused(["eval", "--episodes", "1", *args], expected, capsys)


def test_verify_of_a_parent_reports_a_corrupt_manifest_and_checks_every_other_dataset(c, capsys):
    shutil.copytree(c.data, c.parent / "a-good-copy")
    for name, content in (("bytes", RANDOM_BYTES), ("list", JSON_LIST)):
        shutil.copytree(c.data, c.parent / name)
        (c.parent / name / "manifest.json").write_bytes(content)
    assert main(["verify", str(c.parent)]) == 1
    out = capsys.readouterr().out
    assert f"FAIL  {c.parent / 'bytes'}\n      {c.parent / 'bytes' / 'manifest.json'}: not text" in out
    assert f"FAIL  {c.parent / 'list'}\n      {c.parent / 'list' / 'manifest.json'}: holds a JSON list" in out
    assert f"ok    {c.parent / 'a-good-copy'}  2 episodes" in out and f"ok    {c.data}  2 episodes" in out


OTHER_COMMANDS_WITH_OUT = {  # their arguments but --out; the tables above cover the others
    "preview": [ENV],
    "new-embodiment": ["mylab", "arm3"],
    "study": ["transfer", "--recipe", "recipes/transfer.yaml"],
}
TABLES = {"generate": GENERATE, "render": RENDER, "export": EXPORT, "train": TRAIN, "replay": REPLAY, "eval": EVAL}


def _commands_with_out() -> list[str]:
    from farm.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    return sorted(name for name, p in sub.choices.items() if any("--out" in a.option_strings for a in p._actions))


def test_every_command_with_out_has_its_out_is_a_file_case():
    covered = {name for name, table in TABLES.items() if "out-is-a-file" in table} | set(OTHER_COMMANDS_WITH_OUT)
    assert set(_commands_with_out()) <= covered


@pytest.mark.parametrize("command", OTHER_COMMANDS_WITH_OUT)
def test_out_is_a_file(command, c, capsys):
    _refused([command, *OTHER_COMMANDS_WITH_OUT[command], "--out", c.file], f"--out {c.file} is a file", capsys)
    assert c.file.read_text() == "not a directory\n"

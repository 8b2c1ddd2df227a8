"""The cluster configs in cluster/configs/ are valid for the tools that read them, and agree with the project.

Ray cluster-launcher configs go through what `ray up` does before it contacts a cloud: prepare_config
(the provider's defaults filled in, setup commands merged) and validate_config (Ray's ray-schema.json).
KubeRay manifests are checked against the RayCluster and RayJob CRDs' OpenAPI schemas (KubeRay 1.7,
tests/data/kuberay/), made strict as `kubectl apply` is (unknown fields are errors). The Dockerfile
must install the farm with the Makefile's own setup steps. Each check is shown to fail on a broken copy.
"""
from __future__ import annotations

import argparse
import copy
import fnmatch
import json
import re
import shlex
import subprocess
from pathlib import Path

import jsonschema
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "cluster" / "configs"
KUBERAY = CONFIGS / "kuberay"
CRD_SCHEMAS = Path(__file__).resolve().parent / "data" / "kuberay"
LAUNCHER_CONFIGS = sorted(CONFIGS.glob("*.yaml"))
MANIFESTS = sorted(KUBERAY.glob("*.yaml"))
DNS_LABEL = re.compile(r"^[a-z0-9]([-a-z0-9]*[a-z0-9])?$")


# --- Ray cluster launcher ---------------------------------------------------------------------------

def prepared(config: dict) -> dict:
    """`config` as `ray up` has it before contacting the provider, validated against Ray's schema."""
    from ray.autoscaler._private.util import prepare_config, validate_config

    ready = prepare_config(copy.deepcopy(config))
    validate_config(ready)
    return ready


def load(path: Path) -> dict:
    return yaml.safe_load(path.read_text())


def system_config(command: str) -> dict:
    """The JSON of a `ray start ... --system-config='{...}'` command."""
    args = shlex.split(command.replace("&&", " "))
    values = [a.split("=", 1)[1] for a in args if a.startswith("--system-config=")]
    assert len(values) == 1, command
    return json.loads(values[0])


def test_launcher_configs_exist():
    assert {p.name for p in LAUNCHER_CONFIGS} >= {"onprem.yaml", "aws.yaml"}


@pytest.mark.parametrize("path", LAUNCHER_CONFIGS, ids=lambda p: p.name)
def test_launcher_config_passes_ray_validation(path):
    config = prepared(load(path))
    # Every node sets up the farm from its checkout and starts the Ray of its venv.
    assert any("make setup" in c for c in config["head_setup_commands"]), config["head_setup_commands"]
    assert any("make setup" in c for c in config["worker_setup_commands"]), config["worker_setup_commands"]
    for command in config["head_start_ray_commands"] + config["worker_start_ray_commands"]:
        assert ".venv/bin/ray " in command, command
        # The dashboard stays on loopback (or off) unless someone asks.
        assert "--dashboard-host" not in command or "--dashboard-host=127.0.0.1" in command, command


def test_aws_config_has_cpu_simulation_and_gpu_training_nodes():
    config = prepared(load(CONFIGS / "aws.yaml"))
    assert config["provider"]["type"] == "aws" and config.get("auth_mode", "token") == "token"
    workers = {name: t for name, t in config["available_node_types"].items() if name != config["head_node_type"]}
    assert any(t["resources"].get("CPU", 0) >= 8 and not t["resources"].get("GPU") for t in workers.values())
    assert any(t["resources"].get("GPU", 0) >= 1 for t in workers.values())
    assert all(0 < t["max_workers"] <= config["max_workers"] for t in workers.values())


def test_cluster_heads_use_the_farms_system_config():
    """The head's --system-config is the embedded Ray's (cluster.LOCAL_SYSTEM_CONFIG), on AWS and KubeRay."""
    from cluster.connect import LOCAL_SYSTEM_CONFIG

    aws = prepared(load(CONFIGS / "aws.yaml"))
    starts = [c for c in aws["head_start_ray_commands"] if "ray start" in c]
    assert [system_config(c) for c in starts] == [LOCAL_SYSTEM_CONFIG]
    cluster = kuberay_docs("raycluster.yaml")["RayCluster"]
    value = cluster["spec"]["headGroupSpec"]["rayStartParams"]["system-config"]
    assert system_config(f"ray start --system-config={value}") == LOCAL_SYSTEM_CONFIG


def _set(path, value):
    def edit(config):
        node = config
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value
    return edit


def _more_min_workers_than_max(config):
    config["available_node_types"]["cpu_sim"]["min_workers"] = 3
    config["max_workers"] = 2


# breakage -> (edit of aws.yaml, a fragment of the error Ray's validation gives)
BREAKAGES = {
    "misspelt top-level key": (lambda c: c.update(head_start_ray_command=c.pop("head_start_ray_commands")),
                               "'head_start_ray_command' was unexpected"),
    "resources as a string": (_set(["available_node_types", "cpu_sim", "resources"], {"CPU": "16"}),
                              "'16' is not of type 'integer'"),
    "unknown head node type": (_set(["head_node_type"], "ray.head.default"), "must be one of `available_node_types`"),
    "min workers above the cluster's max": (_more_min_workers_than_max, "smaller than the sum of `min_workers`"),
    "unknown node-type field": (_set(["available_node_types", "gpu_train", "gpus"], 1), "'gpus' was unexpected"),
    "unknown auth mode": (_set(["auth_mode"], "password"), "'password' is not one of"),
}


@pytest.mark.parametrize("breakage", sorted(BREAKAGES))
def test_a_broken_aws_config_fails_validation(breakage):
    config = load(CONFIGS / "aws.yaml")
    edit, expected = BREAKAGES[breakage]
    edit(config)
    with pytest.raises((jsonschema.ValidationError, ValueError), match=re.escape(expected)):
        prepared(config)


# --- KubeRay ----------------------------------------------------------------------------------------

def strict(schema):
    """A CRD schema as `kubectl apply` (strict field validation) applies it: an object with listed
    properties takes no others, unless the schema says it keeps unknown fields."""
    if isinstance(schema, dict):
        out = {k: strict(v) for k, v in schema.items()}
        if "properties" in out and not out.get("x-kubernetes-preserve-unknown-fields"):
            out.setdefault("additionalProperties", False)
        return out
    if isinstance(schema, list):
        return [strict(v) for v in schema]
    return schema


def crd_validator(kind: str) -> jsonschema.Draft7Validator:
    for path in sorted(CRD_SCHEMAS.glob("*.json")):
        crd = json.loads(path.read_text())
        if crd["kind"] == kind:
            return jsonschema.Draft7Validator(strict(crd["openAPIV3Schema"]))
    raise KeyError(f"no CRD schema for kind {kind!r} in {CRD_SCHEMAS}")


def kuberay_docs(name: str) -> dict[str, dict]:
    docs = [d for d in yaml.safe_load_all((KUBERAY / name).read_text()) if d]
    return {d["kind"]: d for d in docs}


def crd_errors(doc: dict) -> list[str]:
    """Schema errors of a RayCluster or RayJob, and the names Kubernetes would refuse."""
    api_group, _, version = doc["apiVersion"].partition("/")
    assert (api_group, version) == ("ray.io", "v1"), doc["apiVersion"]
    errors = [f"{'/'.join(map(str, e.absolute_path))}: {e.message}" for e in crd_validator(doc["kind"]).iter_errors(doc)]
    name = doc["metadata"].get("name") or doc["metadata"].get("generateName", "").rstrip("-")
    if not DNS_LABEL.match(name) or len(name) > 63:
        errors.append(f"metadata name {name!r} is not a DNS-1123 label")
    for template in pod_templates(doc):
        for container in template["spec"]["containers"] or []:
            if not DNS_LABEL.match(container["name"]):
                errors.append(f"container name {container['name']!r} is not a DNS-1123 label")
    return errors


def cluster_spec(doc: dict) -> dict | None:
    return doc["spec"] if doc["kind"] == "RayCluster" else doc["spec"].get("rayClusterSpec")


def pod_templates(doc: dict) -> list[dict]:
    spec = cluster_spec(doc)
    if spec is None:
        return []
    return [spec["headGroupSpec"]["template"], *(g["template"] for g in spec.get("workerGroupSpecs", []))]


def locked_version(package: str) -> str:
    for line in (ROOT / "requirements.lock").read_text().splitlines():
        if line.lower().startswith(f"{package}=="):
            return line.split("==", 1)[1].strip()
    raise KeyError(package)


def test_manifests_exist():
    assert {p.name for p in MANIFESTS} >= {"raycluster.yaml", "rayjob-generate.yaml"}


@pytest.mark.parametrize("path", MANIFESTS, ids=lambda p: p.name)
def test_kuberay_manifest_matches_the_crd_schema(path):
    for kind, doc in kuberay_docs(path.name).items():
        if doc["apiVersion"].startswith("ray.io/"):
            assert crd_errors(doc) == [], (path.name, kind)


def test_raycluster_runs_the_projects_image_and_ray():
    docs = kuberay_docs("raycluster.yaml")
    cluster = docs["RayCluster"]
    assert cluster["spec"]["rayVersion"] == locked_version("ray")
    assert cluster["spec"]["authOptions"]["mode"] == "token"
    images = {c["image"] for t in pod_templates(cluster) for c in t["spec"]["containers"]}
    assert len(images) == 1, images
    assert (images.pop().split(":")[0]) in (ROOT / "Dockerfile").read_text()
    # The head mounts the claim the same file defines, at the path the RayJob writes to.
    claim = docs["PersistentVolumeClaim"]
    assert claim["apiVersion"] == "v1" and claim["spec"]["resources"]["requests"]["storage"]
    head = cluster["spec"]["headGroupSpec"]["template"]["spec"]
    claimed = {v["name"] for v in head["volumes"] if v.get("persistentVolumeClaim", {}).get("claimName")
               == claim["metadata"]["name"]}
    assert claimed, head["volumes"]


def test_rayjob_runs_farm_generate_of_a_shipped_recipe_on_the_volume():
    from farm.commands import generate
    from generators.recipe import read_yaml_mapping

    job = kuberay_docs("rayjob-generate.yaml")["RayJob"]
    cluster = kuberay_docs("raycluster.yaml")["RayCluster"]
    assert job["spec"]["clusterSelector"] == {"ray.io/cluster": cluster["metadata"]["name"]}
    command = job["spec"]["entrypoint"].split("&&")[-1].split()
    assert command[0].endswith("farm") and command[1] == generate.NAME, command
    parser = argparse.ArgumentParser(exit_on_error=False)
    generate.add_arguments(parser)
    args = parser.parse_args(command[2:])
    assert Path(args.recipe).parts[0] == "recipes" and read_yaml_mapping(ROOT / args.recipe)["envs"]
    head = cluster["spec"]["headGroupSpec"]["template"]["spec"]
    mounts = [m["mountPath"] for c in head["containers"] for m in c.get("volumeMounts", [])
              if m["name"] in {v["name"] for v in head["volumes"] if "persistentVolumeClaim" in v}]
    assert any(Path(args.out).is_relative_to(m) for m in mounts), (args.out, mounts)


def _head_container(doc):
    return doc["spec"]["headGroupSpec"]["template"]["spec"]["containers"][0]


# breakage -> (edit of the RayCluster, a fragment of the error it must cause)
KUBERAY_BREAKAGES = {
    "misspelt field": (lambda d: d["spec"]["headGroupSpec"].update(rayStartParam={}), "'rayStartParam' was unexpected"),
    "replicas as a string": (lambda d: d["spec"]["workerGroupSpecs"][0].update(replicas="2"), "'2' is not of type 'integer'"),
    "unknown auth mode": (lambda d: d["spec"]["authOptions"].update(mode="password"), "'password' is not one of"),
    "misspelt container field": (lambda d: _head_container(d).update(imag="x"), "'imag' was unexpected"),
    "port as a string": (lambda d: _head_container(d)["ports"][0].update(containerPort="6379"), "is not of type 'integer'"),
    "upper-case container name": (lambda d: _head_container(d).update(name="Ray_Head"), "is not a DNS-1123 label"),
    "pod without containers": (lambda d: d["spec"]["workerGroupSpecs"][0]["template"]["spec"].update(containers=None),
                               "None is not of type 'array'"),
}


@pytest.mark.parametrize("breakage", sorted(KUBERAY_BREAKAGES))
def test_a_broken_raycluster_fails_the_schema(breakage):
    doc = copy.deepcopy(kuberay_docs("raycluster.yaml")["RayCluster"])
    edit, expected = KUBERAY_BREAKAGES[breakage]
    edit(doc)
    errors = crd_errors(doc)
    assert any(expected in e for e in errors), errors


def test_a_rayjob_with_a_misspelt_field_fails_the_schema():
    doc = copy.deepcopy(kuberay_docs("rayjob-generate.yaml")["RayJob"])
    doc["spec"]["entryPoint"] = doc["spec"].pop("entrypoint")
    assert crd_errors(doc)


# --- Dockerfile -------------------------------------------------------------------------------------

def dockerfile_instructions() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) of the Dockerfile, continuation lines joined, comments dropped."""
    text = re.sub(r"\\\n", " ", (ROOT / "Dockerfile").read_text())
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            instruction, _, rest = line.partition(" ")
            out.append((instruction.upper(), " ".join(rest.split())))
    return out


def setup_commands() -> list[str]:
    """What `make setup` runs, as make prints it."""
    out = subprocess.run(["make", "-n", "-B", "setup"], cwd=ROOT, capture_output=True, text=True, check=True)
    return [" ".join(line.split()) for line in out.stdout.splitlines() if line.strip()]


def test_dockerfile_installs_with_the_makefiles_setup():
    """The image runs `make system` (scripts/install-system.sh) and then `make setup` on the whole
    project; its early layer that installs requirements.lock for caching runs commands `make setup`
    runs too, word for word. So the image cannot install anything else than a machine does."""
    steps = dockerfile_instructions()
    runs = [(i, args) for i, (ins, args) in enumerate(steps) if ins == "RUN"]
    commands = [(i, c.strip()) for i, args in runs for c in args.split("&&")]
    setup = setup_commands()
    assert "bash scripts/install-system.sh" in setup and ".venv/bin/pip install -q -r requirements.lock" in setup
    by_text = {c: i for i, c in commands}
    assert "make system" in by_text and "make setup" in by_text, commands
    copy_all = next(i for i, (ins, args) in enumerate(steps) if ins == "COPY" and args == ". .")
    assert by_text["make system"] < copy_all < by_text["make setup"]
    # Before the whole project is copied: only make, the Makefile's own venv commands, and cleanup.
    early = [c for i, c in commands if i < copy_all and re.match(r"(\.venv/bin/pip|python3 -m venv)", c)]
    assert early and all(c in setup for c in early), (early, setup)
    copied = " ".join(args for ins, args in steps[:by_text["make system"]] if ins == "COPY")
    assert "Makefile" in copied and "scripts/install-system.sh" in copied
    # ray, and farm, come from the venv: first on PATH.
    env = " ".join(args for ins, args in steps if ins == "ENV")
    assert re.search(r"PATH=\S*/\.venv/bin:\$PATH", env), env


def test_dockerfile_drift_is_caught():
    """The check above fails on an image that installs its packages its own way."""
    real = dockerfile_instructions()
    broken = [(ins, args.replace("-r requirements.lock", "ray==2.61.0")) for ins, args in real]
    commands = [c.strip() for ins, args in broken if ins == "RUN" for c in args.split("&&")]
    early = [c for c in commands if c.startswith(".venv/bin/pip install -q ray")]
    assert early and not all(c in setup_commands() for c in early)


def test_dockerignore_keeps_what_setup_needs_and_drops_built_state():
    patterns = [p.strip() for p in (ROOT / ".dockerignore").read_text().splitlines()
                if p.strip() and not p.startswith("#")]
    assert {".venv", ".deps"} <= set(patterns)
    tracked = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    dropped = [f for f in tracked if any(fnmatch.fnmatch(f, p) or f.startswith(p.rstrip("/") + "/") for p in patterns)]
    assert dropped == []

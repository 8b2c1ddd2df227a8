# Everything from nothing: `make demo` runs the main job, `make test` runs the tests.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
FARM := $(VENV)/bin/farm
STAMP := $(VENV)/.installed
DEMO_OUT ?= out/demo

export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl

.PHONY: setup system venv robomimic test test-slow demo bench clean

setup: system venv robomimic

system: .deps/system.stamp
.deps/system.stamp: scripts/install-system.sh
	bash scripts/install-system.sh

venv: $(STAMP)
$(STAMP): requirements.lock pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install -q --upgrade "pip>=24"
	$(VENV)/bin/pip install -q -r requirements.lock
	$(VENV)/bin/pip install -q --no-deps --no-build-isolation -e .
	$(VENV)/bin/pip check
	touch $@

# robomimic's own dataset reader, kept out of the venv (its other requirements, e.g. egl_probe, are not
# needed to read data): tests open the farm's HDF5 shards with it.
ROBOMIMIC := .deps/robomimic/robomimic/__init__.py
robomimic: $(ROBOMIMIC)
$(ROBOMIMIC): $(STAMP)
	$(VENV)/bin/pip install -q --no-deps --upgrade --target .deps/robomimic robomimic==0.3.0
	touch $@

test: setup
	$(PY) -m pytest -q

test-slow: setup
	$(PY) -m pytest -q -m slow

demo: setup
	bash scripts/demo.sh $(DEMO_OUT)

bench: setup
	for b in $$(grep -l '^if __name__ == "__main__":' benchmarks/*.py); do $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) .venv-lerobot .deps out

# LeRobot's own LeRobotDataset (lerobot 0.4.4, in its own .venv-lerobot) opens a freshly generated tiny
# export and compares every frame with the farm dataset (scripts/check-lerobot.sh builds the venv once).
LEROBOT_CHECK_OUT ?= out/check-lerobot
.PHONY: check-lerobot
check-lerobot: setup
	rm -rf $(LEROBOT_CHECK_OUT)
	$(FARM) generate --env metaworld/sawyer/reach-v3 --episodes 2 --image-size 32 --cameras corner corner2 \
		--workers 1 --no-progress --out $(LEROBOT_CHECK_OUT)/farm
	$(FARM) export $(LEROBOT_CHECK_OUT)/farm/metaworld__sawyer__reach-v3 --format lerobot --out $(LEROBOT_CHECK_OUT)/lerobot
	bash scripts/check-lerobot.sh $(LEROBOT_CHECK_OUT)/farm/metaworld__sawyer__reach-v3 $(LEROBOT_CHECK_OUT)/lerobot

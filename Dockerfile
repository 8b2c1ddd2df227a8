# The farm in a container, installed as `make setup` installs it, for KubeRay
# (cluster/configs/kuberay/) or any Ray cluster of containers:
#   docker build -t hpt-farm:0.1.0 .
# `ray` (and `farm`) run from the project's venv, which is first on PATH, so KubeRay's
# `ray start ...` command starts the Ray of requirements.lock.
# Debian 12 with Python 3.11: the system scripts/install-system.sh and requirements.lock are made for.
FROM python:3.11-slim-bookworm

ENV DEBIAN_FRONTEND=noninteractive \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_NO_CACHE_DIR=1 \
    MUJOCO_GL=egl \
    PYOPENGL_PLATFORM=egl
WORKDIR /opt/hpt-farm

# make and git for `make setup` and the manifests' git SHA; wget for KubeRay's health probes.
RUN apt-get update -qq \
    && apt-get install -y -qq --no-install-recommends make git wget ca-certificates \
    && rm -rf /var/lib/apt/lists/*

# System packages: the Makefile's `system` target (scripts/install-system.sh), in a layer of its own.
COPY Makefile ./
COPY scripts/install-system.sh scripts/
RUN make system && rm -rf /var/lib/apt/lists/* .deps/apt .deps/debs

# The locked Python packages in a layer of their own, so that a code change does not reinstall them;
# `make setup` below installs the same file into the same venv, and finds it done.
COPY requirements.lock pyproject.toml ./
RUN python3 -m venv .venv && .venv/bin/pip install -q --upgrade "pip>=24" \
    && .venv/bin/pip install -q -r requirements.lock

# The project itself, then `make setup` exactly as on a machine.
COPY . .
RUN make setup

# Ray's dashboard and its agent (ray[default]'s extras, pinned): KubeRay's health probes and RayJob
# submission call them.
RUN .venv/bin/pip install -q --no-deps -r cluster/configs/kuberay/requirements-dashboard.lock \
    && .venv/bin/pip check

# Git reads the checkout although another user owns it; a login shell (ENABLE_LOGIN_SHELL in
# KubeRay) resets PATH from /etc/profile, which then puts the venv back in front.
RUN git config --system --add safe.directory /opt/hpt-farm \
    && echo 'export PATH=/opt/hpt-farm/.venv/bin:$PATH' > /etc/profile.d/hpt-farm-venv.sh \
    && useradd --create-home --uid 1000 ray
ENV PATH=/opt/hpt-farm/.venv/bin:$PATH \
    NUMBA_CACHE_DIR=/tmp/numba-cache
USER ray
CMD ["ray", "--help"]

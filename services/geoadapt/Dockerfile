# Ray nodes (head and workers) and the sweep launcher: geoadapt with the CPU build of torch.
# Build from the repository root:  docker build -f services/geoadapt/Dockerfile -t geoadapt .
FROM python:3.11-slim

ARG TORCH_VERSION=2.13.0
# The CPU wheel index keeps the image small (the default wheel bundles CUDA, several GB).
ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

RUN apt-get update \
    && apt-get install -y --no-install-recommends curl procps \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --create-home --uid 1000 geoadapt

RUN pip install "torch==${TORCH_VERSION}" --index-url "${TORCH_INDEX_URL}"

WORKDIR /opt/geoadapt
COPY pyproject.toml README.md ./
COPY geoadapt ./geoadapt
COPY geoadapt/sweeps ./sweeps
RUN pip install .
# geoadapt itself needs only ray[tune]. The head's dashboard (8265) needs ray[default] (without it none starts),
# its client server (10001) ray[client] (without it `ray start --head --ray-client-server-port=...` exits with
# "Ray Client requires pip package `ray[client]`"). Same version as the ray already installed.
RUN pip install "ray[default,client]==$(python -c 'import ray; print(ray.__version__)')"

USER geoadapt
# the sweeps volume (docker-compose.yml) mounts here: created by the user so that a fresh volume is writable by it
RUN mkdir -p /home/geoadapt/work
WORKDIR /home/geoadapt

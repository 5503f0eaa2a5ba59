# One image for every palro service; docker-compose.yml picks the command.
#
#   docker build -t palro:latest .                       # python:3.11-slim, CPU torch from its index
#   docker build --build-arg BASE=palro-base:bookworm -t palro:latest .
#                                                        # the local stand-in base (docker/build-base.sh)
ARG BASE=python:3.11-slim
FROM ${BASE}
RUN apt-get update && apt-get install -y --no-install-recommends libportaudio2 espeak-ng sox \
    && rm -rf /var/lib/apt/lists/*
# A virtual environment: the same on python:3.11-slim and on a Debian base,
# whose system python refuses pip installs (PEP 668).
RUN python3 -m venv /opt/palro
ENV PATH=/opt/palro/bin:$PATH PIP_NO_CACHE_DIR=1
# Torch, CPU only: a CPU torch wheel in TORCH_WHEELS (the stand-in base ships
# one) is used as it is; otherwise TORCH_SPEC comes from TORCH_INDEX, the CPU
# wheel index. The plain PyPI torch is the multi-GB CUDA build: the check
# below fails the build if one got in anyway.
ARG TORCH_SPEC=torch==2.13.0
ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu
ARG TORCH_WHEELS=/opt/wheels
RUN set -e; wheel=$(ls ${TORCH_WHEELS}/torch-*.whl 2>/dev/null | head -1 || true); \
    if [ -n "$wheel" ]; then pip install "$wheel"; \
    else pip install --index-url "${TORCH_INDEX}" --extra-index-url https://pypi.org/simple "${TORCH_SPEC}"; fi; \
    rm -rf ${TORCH_WHEELS}; \
    python -c "import torch, sys; sys.exit(f'torch {torch.__version__} is a CUDA build' if torch.version.cuda else 0)"
# The dependencies first, from pyproject.toml alone: a change to the sources
# then rebuilds only the last layers.
COPY pyproject.toml /tmp/palro-src/
RUN python -c "import tomllib; print('\n'.join(tomllib.load(open('/tmp/palro-src/pyproject.toml', 'rb'))['project']['dependencies']))" \
    > /tmp/requirements.txt && pip install -r /tmp/requirements.txt && rm /tmp/requirements.txt
COPY . /tmp/palro-src
# Not editable, and the sources are removed: the image runs from
# site-packages, with choreo/, the URDF and the .proto files as package data.
RUN pip install /tmp/palro-src && rm -rf /tmp/palro-src
WORKDIR /data
ENV PALRO_DATA=/data PALRO_MODE=client
VOLUME /data
ENTRYPOINT ["palro"]

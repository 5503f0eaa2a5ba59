# One image for every palro service; docker-compose.yml picks the command.
FROM python:3.11-slim
RUN apt-get update && apt-get install -y --no-install-recommends libportaudio2 espeak-ng sox \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /app
# A CPU build of torch is enough for every service; point PIP_INDEX_URL (or
# TORCH_SPEC) at a CPU wheel where the default index would bring CUDA.
ARG TORCH_SPEC=torch==2.13.0
RUN pip install --no-cache-dir "${TORCH_SPEC}"
COPY . /app
RUN pip install --no-cache-dir /app
ENV PALRO_DATA=/data PALRO_MODE=client PALRO_CONNECT=tcp/router:7447
VOLUME /data
ENTRYPOINT ["palro"]

# syntax=docker/dockerfile:1
# softmpc — CPU by default; build with --build-arg TORCH_INDEX=https://download.pytorch.org/whl/cu124 for CUDA.
ARG PYTHON_VERSION=3.11

FROM python:${PYTHON_VERSION}-slim AS build
ARG TORCH_VERSION=2.13.0
ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
RUN python -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH
RUN pip install "torch==${TORCH_VERSION}" --index-url "${TORCH_INDEX}"
COPY pyproject.toml README.md ./
COPY core ./core
COPY app ./app
# EXTRAS=ros2,ray for the Ray images (docker compose --profile ray)
ARG EXTRAS=ros2
RUN pip install ".[${EXTRAS}]"

FROM python:${PYTHON_VERSION}-slim AS runtime
LABEL org.opencontainers.image.title="softmpc" \
      org.opencontainers.image.description="Model-based control of soft robots with hybrid models" \
      org.opencontainers.image.licenses="MIT"
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    SOFTMPC_HOST=0.0.0.0 \
    SOFTMPC_PORT=8000 \
    SOFTMPC_VISER_PORT=8080 \
    SOFTMPC_DATA_DIR=/data \
    SOFTMPC_ROOT=/opt/softmpc
RUN groupadd --system --gid 10001 softmpc \
    && useradd --system --uid 10001 --gid softmpc --home-dir /opt/softmpc --shell /usr/sbin/nologin softmpc \
    && mkdir -p /data /opt/softmpc \
    && chown softmpc:softmpc /data
COPY --from=build /opt/venv /opt/venv
WORKDIR /opt/softmpc
COPY --chown=softmpc:softmpc web ./web
COPY --chown=softmpc:softmpc migrations ./migrations
COPY --chown=softmpc:softmpc alembic.ini ./
USER 10001:10001
VOLUME ["/data"]
EXPOSE 8000
HEALTHCHECK --interval=30s --timeout=5s --start-period=60s --retries=3 \
    CMD ["python", "-c", "import urllib.request,sys; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=4).status == 200 else 1)"]
CMD ["softmpc", "serve"]

# softmpc: the service image (docs/deploy.md). CPU by default: torch's CPU build from the CPU index.
# CUDA image: --build-arg LOCK=requirements/lock-cuda.txt --build-arg TORCH_INDEX=https://pypi.org/simple
# (PyPI's own torch 2.13.0 for Linux is the CUDA build; it brings CUDA 13.0 as nvidia-* wheels).
# Ray images: --build-arg LOCK=requirements/lock-ray.txt (docker compose --profile ray).
ARG PYTHON_VERSION=3.11

# 1. The locked dependencies alone, in their own layer: a change to the code does not reinstall them.
FROM python:${PYTHON_VERSION}-slim AS deps
ARG LOCK=requirements/lock.txt
ARG PYPI_INDEX=https://pypi.org/simple
ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_ROOT_USER_ACTION=ignore
RUN python -m venv /opt/venv
COPY ${LOCK} /tmp/lock.txt
# Every package pinned with its hashes, wheels only; then what the service never loads goes in the same layer:
# test suites, C++ headers and test binaries (no C++ extension is built at run time), pyarrow's Flight and S3.
RUN /opt/venv/bin/pip install --no-deps --require-hashes --only-binary=:all: \
        --index-url "${PYPI_INDEX}" --extra-index-url "${TORCH_INDEX}" -r /tmp/lock.txt \
    && SP=$(/opt/venv/bin/python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])') \
    && find "$SP" -type d -name tests -prune -exec rm -rf {} + \
    && rm -rf "$SP"/torch/test "$SP"/torch/include "$SP"/torch/share/cmake "$SP"/pyarrow/include \
              "$SP"/pyarrow/src "$SP"/torch/bin/test_* "$SP"/torch/bin/*Test "$SP"/torch/bin/protoc* \
              "$SP"/pyarrow/libarrow_flight.so* "$SP"/pyarrow/libarrow_python_flight.so* "$SP"/pyarrow/_flight.* \
              "$SP"/pyarrow/libarrow_s3.so* "$SP"/pyarrow/_s3fs.* "$SP"/pyarrow/_pyarrow_cpp_tests.* \
    && rm -f /tmp/lock.txt

# 2. The project as a wheel (setuptools comes with the locked dependencies: nothing unlocked is fetched).
FROM deps AS wheel
WORKDIR /src
COPY pyproject.toml README.md ./
COPY core ./core
COPY app ./app
RUN /opt/venv/bin/pip wheel --no-deps --no-build-isolation --wheel-dir /wheels .

# 3. The runtime: the dependency layer as it is, then the project installed last, without dependencies.
FROM python:${PYTHON_VERSION}-slim AS runtime
LABEL org.opencontainers.image.title="softmpc" \
      org.opencontainers.image.description="Model-based control of soft robots with hybrid models" \
      org.opencontainers.image.licenses="MIT"
# matplotlib and other caches live on the data volume: the home directory and the code are not writable.
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_ROOT_USER_ACTION=ignore \
    SOFTMPC_HOST=0.0.0.0 \
    SOFTMPC_PORT=8000 \
    SOFTMPC_VISER_PORT=8080 \
    SOFTMPC_DATA_DIR=/data \
    SOFTMPC_ROOT=/opt/softmpc \
    MPLCONFIGDIR=/data/.cache/matplotlib \
    XDG_CACHE_HOME=/data/.cache
RUN groupadd --system --gid 10001 softmpc \
    && useradd --system --uid 10001 --gid softmpc --no-create-home --home-dir /opt/softmpc \
       --shell /usr/sbin/nologin softmpc \
    && mkdir -p /data/.cache \
    && chown -R softmpc:softmpc /data
COPY --from=deps /opt/venv /opt/venv
COPY --from=wheel /wheels /tmp/wheels
RUN pip install --no-deps --no-index /tmp/wheels/softmpc-*.whl \
    && rm -rf /tmp/wheels \
    && MPLCONFIGDIR=/tmp/mpl python -c "import torch, pyarrow.parquet, pyarrow.csv, matplotlib.pyplot, app.main, app.cli.main" \
    && rm -rf /tmp/mpl
# Code, templates and migrations: owned by root, read-only for the service user.
WORKDIR /opt/softmpc
COPY web ./web
COPY migrations ./migrations
COPY alembic.ini ./
RUN chmod -R u=rwX,go=rX /opt/softmpc
USER 10001:10001
VOLUME ["/data"]
EXPOSE 8000 8080
# The port the service listens on is SOFTMPC_PORT (set it, not --port, when the port changes).
HEALTHCHECK --interval=30s --timeout=5s --start-period=60s --retries=3 \
    CMD ["python", "-c", "import os, sys, urllib.request; port = int(os.environ.get('SOFTMPC_PORT', '8000')); sys.exit(0 if urllib.request.urlopen(f'http://127.0.0.1:{port}/healthz', timeout=4).status == 200 else 1)"]
CMD ["softmpc", "serve"]

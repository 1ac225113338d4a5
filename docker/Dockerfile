# The vae-dmp platform on the CPU: `vaedmp`, mlflow, optuna-dashboard and the Rerun viewer.
# Build from the repository root:  docker build -f docker/Dockerfile -t vaedmp:cpu .
FROM python:3.11-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MPLBACKEND=Agg \
    VAEDMP_CACHE_DIR=/data/cache

# libgl/libglib for pybullet and matplotlib; curl for the health checks
RUN apt-get update \
    && apt-get install -y --no-install-recommends libgl1 libglib2.0-0 curl \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /app
# the CPU wheel of torch first (the default index would pull the multi-GB CUDA build)
RUN pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu
COPY pyproject.toml README.md ./
COPY src ./src
RUN pip install ".[postgres]"
COPY configs ./configs
COPY sweeps ./sweeps
# the stack's entrypoint (compose.yaml): refuses the placeholder password, passes it as PGPASSWORD
COPY docker/entrypoint.sh ./docker/entrypoint.sh

# /data and /mlartifacts owned by the user the services run as: a new named volume mounted there
# starts with this owner, so the workers and the MLflow server can write to it
RUN chmod 755 /app/docker/entrypoint.sh \
    && useradd --create-home --uid 1000 vaedmp \
    && mkdir -p /data /mlartifacts && chown vaedmp /data /mlartifacts
USER vaedmp
WORKDIR /data
CMD ["vaedmp", "--help"]

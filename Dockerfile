# The ugarl image: API server, dashboard and training worker (one image, three roles; see
# docker-compose.yml). Its commands are the README's "Deploy" commands.
FROM python:3.11-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

# A non-root user owns only its data folder; the code stays read-only to it.
RUN useradd --create-home --uid 10001 ugarl && mkdir -p /data/checkpoints && chown -R ugarl /data

WORKDIR /app
# The CPU build of the pinned torch first: from PyPI, torch would pull the multi-GB CUDA build.
RUN pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu
COPY pyproject.toml README.md ./
COPY ugarl ugarl
COPY backend backend
COPY worker worker
COPY frontend frontend
# The study files the Studies page and `ugarl study` read, and docs/: the benchmark data their
# claims and the report read (tests/test_deploy.py checks that every file a study names is in).
COPY studies studies
COPY docs docs
# Every other dependency at its exact pin from pyproject.toml (psycopg for PostgreSQL, Ray).
RUN pip install -e ".[ray]"

# The code version every run records (worker/contract/version.py): the image has no .git, so
# `git describe` is taken at build time (docker-compose.yml passes it) and baked in.
ARG UGARL_CODE_VERSION
RUN test -n "$UGARL_CODE_VERSION" || { echo "build with --build-arg UGARL_CODE_VERSION=\$(git describe --always --dirty --abbrev=12)" >&2; exit 1; }
ENV UGARL_CODE_VERSION=$UGARL_CODE_VERSION

USER ugarl
ENV UGARL_DATA_DIR=/data/checkpoints
VOLUME ["/data"]
EXPOSE 8000

HEALTHCHECK --interval=10s --timeout=5s --start-period=30s --retries=5 \
  CMD ["python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/api/health', timeout=4)"]

CMD ["ugarl", "serve", "--workers", "0", "--host", "0.0.0.0"]

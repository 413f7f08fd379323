# One-command lab deployment: PostgreSQL, the API + dashboard, N training workers.
#   cp .env.example .env
#   UGARL_CODE_VERSION=$(git describe --always --dirty --abbrev=12) docker compose up -d --build --scale worker=4
# (the image bakes that code version in: it has no .git to ask at run time)
# Optional Ray executor instead of the api service (see README, "Deploy"):
#   docker compose --profile ray-head up -d postgres ray-head
name: ugarl

services:
  postgres:
    image: postgres:15-bookworm
    environment:
      POSTGRES_USER: ${POSTGRES_USER:-ugarl}
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in .env}
      POSTGRES_DB: ${POSTGRES_DB:-ugarl}
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U $${POSTGRES_USER} -d $${POSTGRES_DB}"]
      interval: 5s
      timeout: 5s
      retries: 10
    restart: unless-stopped

  api:
    build: &build
      context: .
      args:
        UGARL_CODE_VERSION: ${UGARL_CODE_VERSION:-}
    image: ugarl:latest
    command: ["ugarl", "serve", "--workers", "0", "--host", "0.0.0.0", "--port", "8000"]
    environment:
      DATABASE_URL: postgresql+psycopg://${POSTGRES_USER:-ugarl}:${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in .env}@postgres:5432/${POSTGRES_DB:-ugarl}
      UGARL_TOKEN: ${UGARL_TOKEN:?set UGARL_TOKEN in .env}
      UGARL_WORKER_TOKEN: ${UGARL_WORKER_TOKEN:?set UGARL_WORKER_TOKEN in .env}
      UGARL_DATA_DIR: /data/checkpoints
      UGARL_LEASE_SECONDS: ${UGARL_LEASE_SECONDS:-60}
      UGARL_MAX_ATTEMPTS: ${UGARL_MAX_ATTEMPTS:-3}
      # Host names the server answers to besides localhost (the workers call it "api").
      UGARL_ALLOWED_HOSTS: ${UGARL_ALLOWED_HOSTS:-api}
    ports:
      - "${UGARL_PUBLISH:-127.0.0.1:8000}:8000"
    volumes:
      - checkpoints:/data/checkpoints
    depends_on:
      postgres:
        condition: service_healthy
    restart: unless-stopped

  # Scalable: `docker compose up -d --scale worker=N`; each trains one run at a time.
  worker:
    build: *build
    image: ugarl:latest
    command: ["ugarl", "worker", "--api", "http://api:8000"]
    environment:
      UGARL_WORKER_TOKEN: ${UGARL_WORKER_TOKEN:?set UGARL_WORKER_TOKEN in .env}
    healthcheck:
      disable: true  # the image's check asks for the API, which runs in the api container
    depends_on:
      api:
        condition: service_healthy
    restart: unless-stopped

  # The server with the Ray executor: runs are Ray tasks (a private Ray in this container, or
  # the cluster named by UGARL_RAY_ADDRESS) instead of `worker` containers.
  ray-head:
    build: *build
    image: ugarl:latest
    profiles: ["ray-head"]
    command:
      ["ugarl", "serve", "--workers", "0", "--host", "0.0.0.0", "--port", "8000",
       "--executor", "ray"]
    environment:
      DATABASE_URL: postgresql+psycopg://${POSTGRES_USER:-ugarl}:${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in .env}@postgres:5432/${POSTGRES_DB:-ugarl}
      UGARL_TOKEN: ${UGARL_TOKEN:?set UGARL_TOKEN in .env}
      UGARL_WORKER_TOKEN: ${UGARL_WORKER_TOKEN:?set UGARL_WORKER_TOKEN in .env}
      UGARL_DATA_DIR: /data/checkpoints
      UGARL_RAY_ADDRESS: ${UGARL_RAY_ADDRESS:-}
      # A cluster's tasks call this server by the name or address given here.
      UGARL_ALLOWED_HOSTS: ${UGARL_ALLOWED_HOSTS:-ray-head}
    ports:
      - "${UGARL_PUBLISH:-127.0.0.1:8000}:8000"
    volumes:
      - checkpoints:/data/checkpoints
    shm_size: 2gb  # Ray's object store lives in /dev/shm
    depends_on:
      postgres:
        condition: service_healthy
    restart: unless-stopped

volumes:
  pgdata:
  checkpoints:

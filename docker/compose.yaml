# vae-dmp sweep stack: PostgreSQL (Optuna + MLflow), an MLflow server, Optuna's gRPC storage
# proxy, N sweep workers (through the proxy), optuna-dashboard and a Rerun web viewer. The password comes from docker/.env (see .env.example)
# into each container's environment only: entrypoint.sh refuses an unset password or the
# placeholder `change-me` and hands it to libpq as PGPASSWORD, so the PostgreSQL URLs below carry
# no password and no command line shows one. Every port is bound to ${BIND_ADDRESS} (127.0.0.1
# unless you change it). tests/test_stack.py runs these commands as local processes.
#
#   cp docker/.env.example docker/.env        # then set POSTGRES_PASSWORD
#   docker compose -f docker/compose.yaml up --build --scale worker=4
name: vaedmp

x-platform: &platform
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: vaedmp:cpu
  env_file: .env
  entrypoint: ["/app/docker/entrypoint.sh"]
  volumes:
    - data:/data

services:
  postgres:
    image: postgres:15-bookworm
    env_file: .env
    # the same password guard as the platform, then the image's own entrypoint
    entrypoint: ["sh", "/vaedmp/entrypoint.sh", "docker-entrypoint.sh"]
    command: ["postgres"]
    environment:
      POSTGRES_DB: optuna
    volumes:
      - pgdata:/var/lib/postgresql/data
      - ./postgres-init.sql:/docker-entrypoint-initdb.d/10-databases.sql:ro
      - ./entrypoint.sh:/vaedmp/entrypoint.sh:ro
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U $${POSTGRES_USER} -d optuna"]
      interval: 5s
      timeout: 5s
      retries: 20
    restart: unless-stopped

  mlflow:
    <<: *platform
    command:
      - mlflow
      - server
      - --backend-store-uri
      - postgresql+psycopg2://${POSTGRES_USER:-vaedmp}@postgres:5432/mlflow
      - --artifacts-destination
      - /mlartifacts
      - --serve-artifacts
      - --host
      - 0.0.0.0
      - --port
      - "5000"
      - --workers
      - ${MLFLOW_WORKERS:-2}
      # uvicorn's supervisor kills a server process that answers its health check later than
      # 5 s (its default), which a busy machine does: every request of that process then fails
      - --uvicorn-opts
      - --timeout-worker-healthcheck 60 --timeout-keep-alive 60
      # the Host headers MLflow answers (DNS-rebinding protection): the service name for the
      # workers, localhost for the published port; add yours here if BIND_ADDRESS opens it
      - --allowed-hosts
      - mlflow:5000,localhost:${MLFLOW_PORT:-5000},127.0.0.1:${MLFLOW_PORT:-5000}
    # a named volume starts as a copy of the image's /mlartifacts, which the Dockerfile creates
    # owned by the user the server runs as (vaedmp, uid 1000): the server can write artifacts
    volumes:
      - mlartifacts:/mlartifacts
    ports:
      - "${BIND_ADDRESS:-127.0.0.1}:${MLFLOW_PORT:-5000}:5000"
    depends_on:
      postgres:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "curl", "-fsS", "http://127.0.0.1:5000/health"]
      interval: 10s
      timeout: 5s
      retries: 20
    restart: unless-stopped

  # Optuna's tables, created once before the workers and the dashboard start: workers that
  # start together on an empty database race to create them (`type "studydirection" already
  # exists`), and optuna-dashboard does not create them (`relation "version_info" does not exist`)
  optuna-schema:
    <<: *platform
    command:
      - python
      - -c
      - "import sys, optuna; optuna.storages.RDBStorage(sys.argv[1])"
      - postgresql+psycopg2://${POSTGRES_USER:-vaedmp}@postgres:5432/optuna
    depends_on:
      postgres:
        condition: service_healthy

  # Optuna's gRPC storage proxy: the one holder of the optuna database's connections (at most
  # --threads + 1 = 11, whatever the number of workers); it records the workers' heartbeats and
  # fails (and retries) the trials of workers that stopped beating for PROXY_GRACE seconds.
  # Published on BIND_ADDRESS for workers on other machines: plain gRPC, no password, so only on
  # a private network (docker/README.md)
  optuna-proxy:
    <<: *platform
    command:
      - vaedmp
      - sweep
      - proxy
      - --storage
      - postgresql+psycopg2://${POSTGRES_USER:-vaedmp}@postgres:5432/optuna
      - --host
      - 0.0.0.0
      - --port
      - "13000"
      - --grace
      - ${PROXY_GRACE:-30}
    ports:
      - "${BIND_ADDRESS:-127.0.0.1}:${PROXY_PORT:-13000}:13000"
    depends_on:
      optuna-schema:
        condition: service_completed_successfully
    healthcheck:
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', 13000), 5)"]
      interval: 5s
      timeout: 5s
      retries: 20
    restart: unless-stopped

  # the study is created by whichever worker starts first (create_study with load_if_exists);
  # workers reach it only through the proxy and hold no database connection
  worker:
    <<: *platform
    command:
      - vaedmp
      - sweep
      - ${SWEEP_FILE:-/app/sweeps/humanoid.yaml}
      - --storage
      - grpc://optuna-proxy:13000
      - --tracking-uri
      - http://mlflow:5000
      - --workers
      - "1"
      - --out-dir
      - /data/outputs
      - --seed-offset
      - auto
    deploy:
      replicas: ${SWEEP_WORKERS:-2}
    depends_on:
      optuna-proxy:
        condition: service_healthy
      mlflow:
        condition: service_healthy
    restart: on-failure

  dashboard:
    <<: *platform
    command:
      - optuna-dashboard
      - postgresql+psycopg2://${POSTGRES_USER:-vaedmp}@postgres:5432/optuna
      - --host
      - 0.0.0.0
      - --port
      - "8081"
    ports:
      - "${BIND_ADDRESS:-127.0.0.1}:${DASHBOARD_PORT:-8081}:8081"
    depends_on:
      optuna-schema:
        condition: service_completed_successfully
    restart: unless-stopped

  rerun:
    <<: *platform
    command:
      - rerun
      - --serve-web
      - --bind
      - 0.0.0.0
      - --web-viewer-port
      - "9090"
      - --port
      - "9876"
    ports:
      - "${BIND_ADDRESS:-127.0.0.1}:${RERUN_PORT:-9090}:9090"
      - "${BIND_ADDRESS:-127.0.0.1}:${RERUN_GRPC_PORT:-9876}:9876"
    restart: unless-stopped

volumes:
  pgdata:
  mlartifacts:
  data:

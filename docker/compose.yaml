# vae-dmp sweep stack: PostgreSQL (Optuna + MLflow), an MLflow server, N sweep workers,
# optuna-dashboard and a Rerun web viewer. Passwords come from docker/.env (see .env.example);
# every port is bound to ${BIND_ADDRESS} (127.0.0.1 unless you change it).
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
  volumes:
    - data:/data

services:
  postgres:
    image: postgres:15-bookworm
    env_file: .env
    environment:
      POSTGRES_DB: optuna
    volumes:
      - pgdata:/var/lib/postgresql/data
      - ./postgres-init.sql:/docker-entrypoint-initdb.d/10-databases.sql:ro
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
      - postgresql+psycopg2://${POSTGRES_USER:-vaedmp}:${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in docker/.env}@postgres:5432/mlflow
      - --artifacts-destination
      - /mlartifacts
      - --serve-artifacts
      - --host
      - 0.0.0.0
      - --port
      - "5000"
      - --allowed-hosts
      - "*"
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

  # the study is created by whichever worker starts first; optuna creates it idempotently on
  # PostgreSQL (the race of two processes creating one SQLite file does not apply to a server)
  worker:
    <<: *platform
    command:
      - vaedmp
      - sweep
      - ${SWEEP_FILE:-/app/sweeps/humanoid.yaml}
      - --storage
      - postgresql+psycopg2://${POSTGRES_USER:-vaedmp}:${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in docker/.env}@postgres:5432/optuna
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
      postgres:
        condition: service_healthy
      mlflow:
        condition: service_healthy
    restart: on-failure

  dashboard:
    <<: *platform
    command:
      - optuna-dashboard
      - postgresql+psycopg2://${POSTGRES_USER:-vaedmp}:${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in docker/.env}@postgres:5432/optuna
      - --host
      - 0.0.0.0
      - --port
      - "8081"
    ports:
      - "${BIND_ADDRESS:-127.0.0.1}:${DASHBOARD_PORT:-8081}:8081"
    depends_on:
      postgres:
        condition: service_healthy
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

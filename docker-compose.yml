# geoadapt on a real cluster: MLflow on PostgreSQL with basic auth, a Ray head, scalable Ray workers,
# and a one-shot launcher running `geoadapt sweep run`.
#
#   cp .env.example .env                      # then change the passwords
#   docker compose up -d --scale ray-worker=3
#   docker compose run --rm launcher          # or: SWEEP_SPEC=sweeps/switching.yaml docker compose run --rm launcher
#
# Every published port binds 127.0.0.1 only. Ray has no authentication: anyone who reaches its GCS, client
# or dashboard/jobs port can run code on the cluster, so those ports stay on loopback and on the compose
# network. Reach them from another machine through an SSH tunnel, never by publishing them wider.

x-geoadapt: &geoadapt
  build:
    context: .
    dockerfile: services/geoadapt/Dockerfile
  image: geoadapt:latest
  shm_size: "2gb"  # Ray's object store lives in /dev/shm
  # Ray Tune (>= 2.7) keeps experiment state and checkpoints under the sweep's storage path, which every node must
  # read and write at the same path: trials on a worker persist checkpoints there, the launcher (the driver) reads
  # them back to log artifacts and to resume. One volume, mounted at the same path in the head, the workers and the
  # launcher; the launcher runs sweeps under it (--storage). With workers on other hosts, use a shared filesystem
  # (NFS) at this path.
  volumes:
    - sweeps-state:/home/geoadapt/work
  environment: &geoadapt-env
    MLFLOW_TRACKING_URI: http://mlflow:5000
    MLFLOW_TRACKING_USERNAME: ${MLFLOW_AUTH_ADMIN_USERNAME:?set it in .env}
    MLFLOW_TRACKING_PASSWORD: ${MLFLOW_AUTH_ADMIN_PASSWORD:?set it in .env}

services:
  postgres:
    image: postgres:16
    environment:
      POSTGRES_USER: ${POSTGRES_USER:?set it in .env}
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set it in .env}
      POSTGRES_DB: ${POSTGRES_DB:-mlflow}
    volumes:
      - postgres-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U $${POSTGRES_USER} -d $${POSTGRES_DB}"]
      interval: 5s
      timeout: 5s
      retries: 20
    restart: unless-stopped

  mlflow:
    build:
      context: .
      dockerfile: services/mlflow/Dockerfile
    image: geoadapt-mlflow:latest
    environment:
      POSTGRES_HOST: postgres
      POSTGRES_USER: ${POSTGRES_USER:?set it in .env}
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set it in .env}
      POSTGRES_DB: ${POSTGRES_DB:-mlflow}
      MLFLOW_AUTH_ADMIN_USERNAME: ${MLFLOW_AUTH_ADMIN_USERNAME:?set it in .env}
      MLFLOW_AUTH_ADMIN_PASSWORD: ${MLFLOW_AUTH_ADMIN_PASSWORD:?set it in .env}
    volumes:
      - mlflow-artifacts:/artifacts
    ports:
      - "127.0.0.1:5000:5000"  # the MLflow UI: http://127.0.0.1:5000
    depends_on:
      postgres:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "curl", "-fsS", "http://127.0.0.1:5000/health"]
      interval: 10s
      timeout: 5s
      start_period: 60s
      retries: 12
    restart: unless-stopped

  ray-head:
    <<: *geoadapt
    command: >
      sh -c "ray start --head --node-ip-address=$$(hostname -i) --port=6379
      --num-cpus=${RAY_HEAD_CPUS:-2} --dashboard-host=0.0.0.0 --dashboard-port=8265
      --ray-client-server-port=10001 --disable-usage-stats --block"
    ports:
      - "127.0.0.1:8265:8265"    # Ray dashboard and jobs API (no authentication: loopback only)
      - "127.0.0.1:10001:10001"  # Ray client (no authentication: loopback only)
    healthcheck:
      test: ["CMD", "ray", "status", "--address=127.0.0.1:6379"]
      interval: 10s
      timeout: 10s
      start_period: 30s
      retries: 12
    depends_on:
      mlflow:
        condition: service_healthy
    restart: unless-stopped

  ray-worker:
    <<: *geoadapt
    command: >
      sh -c "ray start --address=ray-head:6379 --node-ip-address=$$(hostname -i)
      --num-cpus=${RAY_WORKER_CPUS:-2} --disable-usage-stats --block"
    depends_on:
      ray-head:
        condition: service_healthy
    restart: unless-stopped

  launcher:
    <<: *geoadapt
    # The driver joins the cluster as a node without CPUs, so trials run on the head and the workers.
    command: >
      sh -c "ray start --address=ray-head:6379 --node-ip-address=$$(hostname -i) --num-cpus=0
      --disable-usage-stats && geoadapt sweep run /opt/geoadapt/${SWEEP_SPEC:-sweeps/quickstart.yaml}
      --storage /home/geoadapt/work/sweep_runs"
    environment:
      <<: *geoadapt-env
      RAY_ADDRESS: auto
    working_dir: /home/geoadapt/work
    depends_on:
      ray-head:
        condition: service_healthy
      mlflow:
        condition: service_healthy
    restart: "no"
    profiles: ["launch"]

volumes:
  postgres-data:
  mlflow-artifacts:
  sweeps-state:

# MLflow tracking server: PostgreSQL backend store, proxied artifacts, MLflow's basic-auth app.
FROM python:3.11-slim

ARG MLFLOW_VERSION=3.18.0

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

RUN apt-get update \
    && apt-get install -y --no-install-recommends curl \
    && rm -rf /var/lib/apt/lists/* \
    && pip install "mlflow==${MLFLOW_VERSION}" "psycopg[binary]" \
    && useradd --create-home --uid 1000 mlflow \
    && mkdir -p /artifacts /etc/mlflow \
    && chown mlflow /artifacts /etc/mlflow

COPY services/mlflow/entrypoint.sh /usr/local/bin/mlflow-entrypoint
USER mlflow
EXPOSE 5000
ENTRYPOINT ["/usr/local/bin/mlflow-entrypoint"]

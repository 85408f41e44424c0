#!/bin/sh
# Start the MLflow server on PostgreSQL with basic auth. Credentials come from the environment (.env):
# POSTGRES_USER, POSTGRES_PASSWORD, POSTGRES_DB, POSTGRES_HOST, MLFLOW_AUTH_ADMIN_USERNAME,
# MLFLOW_AUTH_ADMIN_PASSWORD. Nothing secret is baked into the image.
set -eu
: "${POSTGRES_USER:?}" "${POSTGRES_PASSWORD:?}" "${POSTGRES_DB:?}" "${MLFLOW_AUTH_ADMIN_USERNAME:?}" "${MLFLOW_AUTH_ADMIN_PASSWORD:?}"
db="postgresql://${POSTGRES_USER}:${POSTGRES_PASSWORD}@${POSTGRES_HOST:-postgres}:5432/${POSTGRES_DB}"

# The auth app keeps its users in the same database; new users may read, not write, by default.
cat > /etc/mlflow/basic_auth.ini <<INI
[mlflow]
default_permission = READ
database_uri = ${db}
authorization_function = mlflow.server.auth:authenticate_request_basic_auth
INI
export MLFLOW_AUTH_CONFIG_PATH=/etc/mlflow/basic_auth.ini
export MLFLOW_SERVER_ENABLE_JOB_EXECUTION=false

exec mlflow server \
    --app-name basic-auth \
    --backend-store-uri "${db}" \
    --artifacts-destination /artifacts \
    --serve-artifacts \
    --host 0.0.0.0 --port 5000 \
    --workers "${MLFLOW_WORKERS:-2}" \
    "$@"

#!/bin/sh
# Entrypoint of every service of the stack (the platform image and the postgres container):
# refuses to start without a real POSTGRES_PASSWORD, then hands it to libpq (psycopg2, used by
# Optuna, MLflow and optuna-dashboard) through the environment as PGPASSWORD, so that no
# password appears in a command line (`ps`, /proc/PID/cmdline), and runs the command.
#
#   entrypoint.sh COMMAND [ARGS...]
set -eu
# the placeholder of docker/.env.example
PLACEHOLDER="change-me"
case "${POSTGRES_PASSWORD:-}" in
"")
    echo "vaedmp stack: POSTGRES_PASSWORD is not set: set it in docker/.env (see docker/.env.example)" >&2
    exit 64
    ;;
"$PLACEHOLDER")
    echo "vaedmp stack: POSTGRES_PASSWORD in docker/.env is still the placeholder '$PLACEHOLDER' of .env.example: set a password of your own" >&2
    exit 64
    ;;
esac
PGPASSWORD="$POSTGRES_PASSWORD"
export PGPASSWORD
[ "$#" -gt 0 ] || { echo "vaedmp stack: entrypoint.sh: no command given" >&2; exit 64; }
exec "$@"

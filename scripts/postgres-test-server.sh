#!/usr/bin/env bash
# A throw-away PostgreSQL 15 server for the test suite and the benchmarks.
#
#   scripts/postgres-test-server.sh start   # initdb + start (idempotent), prints the admin URL
#   scripts/postgres-test-server.sh url     # prints the admin URL
#   scripts/postgres-test-server.sh status  # exit 0 when it is running
#   scripts/postgres-test-server.sh stop    # stops it and removes its data folder
#
# The data folder is /tmp/forgetrace-pg-$PGPORT (port 54329 unless PGPORT says otherwise).
# Authentication is `trust` on 127.0.0.1 only, and durability is switched off (fsync,
# synchronous_commit, full_page_writes): never point anything that matters at this server.
# PostgreSQL refuses to run as root, so when we are root the server runs as the `postgres` user.
set -euo pipefail

PORT="${PGPORT:-54329}"
DATA_DIR="/tmp/forgetrace-pg-${PORT}"
LOG_FILE="${DATA_DIR}.log"
URL="postgresql+psycopg://postgres@127.0.0.1:${PORT}/postgres"

# Debian keeps the server binaries off PATH; prefer them so `postgres` matches `initdb`.
for dir in /usr/lib/postgresql/15/bin /usr/lib/postgresql/*/bin; do
    if [[ -x "${dir}/pg_ctl" ]]; then
        PATH="${dir}:${PATH}"
        break
    fi
done

as_owner() {
    if [[ "$(id -u)" == "0" ]]; then
        runuser -u postgres -- "$@"
    else
        "$@"
    fi
}

is_running() {
    [[ -f "${DATA_DIR}/postmaster.pid" ]] && as_owner pg_ctl -D "${DATA_DIR}" status >/dev/null 2>&1
}

start() {
    if is_running; then
        echo "${URL}"
        return 0
    fi
    if [[ ! -f "${DATA_DIR}/PG_VERSION" ]]; then
        rm -rf "${DATA_DIR}"
        mkdir -p "${DATA_DIR}"
        if [[ "$(id -u)" == "0" ]]; then
            chown postgres:postgres "${DATA_DIR}"
        fi
        chmod 700 "${DATA_DIR}"
        as_owner initdb -D "${DATA_DIR}" -U postgres --auth=trust --encoding=UTF8 \
            --locale=C.UTF-8 >/dev/null
        cat >>"${DATA_DIR}/postgresql.conf" <<EOF
# forgetrace test server: fast, not durable.
listen_addresses = '127.0.0.1'
port = ${PORT}
unix_socket_directories = '${DATA_DIR}'
fsync = off
synchronous_commit = off
full_page_writes = off
max_connections = 200
shared_buffers = 256MB
EOF
        cat >"${DATA_DIR}/pg_hba.conf" <<EOF
local all all trust
host  all all 127.0.0.1/32 trust
EOF
    fi
    touch "${LOG_FILE}"
    if [[ "$(id -u)" == "0" ]]; then
        chown postgres:postgres "${LOG_FILE}"
    fi
    as_owner pg_ctl -D "${DATA_DIR}" -l "${LOG_FILE}" -w -t 60 start >/dev/null
    echo "${URL}"
}

stop() {
    if is_running; then
        as_owner pg_ctl -D "${DATA_DIR}" -m fast -w stop >/dev/null
    fi
    rm -rf "${DATA_DIR}" "${LOG_FILE}"
}

case "${1:-}" in
    start) start ;;
    stop) stop ;;
    url) echo "${URL}" ;;
    status) is_running ;;
    *)
        echo "usage: $0 start|stop|url|status" >&2
        exit 2
        ;;
esac

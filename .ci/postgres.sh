#!/usr/bin/env bash
# A throw-away PostgreSQL server on 127.0.0.1 for the distributed sweep tests.
#
#   .ci/postgres.sh start DIR   # init a cluster in DIR (created), start it on a free port,
#                               # create the database "vaedmp", print its URL on stdout
#   .ci/postgres.sh stop DIR    # stop the server of DIR (fast shutdown)
#   .ci/postgres.sh url DIR     # print the URL of a started server
#
# Installs Debian's `postgresql` package with apt-get when initdb/pg_ctl are missing and
# CI=true or VAEDMP_INSTALL_POSTGRES=1 (CI runs as root on Debian). PostgreSQL refuses to run as
# root: as root the cluster belongs to the `postgres` user the package creates. Everything but the
# URL goes to stderr. Trust authentication, listening on 127.0.0.1 only.
set -euo pipefail

log() { echo "postgres.sh: $*" >&2; }

find_bindir() {
    local d
    for d in $(ls -d /usr/lib/postgresql/*/bin 2>/dev/null | sort -V -r); do
        if [[ -x "$d/initdb" && -x "$d/pg_ctl" ]]; then echo "$d"; return 0; fi
    done
    if command -v initdb >/dev/null 2>&1 && command -v pg_ctl >/dev/null 2>&1; then
        dirname "$(command -v initdb)"; return 0
    fi
    return 1
}

ensure_installed() {
    if BINDIR=$(find_bindir); then return 0; fi
    if [[ "${CI:-}" == "true" || "${VAEDMP_INSTALL_POSTGRES:-}" == "1" ]]; then
        log "installing PostgreSQL with apt-get"
        local sudo=""
        [[ "$(id -u)" != "0" ]] && sudo="sudo"
        $sudo apt-get update -qq >&2
        DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq postgresql >&2
        BINDIR=$(find_bindir) || { log "initdb/pg_ctl still missing after apt-get"; exit 3; }
    else
        log "initdb/pg_ctl not installed (apt-get install postgresql, or set CI=true)"
        exit 3
    fi
}

# run a PostgreSQL binary as the cluster owner
as_owner() {
    if [[ "$(id -u)" == "0" ]]; then
        runuser -u postgres -- "$@"
    else
        "$@"
    fi
}

free_port() {
    python3 - <<'EOF'
import socket
s = socket.socket()
s.bind(("127.0.0.1", 0))
print(s.getsockname()[1])
s.close()
EOF
}

cmd="${1:-}"
dir="${2:-}"
[[ -n "$cmd" && -n "$dir" ]] || { echo "usage: $0 start|stop|url DIR" >&2; exit 2; }

case "$cmd" in
start)
    ensure_installed
    mkdir -p "$dir"
    dir="$(cd "$dir" && pwd)"
    data="$dir/data"
    if [[ "$(id -u)" == "0" ]]; then
        chown postgres "$dir"
        chmod 700 "$dir"
        # the owner must be able to reach the directory
        p="$dir"; while [[ "$p" != "/" ]]; do p="$(dirname "$p")"; chmod o+x "$p" 2>/dev/null || true; done
    fi
    if [[ ! -f "$data/PG_VERSION" ]]; then
        as_owner "$BINDIR/initdb" -D "$data" -U postgres --auth=trust -E UTF8 --locale=C >"$dir/initdb.log" 2>&1 \
            || { cat "$dir/initdb.log" >&2; exit 4; }
    fi
    port="$(free_port)"
    as_owner "$BINDIR/pg_ctl" -D "$data" -l "$dir/server.log" -w -t 60 \
        -o "-h 127.0.0.1 -p $port -k $dir -c fsync=off -c max_connections=100" start >&2 \
        || { cat "$dir/server.log" >&2; exit 5; }
    as_owner "$BINDIR/createdb" -h 127.0.0.1 -p "$port" -U postgres vaedmp >&2 || true
    url="postgresql://postgres@127.0.0.1:$port/vaedmp"
    echo "$url" >"$dir/url"
    echo "$url"
    ;;
stop)
    BINDIR=$(find_bindir) || exit 0
    if [[ -f "$dir/data/postmaster.pid" ]]; then
        as_owner "$BINDIR/pg_ctl" -D "$dir/data" -m fast -w stop >&2 || true
    fi
    ;;
url)
    cat "$dir/url"
    ;;
*)
    echo "usage: $0 start|stop|url DIR" >&2; exit 2
    ;;
esac

#!/usr/bin/env bash
# A throwaway PostgreSQL server on 127.0.0.1 for the portability tests (tests/integration/test_postgres.py).
#   tests/postgres_server.sh start   -> prints the SQLAlchemy URL on stdout (installs Debian's postgresql if missing)
#   tests/postgres_server.sh stop
# Loopback only, trust auth, data in a temporary folder that stop removes.
set -euo pipefail
PORT=${REHABLOOP_TEST_PG_PORT:-55432}
DIR=${REHABLOOP_TEST_PG_DIR:-/tmp/rehabloop-test-pg}
bin() { ls -d /usr/lib/postgresql/*/bin 2>/dev/null | sort -V | tail -n 1; }
as_pg() { if [ "$(id -u)" = 0 ]; then su postgres -s /bin/sh -c "$*"; else sh -c "$*"; fi; }
case "${1:-}" in
  start)
    if [ -z "$(bin)" ]; then
      (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq postgresql >/dev/null) >&2
    fi
    B=$(bin)
    as_pg "$B/pg_ctl -D $DIR status" >/dev/null 2>&1 && { echo "postgresql+psycopg2://postgres@127.0.0.1:$PORT/rehabloop_test"; exit 0; }
    rm -rf "$DIR"; mkdir -p "$DIR"; [ "$(id -u)" = 0 ] && chown postgres "$DIR"
    as_pg "$B/initdb -D $DIR -A trust -U postgres" >/dev/null
    as_pg "$B/pg_ctl -D $DIR -o '-c listen_addresses=127.0.0.1 -p $PORT -k $DIR' -l $DIR/server.log -w start" >/dev/null
    as_pg "$B/createdb -h 127.0.0.1 -p $PORT -U postgres rehabloop_test"
    echo "postgresql+psycopg2://postgres@127.0.0.1:$PORT/rehabloop_test"
    ;;
  stop)
    B=$(bin)
    [ -n "$B" ] && as_pg "$B/pg_ctl -D $DIR -m fast stop" >/dev/null 2>&1 || true
    rm -rf "$DIR"
    ;;
  *) echo "usage: $0 start|stop" >&2; exit 2 ;;
esac

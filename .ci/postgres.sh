# Sourced by .ci/run: a throw-away PostgreSQL server for the `wbc tune` storage test (tests/tune/test_postgres.py).
# start_postgres installs Debian's postgresql if it is missing (as root), starts a cluster in a temporary folder
# listening on 127.0.0.1 only (as the postgres user when run as root), creates the database wbc_tune and exports
# its URL as WBC_TEST_POSTGRES_URL; stop_postgres stops the server and removes the folder. Without a server the
# test skips, saying why.

PG_DIR=""
PG_BIN=""
PG_AS=()

_pg_bin() { ls -d /usr/lib/postgresql/*/bin 2>/dev/null | sort -V | tail -n 1; }

start_postgres() {
  if [ -z "$(_pg_bin)" ] && [ "$(id -u)" -eq 0 ]; then
    echo "installing postgresql (Debian) for the storage test" >&2
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq postgresql) >/dev/null 2>&1 \
      || echo "apt-get install postgresql failed" >&2
  fi
  PG_BIN="$(_pg_bin)"
  if [ -z "$PG_BIN" ]; then
    echo "no PostgreSQL server binaries: tests/tune/test_postgres.py will skip" >&2
    return 0
  fi
  PG_DIR="$(mktemp -d)"
  if [ "$(id -u)" -eq 0 ]; then
    chown postgres: "$PG_DIR"
    PG_AS=(runuser -u postgres --)
  fi
  local port
  port="$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')"
  if "${PG_AS[@]}" "$PG_BIN/initdb" -D "$PG_DIR/data" -U wbc -A trust >"$PG_DIR/initdb.log" 2>&1 \
    && "${PG_AS[@]}" "$PG_BIN/pg_ctl" -D "$PG_DIR/data" -l "$PG_DIR/server.log" -w -t 60 \
         -o "-c listen_addresses=127.0.0.1 -p $port -k $PG_DIR" start >/dev/null \
    && "${PG_AS[@]}" "$PG_BIN/createdb" -h 127.0.0.1 -p "$port" -U wbc wbc_tune; then
    export WBC_TEST_POSTGRES_URL="postgresql://wbc@127.0.0.1:$port/wbc_tune"
    echo "PostgreSQL test server on 127.0.0.1:$port" >&2
  else
    echo "PostgreSQL did not start:" >&2
    cat "$PG_DIR/initdb.log" "$PG_DIR/server.log" >&2 2>/dev/null
  fi
}

stop_postgres() {
  if [ -n "$PG_DIR" ] && [ -d "$PG_DIR" ]; then
    if [ -f "$PG_DIR/data/postmaster.pid" ]; then
      "${PG_AS[@]}" "$PG_BIN/pg_ctl" -D "$PG_DIR/data" -m fast -w stop >/dev/null 2>&1
    fi
    rm -rf "$PG_DIR"
  fi
  PG_DIR=""
}

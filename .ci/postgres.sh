#!/usr/bin/env bash
# A PostgreSQL server on loopback for the sweep tests across workers (Debian's package),
# with a user and a database for them. Prints the variables the tests read.
set -euo pipefail
if ! command -v pg_ctlcluster >/dev/null 2>&1; then
    apt-get update -qq >/dev/null
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq postgresql >/dev/null
fi
version=$(ls /etc/postgresql | sort -n | tail -1)
pg_ctlcluster "$version" main start >&2 2>/dev/null || pg_ctlcluster "$version" main status >/dev/null
password=ci-loopback-only
psql_as_postgres() { su postgres -c "psql -v ON_ERROR_STOP=1 -qtAc \"$1\""; }
if [ "$(psql_as_postgres "SELECT 1 FROM pg_roles WHERE rolname = 'ddpg'")" != 1 ]; then
    psql_as_postgres "CREATE USER ddpg PASSWORD '$password'"
fi
if [ "$(psql_as_postgres "SELECT 1 FROM pg_database WHERE datname = 'ddpg_sweeps'")" != 1 ]; then
    su postgres -c "createdb -O ddpg ddpg_sweeps"
fi
echo "export DDPG_JAX_TEST_POSTGRES_URL=postgresql://ddpg@127.0.0.1:5432/ddpg_sweeps"
echo "export DDPG_JAX_STORAGE_PASSWORD=$password"
echo "export DDPG_JAX_REQUIRE_POSTGRES=1"

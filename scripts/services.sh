#!/usr/bin/env bash
# System services the tests use, from Debian's packages: PostgreSQL on 127.0.0.1:5432 (the store's
# tests run on it as well as on SQLite), Chromium (the browser tests) and e2fsprogs (a full or failing
# disk under a real server). Needs root and apt-get;
# safe to run again. The test role is rowdetr/rowdetr with CREATEDB: each test run makes its own
# throw-away database, so nothing of a user's is touched.
set -euo pipefail

if [ "$(id -u)" != 0 ] || ! command -v apt-get >/dev/null; then
  echo "services: not root or no apt-get; install PostgreSQL and Chromium yourself" >&2
  exit 0
fi

missing=()
command -v pg_ctlcluster >/dev/null || missing+=(postgresql)
[ -x /usr/bin/chromium ] || missing+=(chromium)
command -v mkfs.ext4 >/dev/null || missing+=(e2fsprogs)  # the disk-error tests mount a small ext4 image
command -v node >/dev/null || missing+=(nodejs)  # the editor's JavaScript fit is checked against Python's
if [ ${#missing[@]} -gt 0 ]; then
  echo "services: installing ${missing[*]} (apt)"
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null
fi

# The Debian package creates cluster "main" of its version; start it on loopback only.
version=$(ls /usr/lib/postgresql | sort -n | tail -1)
if ! pg_lsclusters -h | grep -q "^$version main"; then
  pg_createcluster "$version" main >/dev/null
fi
conf=/etc/postgresql/$version/main/postgresql.conf
grep -q "^listen_addresses = '127.0.0.1'" "$conf" || echo "listen_addresses = '127.0.0.1'" >> "$conf"
if ! pg_lsclusters -h | grep "^$version main" | grep -q online; then
  pg_ctlcluster "$version" main start
fi
for _ in $(seq 30); do
  pg_isready -q -h 127.0.0.1 -p 5432 && break
  sleep 0.5
done
runuser -u postgres -- psql -q -h /var/run/postgresql -c \
  "DO \$\$ BEGIN IF NOT EXISTS (SELECT FROM pg_roles WHERE rolname = 'rowdetr') THEN
     CREATE ROLE rowdetr LOGIN PASSWORD 'rowdetr' CREATEDB; END IF; END \$\$;"
echo "services: PostgreSQL $version on 127.0.0.1:5432 (role rowdetr), Chromium $(/usr/bin/chromium --version 2>/dev/null | awk '{print $2}')"

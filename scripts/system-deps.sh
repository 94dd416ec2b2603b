#!/usr/bin/env bash
# System packages the tests need beyond Python: Debian's Chromium for the dashboard's browser
# test (Playwright drives it; it downloads no browser of its own), openssl for the TLS tests and
# the PostgreSQL server binaries for the historian's tests (they initdb a throwaway cluster in a
# temporary directory; no cluster is created or started by the install).
# Installs only what is missing; uses sudo when not root.
set -euo pipefail
need=()
[ -x /usr/bin/chromium ] || need+=(chromium)
command -v openssl >/dev/null || need+=(openssl)
compgen -G "/usr/lib/postgresql/*/bin/initdb" >/dev/null || command -v initdb >/dev/null || need+=(postgresql)
[ ${#need[@]} -eq 0 ] && exit 0
if ! command -v apt-get >/dev/null; then
    echo "missing: ${need[*]} (install them with your package manager)" >&2
    exit 1
fi
sudo=""
[ "$(id -u)" -eq 0 ] || sudo="sudo"
echo "installing ${need[*]} (apt-get)" >&2
if [[ " ${need[*]} " == *" postgresql "* ]]; then
    # Debian's package would create and start a "main" cluster on port 5432: the tests need none.
    $sudo mkdir -p /etc/postgresql-common/createcluster.d
    echo "create_main_cluster = false" | $sudo tee /etc/postgresql-common/createcluster.d/kilnd-tests.conf >/dev/null
fi
$sudo apt-get update -qq
DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null

#!/usr/bin/env bash
# Certificates for kilnd's Zenoh bus over mutual TLS: a private CA, the daemon's certificate and
# one client certificate per common name (CN). The daemon's access control (config/zenoh/
# kilnd-tls.json5) decides by CN who may send commands, so a CN names a role or a person.
#
#   scripts/make-certs.sh [-o DIR] [-n NAME]... [-s SERVER] [-d DAYS] [-f] [CLIENT_CN ...]
#
#   -o DIR   where the files go (default ./tls; on the kiln PC: /etc/kilnd/tls)
#   -n NAME  a DNS name or IP address clients use to reach the daemon (repeatable). The daemon's
#            certificate holds them as subjectAltName, which clients verify. Default: this
#            host's name, localhost and 127.0.0.1.
#   -s SERVER  the name (and CN) of the certificate that listens, SERVER.pem (default kilnd, the
#            daemon's); e.g. -s kilnd-router -n router.plant.example for the plant's router
#   -d DAYS  validity of the daemon and client certificates (default 825); the CA gets 10 years
#   -f       replace existing daemon/client certificates (the CA is never replaced)
#   CLIENT_CN  client certificates to make (default: kilnd-operator kilnd-opcua kilnd-dashboard
#            kilnd-viewer). The first three are "operators" in the example ACL; kilnd-viewer is
#            read-only, for kilnd tail / kilnd record.
#
# Files (keys are created mode 0600):
#   ca.pem, ca.key        the CA. Every node gets ca.pem; keep ca.key OFF the kiln PC (it mints
#                         operators). Re-running with the same DIR reuses it, so adding an
#                         operator later is `scripts/make-certs.sh -o DIR alice-operator`.
#   kilnd.pem, kilnd.key  the daemon (CN kilnd; serverAuth+clientAuth, since a peer daemon may
#                         also connect out, e.g. to `kilnd record --listen`)
#   CN.pem, CN.key        one client each (clientAuth)
#
# Keys are ECDSA P-256 in PKCS#8 PEM, which zenoh's TLS (rustls) reads.
set -euo pipefail

usage() { sed -n '2,/^set -euo/p' "$0" | sed '$d; s/^# \{0,1\}//'; exit "${1:-0}"; }
die() { echo "make-certs: error: $*" >&2; exit 2; }

out=./tls
server=kilnd
days=825
force=0
names=()
while getopts ":o:n:s:d:fh" opt; do
    case $opt in
        o) out=$OPTARG ;;
        n) names+=("$OPTARG") ;;
        s) server=$OPTARG ;;
        d) days=$OPTARG ;;
        f) force=1 ;;
        h) usage 0 ;;
        :) die "-$OPTARG needs a value (see -h)" ;;
        *) die "unknown option -$OPTARG (see -h)" ;;
    esac
done
shift $((OPTIND - 1))
clients=("$@")
[ ${#clients[@]} -gt 0 ] || clients=(kilnd-operator kilnd-opcua kilnd-dashboard kilnd-viewer)
[ ${#names[@]} -gt 0 ] || names=("$(hostname)" localhost 127.0.0.1)

command -v openssl >/dev/null || die "openssl is not installed (apt-get install openssl)"
[[ $days =~ ^[1-9][0-9]*$ ]] || die "-d DAYS must be a positive whole number, got '$days'"
[[ $server =~ ^[A-Za-z0-9][A-Za-z0-9._-]*$ ]] && [ "$server" != ca ] \
    || die "-s '$server': use letters, digits, '.', '_' and '-' (e.g. kilnd-router)"
for cn in "${clients[@]}"; do
    # The CN becomes a file name and an ACL entry: keep it to a safe alphabet.
    [[ $cn =~ ^[A-Za-z0-9][A-Za-z0-9._-]*$ ]] \
        || die "client name '$cn': use letters, digits, '.', '_' and '-' (e.g. kilnd-operator)"
    [ "$cn" != "$server" ] && [ "$cn" != ca ] || die "client name '$cn' is reserved (server / CA files)"
done
san=()
for n in "${names[@]}"; do
    if [[ $n =~ ^[0-9.]+$ || $n == *:* ]]; then san+=("IP:$n")
    elif [[ $n =~ ^[A-Za-z0-9*]([A-Za-z0-9.-]*[A-Za-z0-9])?$ ]]; then san+=("DNS:$n")
    else die "-n '$n' is neither a host name nor an IP address"; fi
done
san_list=$(IFS=,; echo "${san[*]}")

mkdir -p "$out"
umask 077
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

# Our own minimal openssl config, so the result does not depend on the distribution's defaults.
cat >"$tmp/openssl.cnf" <<EOF
[req]
distinguished_name = dn
prompt = no
[dn]
[ca_ext]
basicConstraints = critical, CA:TRUE, pathlen:0
keyUsage = critical, keyCertSign, cRLSign
subjectKeyIdentifier = hash
[server_ext]
basicConstraints = critical, CA:FALSE
keyUsage = critical, digitalSignature
extendedKeyUsage = serverAuth, clientAuth
subjectAltName = $san_list
subjectKeyIdentifier = hash
authorityKeyIdentifier = keyid
[client_ext]
basicConstraints = critical, CA:FALSE
keyUsage = critical, digitalSignature
extendedKeyUsage = clientAuth
subjectKeyIdentifier = hash
authorityKeyIdentifier = keyid
EOF

newkey() { openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null; }
serial() { echo "0x$(openssl rand -hex 15)"; }  # random, positive, < 20 bytes (RFC 5280)

if [ -e "$out/ca.pem" ] || [ -e "$out/ca.key" ]; then
    [ -e "$out/ca.pem" ] && [ -e "$out/ca.key" ] || die "$out has only one of ca.pem / ca.key"
    echo "reusing the CA in $out (ca.pem, ca.key)"
else
    newkey "$out/ca.key"
    openssl req -config "$tmp/openssl.cnf" -new -x509 -key "$out/ca.key" -subj "/O=kilnd/CN=kilnd-ca" \
        -days 3650 -extensions ca_ext -set_serial "$(serial)" -out "$out/ca.pem"
    echo "made the CA: $out/ca.pem (keep $out/ca.key offline)"
fi

# leaf NAME CN EXTENSIONS
leaf() {
    if [ -e "$out/$1.pem" ] && [ "$force" = 0 ]; then
        echo "kept $out/$1.pem (exists; -f replaces it)"
        return
    fi
    newkey "$tmp/$1.key"
    openssl req -config "$tmp/openssl.cnf" -new -key "$tmp/$1.key" -subj "/O=kilnd/CN=$2" -out "$tmp/$1.csr"
    openssl x509 -req -in "$tmp/$1.csr" -CA "$out/ca.pem" -CAkey "$out/ca.key" -set_serial "$(serial)" \
        -days "$days" -extfile "$tmp/openssl.cnf" -extensions "$3" -out "$tmp/$1.pem" 2>/dev/null
    openssl verify -CAfile "$out/ca.pem" "$tmp/$1.pem" >/dev/null
    mv -f "$tmp/$1.key" "$out/$1.key"
    mv -f "$tmp/$1.pem" "$out/$1.pem"
    chmod 644 "$out/$1.pem"
    echo "made $out/$1.pem + $1.key (CN $2${4:+, $4})"
}
chmod 644 "$out/ca.pem"
leaf "$server" "$server" server_ext "subjectAltName $san_list"
for cn in "${clients[@]}"; do
    leaf "$cn" "$cn" client_ext
done

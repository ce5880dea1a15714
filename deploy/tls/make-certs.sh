#!/usr/bin/env bash
# Certificates for octotwin's mutual-TLS deployment: one certificate authority for the cell
# and one key + certificate per role, signed by it (ECDSA P-256, openssl).
#
#   deploy/tls/make-certs.sh OUT ROLE[=HOST,...] ...
#   e.g. deploy/tls/make-certs.sh pki twin=robot-pc controller=ctrl-pc viewer=ops-pc optimizer operator
#
# Writes OUT/ca/{ca.pem,ca-key.pem} (made once, reused when it exists; keep ca-key.pem off
# the cell's hosts) and OUT/ROLE/{ca.pem,node.pem,node-key.pem} per role named (a new key
# each time: re-running for a role re-keys it): copy OUT/ROLE to that role's host as
# ./certs/. The certificate's common name is the role, which the ACLs grant by. HOSTs (DNS
# names or IPv4/IPv6 addresses) are what the others connect to: they go into the
# subjectAltName and are verified on connect; roles that only connect need none.
set -euo pipefail
[ $# -ge 2 ] || { sed -n '2,13p' "$0" >&2; exit 2; }
out=$1; shift
days=${OCTOTWIN_CERT_DAYS:-825}
mkdir -p "$out/ca"
# Work inside OUT so that the finished files arrive by rename (same file system).
tmp=$(mktemp -d "$out/.make-certs.XXXXXX"); trap 'rm -rf "$tmp"' EXIT

# Runs openssl quietly; shows its messages only when it fails.
ossl() {
  local log
  if ! log=$(openssl "$@" 2>&1); then echo "openssl $1 failed: $log" >&2; exit 1; fi
}

if [ ! -f "$out/ca/ca.pem" ]; then
  ossl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -days 3650 \
    -subj "/CN=octotwin cell CA" -keyout "$tmp/ca-key.pem" -out "$tmp/ca.pem" \
    -addext "basicConstraints=critical,CA:TRUE" \
    -addext "keyUsage=critical,keyCertSign,cRLSign"
  chmod 600 "$tmp/ca-key.pem"
  mv "$tmp/ca-key.pem" "$out/ca/ca-key.pem"; mv "$tmp/ca.pem" "$out/ca/ca.pem"
fi
[ -f "$out/ca/ca-key.pem" ] || { echo "$out/ca/ca-key.pem is missing: cannot sign" >&2; exit 1; }
for spec in "$@"; do
  role=${spec%%=*}
  hosts=""; [ "$spec" != "$role" ] && hosts=${spec#*=}
  case $role in ''|*[!a-z0-9_-]*) echo "bad role name: '$role'" >&2; exit 2;; esac
  san=""
  IFS=, read -ra names <<<"$hosts"
  for h in "${names[@]}"; do
    if [[ $h =~ ^[0-9]+\.[0-9]+\.[0-9]+\.[0-9]+$ || $h == *:* ]]; then kind=IP
    elif [[ $h =~ ^[A-Za-z0-9]([A-Za-z0-9.-]*[A-Za-z0-9])?$ ]]; then kind=DNS
    else echo "bad host for $role: '$h'" >&2; exit 2; fi
    san+="${san:+,}$kind:$h"
  done
  {
    echo "basicConstraints=critical,CA:FALSE"
    echo "keyUsage=critical,digitalSignature"
    echo "extendedKeyUsage=serverAuth,clientAuth"
    [ -z "$san" ] || echo "subjectAltName=$san"
  } >"$tmp/ext"
  new="$tmp/$role"; mkdir "$new"
  ossl req -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -subj "/CN=$role" \
    -keyout "$new/node-key.pem" -out "$tmp/node.csr"
  ossl x509 -req -in "$tmp/node.csr" -CA "$out/ca/ca.pem" -CAkey "$out/ca/ca-key.pem" \
    -set_serial "0x$(openssl rand -hex 16)" -days "$days" -extfile "$tmp/ext" \
    -out "$new/node.pem"
  chmod 600 "$new/node-key.pem"
  cp "$out/ca/ca.pem" "$new/ca.pem"
  # The role's folder is swapped whole, once everything in it was made: never a new key
  # beside an old certificate.
  [ ! -e "$out/$role" ] || mv "$out/$role" "$tmp/$role.old"
  mv "$new" "$out/$role"
  echo "$out/$role: CN=$role${hosts:+ for $hosts}"
done

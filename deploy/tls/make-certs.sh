#!/usr/bin/env bash
# Certificates for octotwin's mutual-TLS deployment: one certificate authority for the cell
# and one key + certificate per role, signed by it (ECDSA P-256, openssl).
#
#   deploy/tls/make-certs.sh OUT ROLE[=HOST,...] ...
#   e.g. deploy/tls/make-certs.sh certs twin=10.0.0.1 controller=10.0.0.2 optimizer viewer operator
#
# Writes OUT/ca/{ca.pem,ca-key.pem} (made once, reused when it exists; keep ca-key.pem off
# the cell's hosts) and OUT/ROLE/{ca.pem,node.pem,node-key.pem} per role: copy OUT/ROLE to
# that role's host as ./certs/. The certificate's common name is the role, which the ACLs in
# twin.json5 and controller.json5 grant by. HOSTs are the names or addresses the others
# connect to (subjectAltName, verified on connect); roles that only connect need none.
set -euo pipefail
[ $# -ge 2 ] || { sed -n '2,11p' "$0" >&2; exit 2; }
out=$1; shift
days=${OCTOTWIN_CERT_DAYS:-825}
mkdir -p "$out/ca"
if [ ! -f "$out/ca/ca.pem" ]; then
  openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -days 3650 \
    -subj "/CN=octotwin cell CA" -keyout "$out/ca/ca-key.pem" -out "$out/ca/ca.pem" \
    -addext "basicConstraints=critical,CA:TRUE" \
    -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null
  chmod 600 "$out/ca/ca-key.pem"
fi
for spec in "$@"; do
  role=${spec%%=*}
  hosts=""; [ "$spec" != "$role" ] && hosts=${spec#*=}
  case $role in ''|*[!a-z0-9_-]*) echo "bad role name: '$role'" >&2; exit 2;; esac
  dir="$out/$role"; mkdir -p "$dir"
  ext=$(mktemp); trap 'rm -f "$ext"' EXIT
  {
    echo "basicConstraints=critical,CA:FALSE"
    echo "keyUsage=critical,digitalSignature"
    echo "extendedKeyUsage=serverAuth,clientAuth"
    san=""
    IFS=, read -ra names <<<"$hosts"
    for h in "${names[@]}"; do
      if [[ $h =~ ^[0-9.]+$ || $h == *:* ]]; then san+="${san:+,}IP:$h"; else san+="${san:+,}DNS:$h"; fi
    done
    [ -n "$san" ] && echo "subjectAltName=$san"
  } >"$ext"
  openssl req -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -subj "/CN=$role" \
    -keyout "$dir/node-key.pem" -out "$dir/node.csr" 2>/dev/null
  openssl x509 -req -in "$dir/node.csr" -CA "$out/ca/ca.pem" -CAkey "$out/ca/ca-key.pem" \
    -set_serial "0x$(openssl rand -hex 16)" -days "$days" -extfile "$ext" \
    -out "$dir/node.pem" 2>/dev/null
  rm -f "$dir/node.csr" "$ext"
  chmod 600 "$dir/node-key.pem"
  cp "$out/ca/ca.pem" "$dir/ca.pem"
  echo "$dir: CN=$role${hosts:+ for $hosts}"
done

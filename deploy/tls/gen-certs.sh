#!/usr/bin/env bash
# Generates the deployment's certificates for mutual TLS with openssl:
#   a CA, the router's certificate (valid for localhost, 127.0.0.1 and every address given),
#   and one client certificate per identity: plant-sim, controller, observer, supervisor
#   (the common name is what deploy/zenoh/acl/router.json5 grants rights to).
# Usage: deploy/tls/gen-certs.sh OUT_DIR [ROUTER_ADDRESS_OR_NAME ...]
# Private keys are written with mode 600 into OUT_DIR and must never be committed
# (deploy/certs/ is in .gitignore). Copy ca.pem plus each machine's own key and certificate.
set -euo pipefail

if [ $# -lt 1 ]; then
  echo "usage: $0 OUT_DIR [ROUTER_ADDRESS_OR_NAME ...]" >&2
  exit 2
fi
out=$1
shift
days=${CERT_DAYS:-825}
mkdir -p "$out"
umask 077

san="DNS:localhost,IP:127.0.0.1"
for name in "$@"; do
  if [[ $name =~ ^[0-9.]+$ || $name == *:* ]]; then
    san="$san,IP:$name"
  else
    san="$san,DNS:$name"
  fi
done

key() { openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null; }

key "$out/ca.key"
openssl req -x509 -new -key "$out/ca.key" -sha256 -days "$days" -subj "/CN=pantograph-ca" \
  -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" \
  -out "$out/ca.pem"

issue() {
  local name=$1 alt=$2 usage=$3
  key "$out/$name.key"
  openssl req -new -key "$out/$name.key" -subj "/CN=$name" -out "$out/$name.csr"
  printf 'basicConstraints=critical,CA:FALSE\nkeyUsage=critical,digitalSignature\nextendedKeyUsage=%s\nsubjectAltName=%s\n' \
    "$usage" "$alt" >"$out/$name.ext"
  openssl x509 -req -in "$out/$name.csr" -CA "$out/ca.pem" -CAkey "$out/ca.key" -CAcreateserial \
    -sha256 -days "$days" -extfile "$out/$name.ext" -out "$out/$name.pem" 2>/dev/null
  rm -f "$out/$name.csr" "$out/$name.ext"
}

issue router "$san" "serverAuth,clientAuth"
for name in plant-sim controller observer supervisor agent; do
  issue "$name" "DNS:$name" "clientAuth"
done
rm -f "$out/ca.srl"
chmod 644 "$out"/*.pem
echo "certificates in $out: ca.pem, router.{pem,key} ($san), plant-sim, controller, observer, supervisor, agent"

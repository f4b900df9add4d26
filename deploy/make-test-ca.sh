#!/usr/bin/env bash
# Make a throw-away certificate authority and the certificates that
# deploy/zenoh/router-mtls.json5 and its client configs expect, in DIR:
#
#   ca.pem             the test CA (give it to every router and client)
#   router.pem/.key    the router's certificate: CN pepper-router, with subject
#                      alternative names localhost and 127.0.0.1, plus the names
#                      in $ROUTER_SANS (e.g. ROUTER_SANS="DNS:zenoh-router,IP:192.0.2.10")
#                      since clients check the router's name against them
#   pepper-service.pem/.key         CN pepper-service   (the dialogue service)
#   pepper-bridge-<robot>.pem/.key  CN pepper-bridge-r1 (one per robot id given)
#   pepper-watch.pem/.key           CN pepper-watch     (a read-only watcher)
#
# usage: deploy/make-test-ca.sh DIR [ROBOT_ID ...]     (default robot ids: r1)
#
# THIS IS A TEST CA. Its key sits unencrypted next to the certificates it
# signed, and anyone holding ca.key can mint a "pepper-service" certificate
# that the router will obey. For a robot in use, have certificates issued by
# a CA you keep offline (or at least move ca.key off the machine and delete
# it), and keep each .key readable only by the process that uses it.
#
# Why these extensions: zenoh's TLS is rustls/webpki, which accepts only
# X.509 v3 certificates, wants the CA marked CA:TRUE with keyCertSign, refuses
# a CA certificate used as a leaf, checks the router's name against its
# subjectAltName (the CN is not looked at for that), and checks
# extendedKeyUsage: serverAuth for the router, clientAuth for clients.
set -euo pipefail

usage() { sed -n '2,/^set -euo/p' "$0" | sed '$d; s/^# \{0,1\}//'; }
if [[ "${1:-}" == -h || "${1:-}" == --help ]]; then usage; exit 0; fi
if [[ $# -lt 1 ]]; then usage >&2; exit 2; fi
command -v openssl >/dev/null || { echo "make-test-ca.sh: openssl is not installed" >&2; exit 1; }

dir=$1
shift
robots=("$@")
[[ ${#robots[@]} -gt 0 ]] || robots=(r1)
days=${DAYS:-365}
router_sans="DNS:localhost,IP:127.0.0.1${ROUTER_SANS:+,$ROUTER_SANS}"

mkdir -p "$dir"
umask 077
cd "$dir"

key() {  # an ECDSA P-256 key in PKCS#8 PEM, which rustls reads
    openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null
}

if [[ ! -f ca.key ]]; then
    key ca.key
    openssl req -x509 -new -key ca.key -sha256 -days "$days" -subj "/O=pepper-pomdp test/CN=pepper-pomdp test CA" \
        -addext "basicConstraints=critical,CA:TRUE,pathlen:0" \
        -addext "keyUsage=critical,keyCertSign,cRLSign" \
        -addext "subjectKeyIdentifier=hash" \
        -out ca.pem
fi

leaf() {  # leaf NAME CN EKU SAN
    local name=$1 cn=$2 eku=$3 san=$4 ext
    ext=$(mktemp)
    cat >"$ext" <<EXT
basicConstraints=critical,CA:FALSE
keyUsage=critical,digitalSignature
extendedKeyUsage=$eku
subjectAltName=$san
subjectKeyIdentifier=hash
authorityKeyIdentifier=keyid,issuer
EXT
    key "$name.key"
    openssl req -new -key "$name.key" -subj "/O=pepper-pomdp test/CN=$cn" -out "$name.csr"
    openssl x509 -req -in "$name.csr" -CA ca.pem -CAkey ca.key -CAcreateserial -sha256 -days "$days" \
        -extfile "$ext" -out "$name.pem" 2>/dev/null
    rm -f "$name.csr" "$ext"
    openssl verify -CAfile ca.pem "$name.pem" >/dev/null
}

leaf router pepper-router serverAuth "$router_sans"
leaf pepper-service pepper-service clientAuth "DNS:pepper-service"
leaf pepper-watch pepper-watch clientAuth "DNS:pepper-watch"
for robot in "${robots[@]}"; do
    [[ $robot =~ ^[A-Za-z0-9_-]+$ ]] || { echo "make-test-ca.sh: bad robot id '$robot'" >&2; exit 1; }
    leaf "pepper-bridge-$robot" "pepper-bridge-$robot" clientAuth "DNS:pepper-bridge-$robot"
done
chmod 644 ./*.pem
echo "test CA and certificates in $(pwd):" >&2
ls -1 ./*.pem ./*.key >&2

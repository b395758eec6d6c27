#!/usr/bin/env bash
# Make a throwaway CA and certificates for Zenoh mTLS tests and bench setups.
#
#   scripts/make_test_ca.sh DIR [VEHICLE_HOST]
#
# Writes into DIR: ca.pem/ca.key, vehicle.pem/vehicle.key (serverAuth+clientAuth, SAN
# DNS:localhost, IP:127.0.0.1 and VEHICLE_HOST if given), and client certificates
# operator.pem/.key and viewer.pem/.key (CN operator / viewer, clientAuth EKU, which mTLS
# needs). EC P-256 keys, 30 days. For test benches only: a real vehicle needs a real PKI with
# protected keys, rotation and revocation.
set -euo pipefail

dir=${1:?usage: make_test_ca.sh DIR [VEHICLE_HOST]}
host=${2:-}
mkdir -p "$dir"
cd "$dir"
umask 077

key() { openssl ecparam -name prime256v1 -genkey -noout -out "$1.key"; }

key ca
openssl req -x509 -new -key ca.key -sha256 -days 30 -subj "/CN=usm-autonomy test CA" \
  -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" \
  -out ca.pem

san="DNS:localhost,IP:127.0.0.1"
if [[ -n "$host" ]]; then
  if [[ "$host" =~ ^[0-9.]+$ ]]; then san="$san,IP:$host"; else san="$san,DNS:$host"; fi
fi

sign() {  # name cn eku san
  local name=$1 cn=$2 eku=$3 alt=${4:-}
  key "$name"
  openssl req -new -key "$name.key" -subj "/CN=$cn" -out "$name.csr"
  {
    echo "basicConstraints=CA:FALSE"
    echo "keyUsage=critical,digitalSignature,keyEncipherment"
    echo "extendedKeyUsage=$eku"
    [[ -n "$alt" ]] && echo "subjectAltName=$alt"
  } > "$name.ext"
  openssl x509 -req -in "$name.csr" -CA ca.pem -CAkey ca.key -CAcreateserial -days 30 \
    -sha256 -extfile "$name.ext" -out "$name.pem" 2>/dev/null
  rm -f "$name.csr" "$name.ext"
}

sign vehicle vehicle "serverAuth,clientAuth" "$san"
sign operator operator "clientAuth"
sign viewer viewer "clientAuth"
rm -f ca.srl
chmod 644 ./*.pem
echo "wrote CA and certificates to $dir"

#!/usr/bin/env bash
# Certificates for the fleet bus over TLS: a certificate authority and one key + certificate
# per name given (the name is the certificate's common name, which the access-control rules
# match). Usage: make-certs.sh DIR [NAME ...]   (default names: plumefleet-gcs plumefleet-viewer)
# The addresses a certificate is valid for are the SAN list below: add your hosts' addresses
# (SAN=IP:10.0.0.5,DNS:gcs.example make-certs.sh ...) before using it across machines.
set -euo pipefail
dir="${1:?usage: make-certs.sh DIR [NAME ...]}"
shift
names=("$@")
[[ ${#names[@]} -gt 0 ]] || names=(plumefleet-gcs plumefleet-viewer)
san="${SAN:-IP:127.0.0.1,DNS:localhost}"
mkdir -p "$dir"
cd "$dir"
umask 077  # private keys readable by their owner only
curve=(-newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes)
if [[ ! -f ca.pem ]]; then
    openssl req -x509 "${curve[@]}" -keyout ca.key -out ca.pem -days 365 \
        -subj "/CN=plumefleet fleet CA" 2>/dev/null
fi
for name in "${names[@]}"; do
    openssl req "${curve[@]}" -keyout "$name.key" -out "$name.csr" -subj "/CN=$name" 2>/dev/null
    printf 'subjectAltName=%s\nbasicConstraints=CA:FALSE\nextendedKeyUsage=serverAuth,clientAuth\n' \
        "$san" > "$name.ext"
    openssl x509 -req -in "$name.csr" -CA ca.pem -CAkey ca.key -CAcreateserial \
        -out "$name.pem" -days 365 -extfile "$name.ext" 2>/dev/null
    rm -f "$name.csr" "$name.ext"
    echo "$dir/$name.pem, $dir/$name.key"
done

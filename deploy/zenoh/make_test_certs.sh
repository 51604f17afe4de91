#!/bin/sh
# Make a throw-away CA and certificates for the mTLS variant (robot-mtls.json5 and friends):
#   make_test_certs.sh OUT_DIR
# writes OUT_DIR/{ca,robot,operator,viewer}.{pem,key}. The certificate's common name (CN) is the
# identity the robot's access control matches (cert_common_names). For TESTS and a first try only:
# on a real robot, issue certificates from your own CA and keep the keys off the repository.
set -eu
out=${1:?usage: make_test_certs.sh OUT_DIR}
mkdir -p "$out"
cd "$out"
days=7
openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -days $days \
  -subj "/CN=intentbot-test-ca" -keyout ca.key -out ca.pem \
  -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null
for who in robot operator viewer; do
  openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -subj "/CN=$who" \
    -keyout "$who.key" -out "$who.csr" 2>/dev/null
  printf '%s\n' "basicConstraints=CA:FALSE" "keyUsage=critical,digitalSignature" \
    "extendedKeyUsage=serverAuth,clientAuth" "subjectAltName=DNS:localhost,IP:127.0.0.1" > "$who.ext"
  openssl x509 -req -in "$who.csr" -CA ca.pem -CAkey ca.key -CAcreateserial -days $days \
    -extfile "$who.ext" -out "$who.pem" 2>/dev/null
  rm -f "$who.csr" "$who.ext"
done
chmod 600 ./*.key
echo "certificates in $out"

#!/bin/sh
# Make a throwaway certificate authority and one certificate per identity for Zenoh TLS (mTLS).
#   sh mission/zenoh/make-certs.sh DIR [NAME[:server|:client]...]   (default: companion operator viewer)
# Writes DIR/ca.pem, DIR/ca.key and DIR/NAME.pem, DIR/NAME.key for each NAME, the certificate's
# common name being NAME (the identity Zenoh's access control matches, `cert_common_names`).
# Two profiles: a server certificate (extendedKeyUsage serverAuth, valid for 127.0.0.1 and
# localhost: the companion's listening address must match it) for the side that listens, and a
# client certificate (clientAuth only, no address) for every tool that connects, so a stolen
# operator key cannot pose as the companion. `companion` is a server unless told otherwise; every
# other NAME a client. Files are owner-only (umask 077). Needs the openssl command (1.1.1 or later).
# For a lab: keep ca.key offline; for a real deployment use your organisation's CA.
set -eu
dir=${1:?usage: make-certs.sh DIR [NAME...]}
shift
[ "$#" -gt 0 ] || set -- companion operator viewer
days=${LQGO_CERT_DAYS:-365}
mkdir -p "$dir"
umask 077
if [ ! -f "$dir/ca.pem" ]; then
    openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -days "$days" \
        -keyout "$dir/ca.key" -out "$dir/ca.pem" -subj "/CN=lqgo-zenoh-ca" \
        -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null
fi
server="$dir/.server.cnf" client="$dir/.client.cnf"
printf '%s\n' "basicConstraints=critical,CA:FALSE" "keyUsage=critical,digitalSignature,keyEncipherment" \
    "extendedKeyUsage=serverAuth" "subjectAltName=DNS:localhost,IP:127.0.0.1" > "$server"
printf '%s\n' "basicConstraints=critical,CA:FALSE" "keyUsage=critical,digitalSignature" \
    "extendedKeyUsage=clientAuth" > "$client"
for spec in "$@"; do
    name=${spec%%:*} profile=${spec#*:}
    [ "$profile" != "$spec" ] || { [ "$name" = companion ] && profile=server || profile=client; }
    case $profile in server) ext=$server ;; client) ext=$client ;;
        *) echo "make-certs.sh: $spec: the profile is server or client" >&2; exit 2 ;; esac
    openssl req -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -keyout "$dir/$name.key" \
        -out "$dir/$name.csr" -subj "/CN=$name" 2>/dev/null
    openssl x509 -req -in "$dir/$name.csr" -CA "$dir/ca.pem" -CAkey "$dir/ca.key" -CAcreateserial \
        -days "$days" -out "$dir/$name.pem" -extfile "$ext" 2>/dev/null
    rm -f "$dir/$name.csr"
    echo "$dir/$name.pem (CN=$name, $profile)"
done
rm -f "$server" "$client"

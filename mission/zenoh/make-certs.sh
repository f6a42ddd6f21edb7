#!/bin/sh
# Make a throwaway certificate authority and one certificate per identity for Zenoh TLS (mTLS).
#   sh mission/zenoh/make-certs.sh [--host HOST]... [--vehicles N] DIR [NAME[:server|:client]...]
# Writes DIR/ca.pem, DIR/ca.key (once: a later run reuses the CA) and DIR/NAME.pem, DIR/NAME.key
# for each NAME, the certificate's common name being NAME (the identity Zenoh's access control
# matches, `cert_common_names`). With no NAME and no --vehicles: companion operator viewer.
# --vehicles N adds a fleet's identities: router (a server), vehicle-1 .. vehicle-N, operator and
# viewer (clients: a vehicle's companion connects to the router, fleet-vehicle.json5).
# Two profiles: a server certificate (extendedKeyUsage serverAuth) for the side that listens, and a
# client certificate (clientAuth only, no address) for every side that connects, so a stolen
# operator or vehicle key cannot pose as the companion or the router. A certificate that listens
# is valid for localhost, 127.0.0.1 and every --host (an IP address or a DNS name: the address
# the others connect to, which TLS checks against it); make one per host with its own --host.
# `companion` and `router` are servers, every other NAME a client, unless told.
# Files are owner-only (umask 077). Needs the openssl command (1.1.1 or later).
# For a lab: keep ca.key offline; for a real deployment use your organisation's CA.
set -eu
usage="usage: make-certs.sh [--host HOST]... [--vehicles N] DIR [NAME[:server|:client]...]"
sans="DNS:localhost,IP:127.0.0.1" vehicles=0
while [ "$#" -gt 0 ]; do
    case $1 in
        --host) [ "$#" -ge 2 ] || { echo "$usage" >&2; exit 2; }
            case $2 in
                *[!0-9.]*) case $2 in *:*) sans="$sans,IP:$2" ;; *) sans="$sans,DNS:$2" ;; esac ;;
                *) sans="$sans,IP:$2" ;;
            esac
            shift 2 ;;
        --vehicles) [ "$#" -ge 2 ] || { echo "$usage" >&2; exit 2; }
            case $2 in ''|*[!0-9]*) echo "make-certs.sh: --vehicles takes a count, not $2" >&2; exit 2 ;; esac
            vehicles=$2
            shift 2 ;;
        -*) echo "$usage" >&2; exit 2 ;;
        *) break ;;
    esac
done
dir=${1:?$usage}
shift
if [ "$vehicles" -gt 0 ]; then
    k=$vehicles
    while [ "$k" -ge 1 ]; do set -- "vehicle-$k" "$@"; k=$((k - 1)); done
    set -- router "$@" operator viewer
fi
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
    "extendedKeyUsage=serverAuth" "subjectAltName=$sans" > "$server"
printf '%s\n' "basicConstraints=critical,CA:FALSE" "keyUsage=critical,digitalSignature" \
    "extendedKeyUsage=clientAuth" > "$client"
for spec in "$@"; do
    name=${spec%%:*} profile=${spec#*:}
    if [ "$profile" = "$spec" ]; then
        case $name in companion|router) profile=server ;; *) profile=client ;; esac
    fi
    case $profile in server) ext=$server ;; client) ext=$client ;;
        *) echo "make-certs.sh: $spec: the profile is server or client" >&2; exit 2 ;; esac
    openssl req -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -keyout "$dir/$name.key" \
        -out "$dir/$name.csr" -subj "/CN=$name" 2>/dev/null
    openssl x509 -req -in "$dir/$name.csr" -CA "$dir/ca.pem" -CAkey "$dir/ca.key" -CAcreateserial \
        -days "$days" -out "$dir/$name.pem" -extfile "$ext" 2>/dev/null
    rm -f "$dir/$name.csr"
    case $profile in server) where=", $sans" ;; *) where="" ;; esac
    echo "$dir/$name.pem (CN=$name, $profile$where)"
done
rm -f "$server" "$client"

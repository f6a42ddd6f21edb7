"""Secure by default: what a Zenoh configuration exposes, and whether its uploads are the operator's.

Two checks on the configuration a session is about to open with (docs/zenoh.md, "TLS and access
control"; docs/safety.md):

- :func:`refuse_plain_exposure`: a plain (not ``tls/``, not ``quic/``) endpoint to listen on or
  connect to on a non-loopback address is refused unless the user said ``--insecure``: on a
  network, anyone could upload missions, read everything and forge predictions. Loopback (and
  local sockets) stay allowed, so the one-machine demo works as it is.
- :func:`operator_only_uploads`: whether every upload that can reach this vehicle's mission
  queryable comes from the operator's certificate (or the fleet router's, whose own list admits
  only the operator's): every endpoint TLS with client certificates, the access-control list on
  with ``deny`` by default, and every rule that lets a ``query`` in on ``lqgo/<id>/mission`` given
  only to subjects named by certificate common names ``operator`` or ``router``. The companion
  takes ``take_over_airborne`` only then.

Neither imports Zenoh: they read the configuration as JSON (``zenoh.Config.get_json``).
"""

from __future__ import annotations

import ipaddress
from typing import Any, Callable

OPERATOR_CN = "operator"  # the only identity that may upload missions (and take_over_airborne)
ROUTER_CN = "router"  # the fleet's router: it forwards only what its own list let in
SECURE_PROTOCOLS = ("tls/", "quic/")
LOCAL_PROTOCOLS = ("unixsock-stream/", "unixpipe/")  # never leave the machine
INSECURE_HINT = (
    "use a tls/ endpoint with a TLS + access-control config (mission/zenoh/companion-tls-acl.json5, "
    'fleet-router.json5, fleet-vehicle.json5; docs/zenoh.md, "TLS and access control"), or give '
    "--insecure on a network you trust"
)


def endpoint_host(endpoint: str) -> str:
    """The address of a Zenoh endpoint ``proto/host:port[?metadata][#config]``, without brackets."""
    address = endpoint.split("/", 1)[1] if "/" in endpoint else endpoint
    address = address.split("?", 1)[0].split("#", 1)[0]
    host = address.rsplit(":", 1)[0] if ":" in address else address
    return host.strip("[]")


def is_loopback(endpoint: str) -> bool:
    """Whether ``endpoint`` stays on this machine (a loopback address, localhost, a local socket)."""
    if endpoint.startswith(LOCAL_PROTOCOLS):
        return True
    host = endpoint_host(endpoint)
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:  # a host name: it may resolve anywhere
        return False


def plain_exposed(endpoints: list[str]) -> list[str]:
    """The endpoints that are neither TLS nor QUIC and reach beyond this machine."""
    return [e for e in endpoints if not e.startswith(SECURE_PROTOCOLS) and not is_loopback(e)]


def endpoints_of(config_json: Callable[[str], Any], key: str, mode: str) -> list[str]:
    """The ``listen``/``connect`` endpoints a config holds (Zenoh's defaults are per mode)."""
    value = config_json(f"{key}/endpoints")
    if isinstance(value, dict):  # unset: Zenoh's default for each mode (a peer's: tcp/[::]:0)
        value = value.get(mode) or []
    return [e for e in value or [] if isinstance(e, str)]


def refuse_plain_exposure(config_json: Callable[[str], Any], mode: str, insecure: bool) -> None:
    """Raise ValueError naming the plain endpoints that reach beyond loopback, unless ``insecure``."""
    if insecure:
        return
    for key, verb in (("listen", "listen on"), ("connect", "connect to")):
        exposed = plain_exposed(endpoints_of(config_json, key, mode))
        if exposed:
            raise ValueError(
                f"refusing to {verb} {', '.join(exposed)} without TLS: beyond loopback anyone on the "
                f"network could upload missions, read the flight and forge predictions; {INSECURE_HINT}"
            )


def operator_only_uploads(
    config_json: Callable[[str], Any], mode: str, mission_key: str, intersects: Callable[[str, str], bool]
) -> bool:
    """Whether only the operator's (or the router's) certificate can put a query on ``mission_key``
    in (``intersects(a, b)``: Zenoh's key-expression intersection)."""
    endpoints = endpoints_of(config_json, "listen", mode) + endpoints_of(config_json, "connect", mode)
    if not endpoints or not all(e.startswith(SECURE_PROTOCOLS) for e in endpoints):
        return False
    acl = config_json("access_control") or {}
    if config_json("transport/link/tls/enable_mtls") is not True or not acl.get("enabled"):
        return False
    if acl.get("default_permission") != "deny":
        return False
    subjects = {s.get("id"): s for s in acl.get("subjects") or []}
    letting_in = {
        rule.get("id")
        for rule in acl.get("rules") or []
        if rule.get("permission") == "allow"
        and "ingress" in (rule.get("flows") or ["ingress", "egress"])
        and "query" in (rule.get("messages") or [])
        and any(intersects(k, mission_key) for k in rule.get("key_exprs") or [])
    }
    for policy in acl.get("policies") or []:
        if letting_in.isdisjoint(policy.get("rules") or []):
            continue
        for subject_id in policy.get("subjects") or []:
            names = (subjects.get(subject_id) or {}).get("cert_common_names") or []
            if not names or not set(names) <= {OPERATOR_CN, ROUTER_CN}:
                return False
    return True

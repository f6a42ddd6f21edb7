"""The fleet's Zenoh access-control lists: who may put, declare and query which key (docs/zenoh.md,
"Fleets over TLS").

Identities are certificate common names (Zenoh's ``cert_common_names`` subjects, over mTLS):
``vehicle-<id>`` (one per vehicle), ``router`` (the fleet's router), ``operator`` (uploads
missions) and ``viewer`` (reads). Zenoh's ACL has no variables, so the router's list names every
vehicle: :func:`router_access_control` writes it for vehicles 1..N (the shipped
``mission/zenoh/fleet-router.json5`` is its output for ``SHIPPED_VEHICLES``; a test keeps them
equal). A vehicle's list (:func:`vehicle_access_control`) is the same on every vehicle: a vehicle is
a Zenoh client of the router (in zenoh 1.10 a router did not forward between its peers without
their own links to each other), and takes from the router what the router's list let in.

``python -m mission.fleet_acl --vehicles N`` prints the router's ``access_control`` block (JSON,
which JSON5 reads) for a fleet of N.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

from mission.zenoh_config import key_prefix

OPERATOR_CN = "operator"  # the only identity that may upload missions (and take_over_airborne)
ROUTER_CN = "router"  # the fleet's router: it forwards only what its own list let in
VIEWER_CN = "viewer"
SHIPPED_VEHICLES = 4  # the vehicles mission/zenoh/fleet-router.json5 names

UPLOAD = "lqgo/*/mission"
CURRENT = "lqgo/*/mission/current"
PREDICTIONS = "lqgo/*/prediction"
READ_KEYS = ["lqgo/*/telemetry/**", "lqgo/*/events", CURRENT, PREDICTIONS]  # everybody reads these


def vehicle_cn(vehicle_id: int) -> str:
    """The common name of vehicle ``vehicle_id``'s certificate."""
    return f"vehicle-{vehicle_id}"


def _rule(rule_id: str, flow: str, messages: list[str], keys: list[str]) -> dict[str, Any]:
    return {"id": rule_id, "permission": "allow", "flows": [flow], "messages": messages, "key_exprs": keys}


def _acl(rules: list[dict], subjects: list[dict], policies: list[dict]) -> dict[str, Any]:
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def _readers_rules() -> list[dict[str, Any]]:
    """What a ground station sends in: the operator uploads and reads, a viewer reads."""
    return [
        _rule("operator-in", "ingress", ["query"], [UPLOAD, CURRENT]),
        _rule("read-in", "ingress", ["declare_subscriber"], READ_KEYS),
        _rule("current-in", "ingress", ["query"], [CURRENT]),
    ]


def router_access_control(vehicles: int) -> dict[str, Any]:
    """The router's list for vehicles 1..``vehicles``: vehicle k may put only its own
    ``lqgo/k/prediction``, ``telemetry/**`` and ``events`` and declare (and answer) only its own
    mission queryables; only the operator may query ``lqgo/*/mission`` (and only the operator is
    told that queryable exists); everybody reads. What came in goes out to everybody."""
    if not 1 <= vehicles <= 255:
        raise ValueError(f"a fleet has 1 to 255 vehicles (MAVLink system ids), not {vehicles}")
    rules, subjects, policies = _readers_rules(), [], []
    for k in range(1, vehicles + 1):
        own = key_prefix(k)
        rules.append(
            _rule(
                f"{vehicle_cn(k)}-in",
                "ingress",
                ["put"],
                [f"{own}/prediction", f"{own}/telemetry/**", f"{own}/events"],
            )
        )
        rules.append(
            _rule(
                f"{vehicle_cn(k)}-serve",
                "ingress",
                ["declare_queryable", "reply"],
                [f"{own}/mission", f"{own}/mission/current"],
            )
        )
        subjects.append({"id": vehicle_cn(k), "cert_common_names": [vehicle_cn(k)]})
        policies.append(
            {"rules": [f"{vehicle_cn(k)}-in", f"{vehicle_cn(k)}-serve"], "subjects": [vehicle_cn(k)]}
        )
    rules += [
        _rule("fleet-subscribe-in", "ingress", ["declare_subscriber"], [PREDICTIONS]),
        _rule("upload-out", "egress", ["declare_queryable"], [UPLOAD]),
        _rule("forward-out", "egress", ["put", "declare_subscriber", "query", "reply"], ["lqgo/**"]),
        _rule("current-out", "egress", ["declare_queryable"], [CURRENT]),
    ]
    subjects += [
        {"id": OPERATOR_CN, "cert_common_names": [OPERATOR_CN]},
        {"id": VIEWER_CN, "cert_common_names": [VIEWER_CN]},
        {"id": "anyone"},  # every connected peer (all hold a certificate of the fleet's CA)
    ]
    fleet = [vehicle_cn(k) for k in range(1, vehicles + 1)]
    policies += [
        {"rules": ["fleet-subscribe-in"], "subjects": fleet},
        {"rules": ["operator-in", "read-in", "upload-out"], "subjects": [OPERATOR_CN]},
        {"rules": ["read-in", "current-in"], "subjects": [VIEWER_CN]},
        {"rules": ["forward-out", "current-out"], "subjects": ["anyone"]},
    ]
    return _acl(rules, subjects, policies)


def vehicle_access_control() -> dict[str, Any]:
    """A vehicle's list (the same on every vehicle; it is a Zenoh client, whose only link is to the
    router): from the router, the other vehicles' predictions, the operator's uploads and
    everybody's subscriptions and current-mission queries (the router's list checked who sent
    them); from anything else (a host posing as the router with another certificate of the CA),
    nothing. Out to the router: its own publications, queryables, replies and its subscription to
    the others' predictions."""
    rules = [
        _rule("router-in", "ingress", ["put"], [PREDICTIONS]),
        _rule("operator-in", "ingress", ["query"], [UPLOAD, CURRENT]),
        _rule("read-in", "ingress", ["declare_subscriber"], READ_KEYS),
        _rule("own-out", "egress", ["put", "reply"], ["lqgo/**"]),
        _rule("serve-out", "egress", ["declare_queryable"], [UPLOAD, CURRENT]),
        _rule("subscribe-out", "egress", ["declare_subscriber"], [PREDICTIONS]),
    ]
    subjects = [{"id": ROUTER_CN, "cert_common_names": [ROUTER_CN]}]
    policies = [{"rules": [rule["id"] for rule in rules], "subjects": [ROUTER_CN]}]
    return _acl(rules, subjects, policies)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m mission.fleet_acl",
        description="Print the fleet router's Zenoh access_control block (JSON) for vehicles 1..N: "
        "paste it over the one in mission/zenoh/fleet-router.json5.",
    )
    parser.add_argument(
        "--vehicles", type=int, required=True, metavar="N", help="the fleet's size (ids 1..N)"
    )
    args = parser.parse_args(argv)
    try:
        block = router_access_control(args.vehicles)
    except ValueError as exc:
        parser.error(str(exc))
    print(json.dumps({"access_control": block}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""What a command line needs to know about Zenoh, without importing Zenoh.

Key expressions (all under ``lqgo/<vehicle-id>/``, documented in ``docs/zenoh.md``), the session
settings (:class:`ZenohSettings`, made into a ``zenoh.Config`` only when a session opens), the
flags every lqgo command shares (:func:`add_zenoh_arguments`) and the one error a session that
will not open raises (:class:`ZenohSetupError`). Sessions, publishers and queryables are in
:mod:`mission.zenoh_io`.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

from mission.zenoh_security import operator_only_uploads, refuse_plain_exposure

if TYPE_CHECKING:
    import zenoh

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
DEFAULT_TIMEOUT_S = 5.0  # how long a tool waits for the companion's answer
# the companion's events that mean trouble (docs/zenoh.md): logged as warnings, shown as such
WARNING_EVENTS = frozenset(
    {
        "failsafe",
        "command_failed",
        "mission_queued",
        "vehicle_text",
        "vehicle_reboot",
        "realtime_refused",
        "controller_fault",
        "link_lost",
        "ekf_reset",
        "estimate_contact",
        "estimate_reset",
        "mission_dropped",
    }
)
MAX_MESSAGE_BYTES = 1_100_000  # the transport's limit: a mission's 1 MB and room for Zenoh's headers
Role = Literal["server", "client"]


# ---------------------------------------------------------------------------------------------
# Key expressions


def key_prefix(vehicle_id: int) -> str:
    return f"lqgo/{int(vehicle_id)}"


def mission_key(vehicle_id: int) -> str:
    return f"{key_prefix(vehicle_id)}/mission"


def current_mission_key(vehicle_id: int) -> str:
    return f"{key_prefix(vehicle_id)}/mission/current"


def state_key(vehicle_id: int) -> str:
    return f"{key_prefix(vehicle_id)}/telemetry/state"


def prediction_key(vehicle_id: int) -> str:
    """Where vehicle ``vehicle_id`` shares its prediction every cycle (docs/zenoh.md)."""
    return f"{key_prefix(vehicle_id)}/prediction"


PREDICTIONS_KEY = "lqgo/*/prediction"  # every vehicle's


def events_key(vehicle_id: int) -> str:
    return f"{key_prefix(vehicle_id)}/events"


# ---------------------------------------------------------------------------------------------
# Session settings


@dataclass(frozen=True)
class ZenohSettings:
    """How to open a Zenoh session.

    Without ``config_file``: a peer (``mode``) that listens on ``listen`` and connects to
    ``connect`` only, with multicast scouting off. With ``config_file`` (JSON5, e.g. for TLS and
    access control): the file is the base; ``listen``/``connect``, when non-empty, replace the
    file's endpoints; ``mode`` and scouting apply only where the file does not set them.

    A plain endpoint beyond loopback (to listen on or connect to) is refused unless ``insecure``
    (``--insecure``): :func:`mission.zenoh_security.refuse_plain_exposure`.
    """

    mode: str = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    config_file: str | None = None
    insecure: bool = False

    @classmethod
    def server(cls, endpoint: str = DEFAULT_ENDPOINT) -> "ZenohSettings":
        """The companion's side: listen on ``endpoint``."""
        return cls(listen=(endpoint,))

    @classmethod
    def client(cls, endpoint: str = DEFAULT_ENDPOINT) -> "ZenohSettings":
        """A tool's side: connect to the companion at ``endpoint``."""
        return cls(connect=(endpoint,))

    def to_config(self) -> zenoh.Config:
        """The Zenoh configuration; raises ``zenoh.ZError`` for a config file Zenoh cannot read and
        ValueError for one this project refuses (a plain endpoint beyond loopback, a TLS endpoint
        replaced by a plain one)."""
        config = self._merged()
        refuse_plain_exposure(_reader(config), _mode(config), self.insecure)
        return config

    def operator_only_uploads(self, vehicle_id: int) -> bool:
        """Whether only the operator's certificate (or the fleet router's) can upload to vehicle
        ``vehicle_id`` with these settings (:func:`mission.zenoh_security.operator_only_uploads`)."""
        import zenoh

        config = self._merged()
        return operator_only_uploads(
            _reader(config),
            _mode(config),
            mission_key(vehicle_id),
            lambda a, b: zenoh.KeyExpr(a).intersects(zenoh.KeyExpr(b)),
        )

    def _mode_described(self) -> str:
        """The mode the session opens in: the config file's where it sets one (it wins)."""
        if self.config_file is None:
            return self.mode
        try:
            import zenoh

            return json.loads(zenoh.Config.from_file(self.config_file).get_json("mode")) or self.mode
        except Exception:  # an unreadable file: the session's own error will say why
            return self.mode

    def _merged(self) -> zenoh.Config:
        import zenoh

        config = zenoh.Config.from_file(self.config_file) if self.config_file else zenoh.Config()
        from_file = self.config_file is not None

        def unset(key: str) -> bool:
            return not from_file or json.loads(config.get_json(key)) is None

        if unset("mode"):
            config.insert_json5("mode", json.dumps(self.mode, allow_nan=False))
        if unset("scouting/multicast/enabled"):
            config.insert_json5("scouting/multicast/enabled", "false")
        # a bigger message is refused by the transport before it is buffered whole (Zenoh's default
        # is 1 GiB; a config file may only make it smaller); missions are at most MAX_PAYLOAD_BYTES
        limit_key = "transport/link/rx/max_message_size"
        limit = json.loads(config.get_json(limit_key))
        config.insert_json5(limit_key, str(min(limit or MAX_MESSAGE_BYTES, MAX_MESSAGE_BYTES)))
        for key, endpoints in (("listen/endpoints", self.listen), ("connect/endpoints", self.connect)):
            if from_file and endpoints:
                _keep_tls(key, json.loads(config.get_json(key)) or [], endpoints)
            if endpoints or not from_file:  # an empty listen list keeps Zenoh off tcp/[::]:0
                config.insert_json5(key, json.dumps(list(endpoints), allow_nan=False))
        return config

    def describe(self) -> str:
        parts = [self._mode_described()]
        if self.listen:
            parts.append("listening on " + ", ".join(self.listen))
        if self.connect:
            parts.append("connecting to " + ", ".join(self.connect))
        if self.config_file:
            parts.append(f"config {self.config_file}")
        return ", ".join(parts)


def _reader(config: zenoh.Config) -> Any:
    """``key -> value`` of a Zenoh config (None for an unset key)."""
    return lambda key: json.loads(config.get_json(key))


def _mode(config: zenoh.Config) -> str:
    return json.loads(config.get_json("mode")) or "peer"


def _keep_tls(key: str, configured: list, given: tuple[str, ...]) -> None:
    """``--listen``/``--connect`` replace the config file's endpoints; refuse to replace a TLS one
    by a plain one (a silent downgrade of the file's security)."""
    tls = [e for e in configured if isinstance(e, str) and e.startswith(("tls/", "quic/"))]
    plain = [e for e in given if not e.startswith(("tls/", "quic/"))]
    if tls and plain:
        flag = "--listen" if key.startswith("listen") else "--connect"
        raise ValueError(
            f"{flag} {', '.join(plain)} would replace the config file's TLS endpoint {', '.join(tls)}: "
            "give a tls/ endpoint, or change the file"
        )


class ZenohSetupError(RuntimeError):
    """A Zenoh session that would not open (bad endpoint, port in use, bad config file).

    The message says what went wrong and where: ``cannot open the Zenoh session (<settings>): <reason>``.
    """

    def __init__(self, settings: ZenohSettings, reason: str) -> None:
        self.settings, self.reason = settings, reason
        super().__init__(f"cannot open the Zenoh session ({settings.describe()}): {reason}")


# ---------------------------------------------------------------------------------------------
# Command-line flags


def add_zenoh_arguments(parser: argparse.ArgumentParser, role: Role) -> None:
    """The Zenoh flags every lqgo command shares: ``--zenoh-config``, ``--listen``, ``--connect``,
    ``--insecure``.

    With none of them, a server listens on and a client connects to ``DEFAULT_ENDPOINT``.
    """
    side = "listen on" if role == "server" else "connect to"
    group = parser.add_argument_group(f"Zenoh (default: peer mode, no multicast, {side} {DEFAULT_ENDPOINT})")
    group.add_argument(
        "--zenoh-config", metavar="FILE", help="Zenoh JSON5 config file (e.g. TLS, access control)"
    )
    group.add_argument(
        "--listen",
        metavar="ENDPOINT",
        action="append",
        default=[],
        help=f"endpoint to listen on, e.g. {DEFAULT_ENDPOINT} (repeatable)",
    )
    group.add_argument(
        "--connect",
        metavar="ENDPOINT",
        action="append",
        default=[],
        help=f"endpoint to connect to, e.g. {DEFAULT_ENDPOINT} (repeatable)",
    )
    group.add_argument(
        "--insecure",
        action="store_true",
        help="allow a plain (not tls/) endpoint beyond loopback: anyone on that network can upload "
        "missions and forge predictions (docs/safety.md)",
    )
    parser.set_defaults(zenoh_role=role)


def settings_from_args(args: argparse.Namespace) -> ZenohSettings:
    """Settings from :func:`add_zenoh_arguments` flags; the default endpoint only without a config file."""
    listen, connect = tuple(args.listen), tuple(args.connect)
    if not (args.zenoh_config or listen or connect):
        return ZenohSettings.server() if args.zenoh_role == "server" else ZenohSettings.client()
    return ZenohSettings(
        listen=listen, connect=connect, config_file=args.zenoh_config, insecure=args.insecure
    )

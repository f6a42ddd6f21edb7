"""Secure by default (mission/zenoh_security.py): a plain Zenoh endpoint beyond loopback is refused
unless --insecure, with the fix in the message; loopback stays open for the one-machine demo; and
whether a session's uploads can only be the operator's (take_over_airborne), read from its config."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from companion.cli import main
from companion.tools.harness import free_port
from mission.zenoh_config import ZenohSettings, ZenohSetupError
from mission.zenoh_io import open_session

ZENOH = Path(__file__).resolve().parents[1] / "mission" / "zenoh"


@pytest.mark.parametrize(
    "endpoint",
    ["tcp/0.0.0.0:7448", "tcp/[::]:7447", "udp/10.0.0.1:7447", "tcp/gs.lab:7447", "ws/192.168.1.2:80"],
)
@pytest.mark.parametrize("side", ["listen", "connect"])
def test_a_plain_endpoint_beyond_loopback_is_refused_with_the_fix(endpoint, side):
    settings = ZenohSettings(**{side: (endpoint,)})
    with pytest.raises(ZenohSetupError) as refused:
        open_session(settings)
    message = str(refused.value)
    assert f"refusing to {side} {'on' if side == 'listen' else 'to'} {endpoint} without TLS" in message
    assert "--insecure" in message and "tls/" in message


@pytest.mark.parametrize(
    "endpoint",
    [
        "tcp/127.0.0.1:7447",
        "tcp/[::1]:7447",
        "tcp/localhost:7447",
        "tls/0.0.0.0:7447",
        "unixsock-stream//tmp/z",
    ],
)
def test_loopback_and_tls_endpoints_pass_the_check(endpoint):
    ZenohSettings(listen=(endpoint,)).to_config()  # no error (TLS without certificates fails later, in Zenoh)


def test_a_config_file_silent_on_listen_is_zenohs_every_interface_and_refused(tmp_path):
    file = tmp_path / "silent.json5"
    file.write_text('{mode: "peer"}')
    with pytest.raises(ValueError, match=r"refusing to listen on tcp/\[::\]:0 without TLS"):
        ZenohSettings(config_file=str(file)).to_config()


def test_insecure_opens_a_plain_listener_beyond_loopback():
    session = open_session(
        ZenohSettings(listen=(f"tcp/0.0.0.0:{free_port(socket.SOCK_STREAM)}",), insecure=True)
    )
    session.close()


@pytest.mark.slow
def test_the_tools_and_the_companion_refuse_and_say_how(capsys):
    assert main(["mission", "show", "--connect", "tcp/10.1.2.3:7447", "--timeout", "0.5"]) != 0
    assert "refusing to connect to tcp/10.1.2.3:7447 without TLS" in capsys.readouterr().err
    port = free_port(socket.SOCK_STREAM)
    cmd = [
        sys.executable,
        "-m",
        "companion.cli",
        "companion",
        "--world-from-mission",
        "--listen",
        f"tcp/0.0.0.0:{port}",
    ]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2  # EXIT_CANNOT_START
    assert (
        f"companion: cannot start: cannot open the Zenoh session (peer, listening on tcp/0.0.0.0:{port})"
        in done.stderr
    )
    assert "--insecure" in done.stderr


def _variant(tmp_path: Path, base: str, **changes: object) -> str:
    """The shipped config ``base`` with some keys (``a/b/c``) replaced, as a new file."""
    import zenoh

    config = zenoh.Config.from_file(str(ZENOH / base))
    for key, value in changes.items():
        config.insert_json5(key.replace("__", "/"), json.dumps(value))
    path = tmp_path / f"{base}-{len(list(tmp_path.iterdir()))}.json5"
    path.write_text(str(config))
    return str(path)


def test_only_the_shipped_tls_and_acl_configs_make_uploads_the_operators(tmp_path):
    assert ZenohSettings(config_file=str(ZENOH / "companion-tls-acl.json5")).operator_only_uploads(1)
    assert ZenohSettings(config_file=str(ZENOH / "fleet-vehicle.json5")).operator_only_uploads(3)
    assert not ZenohSettings.server().operator_only_uploads(1)  # plain loopback: anyone on the machine
    acl_off = _variant(tmp_path, "companion-tls-acl.json5", access_control__enabled=False)
    no_mtls = _variant(tmp_path, "companion-tls-acl.json5", transport__link__tls__enable_mtls=False)
    allow = _variant(tmp_path, "companion-tls-acl.json5", access_control__default_permission="allow")
    for file in (acl_off, no_mtls, allow):
        assert not ZenohSettings(config_file=file).operator_only_uploads(1), file


def test_an_acl_that_lets_a_viewer_upload_is_not_the_operators(tmp_path):
    import zenoh

    config = zenoh.Config.from_file(str(ZENOH / "companion-tls-acl.json5"))
    acl = json.loads(config.get_json("access_control"))
    acl["subjects"].append({"id": "viewer", "cert_common_names": ["viewer"]})
    acl["policies"].append({"rules": ["upload-in"], "subjects": ["viewer"]})
    config.insert_json5("access_control", json.dumps(acl))
    path = tmp_path / "viewer-uploads.json5"
    path.write_text(str(config))
    assert not ZenohSettings(config_file=str(path)).operator_only_uploads(1)

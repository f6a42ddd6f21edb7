"""The companion's own parameters on the MAVLink parameter protocol (companion.mavlink.params;
docs/wire-protocol.md): a ground station's PARAM_REQUEST_LIST, PARAM_REQUEST_READ and PARAM_SET,
as the autopilot routes them to the companion's component, answered over real UDP by the link."""

from __future__ import annotations

import socket
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from companion.link import LinkConfig, VehicleLink
from companion.mavlink.ids import (
    AUTOPILOT_COMPONENT_ID,
    COMPANION_COMPONENT_ID,
    COMPANION_SYSTEM_ID,
    GCS_COMPONENT_ID,
    GCS_SYSTEM_ID,
)
from companion.mavlink.params import AIRFRAMES, NO_MISSION_P_BAR, CompanionParams, airframe_index
from companion.models.airframe import shipped_airframes

GCS = mavlink2.MAVLink(None, srcSystem=GCS_SYSTEM_ID, srcComponent=GCS_COMPONENT_ID)
NAMES = ["LQGO_AIRFRAME", "LQGO_ESTIMATE", "LQGO_P_BAR", "LQGO_SIGNING", "LQGO_VEHICLE_ID"]


def _params() -> CompanionParams:
    return CompanionParams(airframe="hummingbird", estimate="autopilot", vehicle_id=3, signing=False)


def _decoded(msg: mavlink2.MAVLink_message) -> mavlink2.MAVLink_message:
    """``msg`` as the link receives it: packed by the ground station, parsed back."""
    return mavlink2.MAVLink(None).parse_char(msg.pack(GCS))


def test_every_shipped_airframe_has_its_number_and_the_numbers_never_move():
    assert set(shipped_airframes()) <= set(AIRFRAMES)
    assert AIRFRAMES[:2] == ("paper", "hummingbird")  # the documented numbers (docs/wire-protocol.md)
    assert airframe_index("hummingbird") == 1 and airframe_index("my-quad.toml") == -1


def test_the_list_is_every_parameter_sorted_each_a_real32_with_its_index_and_count():
    replies, refused = _params().answer(_decoded(GCS.param_request_list_encode(COMPANION_SYSTEM_ID, 0)))
    assert not refused and [r.name for r in replies] == NAMES and all(len(n) <= 16 for n in NAMES)
    assert [r.index for r in replies] == list(range(5)) and {r.count for r in replies} == {5}
    assert {r.fields[2] for r in replies} == {mavlink2.MAV_PARAM_TYPE_REAL32}
    values = {r.name: r.value for r in replies}
    assert values == {
        "LQGO_AIRFRAME": 1.0,
        "LQGO_ESTIMATE": 2.0,  # ESTIMATES.index("autopilot")
        "LQGO_P_BAR": NO_MISSION_P_BAR,
        "LQGO_SIGNING": 0.0,
        "LQGO_VEHICLE_ID": 3.0,
    }


def test_a_read_by_name_or_index_answers_that_one_and_a_set_is_refused_with_the_value_kept():
    params = _params()
    params.show_p_bar(0.03)
    by_name, _ = params.answer(_decoded(GCS.param_request_read_encode(1, 191, b"LQGO_P_BAR", -1)))
    by_index, _ = params.answer(_decoded(GCS.param_request_read_encode(1, 191, b"", 4)))
    assert [(r.name, r.value) for r in by_name] == [("LQGO_P_BAR", pytest.approx(0.03))]
    assert [(r.name, r.value) for r in by_index] == [("LQGO_VEHICLE_ID", 3.0)]
    set_msg = GCS.param_set_encode(1, 191, b"LQGO_P_BAR", 0.5, mavlink2.MAV_PARAM_TYPE_REAL32)
    kept, refused = params.answer(_decoded(set_msg))
    assert refused and [(r.name, r.value) for r in kept] == [("LQGO_P_BAR", pytest.approx(0.03))]


def test_requests_for_the_autopilot_or_unknown_names_are_not_the_companions_to_answer():
    params = _params()
    assert params.answer(_decoded(GCS.param_request_list_encode(1, AUTOPILOT_COMPONENT_ID))) is None
    assert params.answer(_decoded(GCS.param_request_list_encode(2, 191))) is None  # another system
    set_all = GCS.param_set_encode(1, 0, b"LQGO_P_BAR", 0.5, mavlink2.MAV_PARAM_TYPE_REAL32)
    assert params.answer(_decoded(set_all)) is None  # a broadcast set is for whoever has the name
    assert params.answer(_decoded(GCS.param_request_read_encode(1, 191, b"MOT_THST_HOVER", -1))) == (
        [],
        False,
    )
    assert params.answer(_decoded(GCS.heartbeat_encode(6, 8, 0, 0, 4))) is None


def _frames(sock: socket.socket, seconds: float) -> list[mavlink2.MAVLink_message]:
    parser, got, deadline = mavlink2.MAVLink(None), [], time.monotonic() + seconds
    parser.robust_parsing = True
    while time.monotonic() < deadline:
        try:
            data, _ = sock.recvfrom(65535)
        except TimeoutError:
            continue
        got += [m for m in parser.parse_buffer(data) or [] if not isinstance(m, mavlink2.MAVLink_bad_data)]
    return got


@pytest.mark.slow
def test_the_link_answers_a_ground_stations_requests_routed_to_it_over_udp():
    """The autopilot's socket stands in for its router: the ground station's frames (system 255)
    come from the vehicle's address, as ArduPilot forwards them to the companion's link."""
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", 0))
    vehicle.settimeout(0.1)
    config = LinkConfig(vehicle_port=vehicle.getsockname()[1], airframe="paper", estimate="camera")
    with VehicleLink(config) as link:
        link.poll(0.0)  # its first HEARTBEAT: the vehicle learns the companion's address
        _, companion = vehicle.recvfrom(65535)
        vehicle.sendto(GCS.param_request_list_encode(1, 191).pack(GCS), companion)
        vehicle.sendto(GCS.param_set_encode(1, 191, b"LQGO_AIRFRAME", 1.0, 9).pack(GCS), companion)
        for _ in range(20):
            link.poll(0.05)
        frames = _frames(vehicle, 0.3)
        answers = [m for m in frames if m.get_type() == "PARAM_VALUE"]
        counters = link.counters
    assert [(m.get_srcSystem(), m.get_srcComponent()) for m in answers] == [(1, COMPANION_COMPONENT_ID)] * 6
    assert [m.param_id for m in answers[:5]] == NAMES and answers[5].param_id == "LQGO_AIRFRAME"
    assert answers[0].param_value == 0.0 and answers[5].param_value == 0.0  # paper, kept
    assert (counters.param_requests, counters.param_refused) == (2, 1)
    assert counters.ignored == 0  # answered, not dropped as another system's
    told = [m.text for m in frames if m.get_type() == "STATUSTEXT"]
    assert told == ["lqgo: LQGO_AIRFRAME is read-only"]  # why the ground station's set did not take

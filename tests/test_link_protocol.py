"""Protocol v1: the committed schema and docs are the models', and the codec rejects bad lines."""

from __future__ import annotations

import json

import pytest

from actsense.engine.wire import protocol as P
from actsense.engine.wire.protocol_doc import _examples, protocol_markdown
from conftest import ROOT


def test_committed_protocol_schema_is_fresh():
    committed = json.loads((ROOT / "schemas" / "probe-protocol.schema.json").read_text())
    assert committed == P.protocol_schema(), "run `actsense schema` and commit schemas/probe-protocol.schema.json"


def test_committed_protocol_doc_is_fresh():
    assert (ROOT / "docs" / "protocol.md").read_text() == protocol_markdown(), "run `actsense schema`"


def test_every_message_is_documented_with_an_example_and_every_code_listed():
    doc = protocol_markdown()
    for m in P.CLIENT_MESSAGES + P.SERVER_MESSAGES:
        name = m.model_fields["type"].default
        assert f"### `{name}`" in doc
        for field in m.model_fields:
            assert f"| `{field}` |" in doc, (name, field)
    for code in list(P.ERROR_CODES) + list(P.REJECT_CODES):
        assert f"| `{code}` |" in doc
    assert "## ROS 2" in doc and "stateDiagram" in doc and "## A worked transcript" in doc


@pytest.mark.parametrize("name", sorted(_examples()))
def test_examples_round_trip_exactly(name):
    msg = _examples()[name]
    back = P.decode(P.encode(msg))
    assert back == msg


def test_floats_round_trip_bit_exactly():
    xs = (0.1 + 0.2, 1 / 3, 2.0**-40)
    r = P.Result(id="a", outcome="no_contact", stop_position=xs, travelled=1e-17, duration_s=12345.678901234567)
    back = P.decode(P.encode(r), "client")
    assert back.stop_position == xs and back.duration_s == 12345.678901234567


@pytest.mark.parametrize(
    "line, code",
    [
        (b"not json at all", "BAD_MESSAGE"),
        (b"[1, 2]", "BAD_MESSAGE"),
        (b'{"type": "ping", "seq": 1}', "BAD_MESSAGE"),  # no v
        (b'{"type": "ping", "v": 2, "seq": 1}', "VERSION_MISMATCH"),
        (b'{"type": "ping", "v": 1, "seq": 1, "extra": 0}', "BAD_MESSAGE"),
        (b'{"type": "warp", "v": 1}', "BAD_MESSAGE"),
        (
            b'{"type": "guarded_move", "v": 1, "id": "m", "waypoints": [{"p": [0, 0, NaN], "speed": 1},'
            b' {"p": [0, 0, 0], "speed": 1}], "guard": {"force_threshold": 5}}',
            "BAD_MESSAGE",
        ),
        (
            b'{"type": "guarded_move", "v": 1, "id": "m", "waypoints": [{"p": [0, 0, 1], "speed": Infinity},'
            b' {"p": [0, 0, 0], "speed": 1}], "guard": {"force_threshold": 5}}',
            "BAD_MESSAGE",
        ),
        (
            b'{"type": "guarded_move", "v": 1, "id": "m", "waypoints": [{"p": [0, 0, 1], "speed": "0.05"},'
            b' {"p": [0, 0, 0], "speed": 1}], "guard": {"force_threshold": 5}}',
            "BAD_MESSAGE",
        ),  # a number as a string is a wrong type, not coerced
        (
            b'{"type": "guarded_move", "v": 1, "id": "m", "waypoints": [{"p": [0, 0, 1], "speed": 1},'
            b' {"p": [0, 0, 0], "speed": 1}], "guard": {"force_threshold": true}}',
            "BAD_MESSAGE",
        ),  # a boolean is not 1 N
        (b'{"type": "ping", "v": 1, "seq": 1.0}', "BAD_MESSAGE"),  # an integer field takes an integer
        (b'{"type": "ping", "v": true, "seq": 1}', "BAD_MESSAGE"),  # v is the integer 1
        (b'{"type": "welcome", "v": 1}', "BAD_MESSAGE"),  # a server message sent to the server
    ],
)
def test_bad_lines_are_rejected_with_their_code(line, code):
    with pytest.raises(P.ProtocolError) as e:
        P.decode(line, "server")
    assert e.value.code == code


def test_nan_and_non_unit_normal_in_a_result_are_rejected():
    base = {
        "type": "result",
        "v": 1,
        "id": "m1",
        "outcome": "contact",
        "stop_position": [0, 0, 0],
        "travelled": 0.0,
        "duration_s": 1.0,
        "contact": {"point": [0, 0, 0], "normal": [0, 0, 1], "normal_source": "ft"},
    }
    P.decode(json.dumps(base), "client")
    bad = json.loads(json.dumps(base))
    bad["contact"]["normal"] = [0, 0, 2]
    with pytest.raises(P.ProtocolError):
        P.decode(json.dumps(bad), "client")
    with pytest.raises(P.ProtocolError):
        P.decode(json.dumps(base).replace('"travelled": 0.0', '"travelled": NaN'), "client")


def test_line_length_is_bounded():
    with pytest.raises(P.ProtocolError) as e:
        P.decode(b'{"type":"ping","v":1,"seq":1,"x":"' + b"a" * P.MAX_LINE_BYTES + b'"}')
    assert e.value.code == "LINE_TOO_LONG"

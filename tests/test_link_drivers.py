"""The driver registry: built-in names, module:Class paths, entry points, clear errors."""

from __future__ import annotations

from importlib.metadata import EntryPoint

import pytest

from actsense.engine.link import drivers as D
from actsense.primitives.errors import ActsenseError


def test_builtin_and_module_class_paths_resolve():
    from actsense.engine.link.drivers.sim import SimDriver
    from linkutil import RecordingDriver

    assert D.resolve_driver("sim") is SimDriver
    assert D.resolve_driver("linkutil:RecordingDriver") is RecordingDriver


def test_entry_point_plugins_resolve(monkeypatch):
    ep = EntryPoint("recorder", "linkutil:RecordingDriver", D.ENTRY_POINT_GROUP)
    monkeypatch.setattr(D, "entry_points", lambda group: [ep] if group == D.ENTRY_POINT_GROUP else [])
    from linkutil import RecordingDriver

    assert D.resolve_driver("recorder") is RecordingDriver
    assert "recorder" in D.plugin_names()


@pytest.mark.parametrize(
    "name, words",
    [
        ("nope", ["unknown driver", "sim"]),
        ("no_such_module_xyz:Thing", ["cannot import no_such_module_xyz"]),
        ("linkutil:RawClient", ["not a Driver class"]),
    ],
)
def test_bad_driver_names_give_one_clear_line(name, words):
    with pytest.raises(ActsenseError) as e:
        D.resolve_driver(name)
    for w in words:
        assert w in str(e.value)
    assert "\n" not in str(e.value)

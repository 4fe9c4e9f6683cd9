"""`actsense export RUN.jsonl --mcap OUT.mcap`: a fig8 run read back from the MCAP file with the
mcap library, its messages decoded with the schemas the file carries, and checked against the
run log record by record (every action, every update, every transform); a log cut off mid-run;
a file that is no run log; the missing extra."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

mcap_reader = pytest.importorskip("mcap.reader", reason="the export extra: pip install 'actsense[export]'")
from mcap.decoder import DecoderFactory as McapDecoderFactory  # noqa: E402
from mcap_protobuf.decoder import DecoderFactory  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from actsense.engine.cli import main as cli  # noqa: E402
from actsense.engine.runlog.recording import read_recording  # noqa: E402
from conftest import ROOT, TASKS  # noqa: E402

FIG8 = str(TASKS / "fig8" / "v_block_decoupled.yaml")
SEED = 2  # 12 actions, 9 contacts: misses among the touches

FOXGLOVE = {
    "/tf": "foxglove.FrameTransform",
    "/scene/table": "foxglove.SceneUpdate",
    "/scene/truth": "foxglove.SceneUpdate",
    "/scene/estimate": "foxglove.SceneUpdate",
    "/scene/probe": "foxglove.SceneUpdate",
    "/scene/contacts": "foxglove.SceneUpdate",
    "/particles": "foxglove.PointCloud",
    "/log": "foxglove.Log",
}


@pytest.fixture(scope="session")
def fig8_log(tmp_path_factory):
    log = tmp_path_factory.mktemp("fig8") / "run.jsonl"
    code = cli.main(["run", FIG8, "--seed", str(SEED), "--log", str(log), "--quiet", "--json"])
    assert code == cli.EXIT_OK
    return log


def _export(log, out, capsys, *extra) -> dict:
    capsys.readouterr()
    assert cli.main(["export", str(log), "--mcap", str(out), "--json", *extra]) == cli.EXIT_OK
    return json.loads(capsys.readouterr().out)


class JsonDecoder(McapDecoderFactory):
    """The mcap library's hook for a message encoding: /metrics is JSON."""

    def decoder_for(self, message_encoding, schema):
        return json.loads if message_encoding == "json" else None


def _read(path):
    """-> (the file's summary, [(topic, schema name, schema encoding, message encoding, log_time,
    message decoded with the schema the file carries)]), in the file's order."""
    with open(path, "rb") as f:
        reader = mcap_reader.make_reader(f, decoder_factories=[DecoderFactory(), JsonDecoder()])
        rows = [
            (channel.topic, schema.name, schema.encoding, channel.message_encoding, message.log_time, decoded)
            for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False)
        ]
        return reader.get_summary(), rows


@pytest.fixture(scope="session")
def exported(fig8_log, tmp_path_factory):
    out = tmp_path_factory.mktemp("mcap") / "run.mcap"
    assert cli.main(["export", str(fig8_log), "--mcap", str(out), "--json"]) == cli.EXIT_OK
    return out


def _by_topic(rows):
    topics = {}
    for topic, *_, t, msg in rows:
        topics.setdefault(topic, []).append((t, msg))
    return topics


def _ns(t: float) -> int:
    return round(t * 1e9)


def test_the_schemas_are_foxglove_s_and_the_times_the_run_s(fig8_log, exported):
    summary, rows = _read(exported)
    rec = read_recording(fig8_log)
    for topic, name, s_enc, m_enc, *_ in rows:
        if topic == "/metrics":
            assert (name, s_enc, m_enc) == ("actsense.Metrics", "jsonschema", "json")
        else:
            assert (name, s_enc, m_enc) == (FOXGLOVE[topic], "protobuf", "protobuf"), topic
    assert {r[0] for r in rows} == set(FOXGLOVE) | {"/metrics"}
    times = [r[4] for r in rows]
    assert times == sorted(times) and times[0] == 0  # non-decreasing in the file, from the run's start
    assert times[-1] == _ns(rec.end.time.total_s)
    assert summary.statistics.message_count == len(rows)
    with open(exported, "rb") as f:  # through the chunk indexes too, as a seeking viewer reads it
        indexed = [m.log_time for *_, m in mcap_reader.make_reader(f).iter_messages(log_time_order=True)]
    assert indexed == times
    meta = {}
    with open(exported, "rb") as f:
        for m in mcap_reader.make_reader(f).iter_metadata():
            meta[m.name] = m.metadata
    assert meta["actsense"]["complete"] == "true" and meta["actsense"]["seed"] == str(SEED)
    assert meta["actsense"]["task"] == rec.start.task


def test_every_action_is_there(fig8_log, exported):
    rec = read_recording(fig8_log)
    _, rows = _read(exported)
    topics = _by_topic(rows)
    steps = [s.record for s in rec.steps]
    assert len(steps) == 12 and rec.end is not None

    # the probe: one message per action, at the motion's end; path-NNN for every action so far
    probe = topics["/scene/probe"]
    assert [t for t, _ in probe] == [_ns(ex.t) for ex in steps]
    for k, (_, upd) in enumerate(probe):
        ents = {e.id: e for e in upd.entities}
        assert set(ents) == {"probe"} | {f"path-{ex.i:03d}" for ex in steps[: k + 1]}
        sphere = ents["probe"].spheres[0]
        stop = steps[k].observation.stop
        assert np.allclose([sphere.pose.position.x, sphere.pose.position.y, sphere.pose.position.z], stop)
        assert sphere.size.x == pytest.approx(2 * 0.005)  # the probe's diameter
        last = ents[f"path-{steps[k].i:03d}"].lines[0].points
        first = steps[k].move.waypoints[0]
        assert np.allclose([last[0].x, last[0].y, last[0].z], first)
        assert np.allclose([last[-1].x, last[-1].y, last[-1].z], stop, atol=1e-9)  # cut where it stopped

    # contacts: one entity per contact action (none for a miss), its arrow along the measured normal
    hits = [ex for ex in steps if ex.observation.contact]
    assert 0 < len(hits) < len(steps)
    contacts = topics["/scene/contacts"]
    assert [t for t, _ in contacts] == [_ns(ex.t) for ex in hits]
    final = {e.id: e for e in contacts[-1][1].entities}
    assert set(final) == {f"contact-{ex.i:03d}" for ex in hits}
    for ex in hits:
        ent = final[f"contact-{ex.i:03d}"]
        p = ent.spheres[0].pose.position
        assert np.allclose([p.x, p.y, p.z], ex.observation.point)
        q = ent.arrows[0].pose.orientation
        along = Rotation.from_quat([q.x, q.y, q.z, q.w]).apply([1.0, 0.0, 0.0])
        assert np.allclose(along, ex.observation.normal, atol=1e-6)

    # per belief update: the estimate's transform and entity, the particles, the metrics
    actions = [rec.actions[ex.i] for ex in steps]
    est_tf = [(t, m) for t, m in topics["/tf"] if m.child_frame_id == "estimate"]
    assert [t for t, _ in est_tf] == [_ns(a.timing.t) for a in actions]
    for (_, tf), a in zip(est_tf, actions):
        assert tf.parent_frame_id == "world"
        assert (tf.translation.x, tf.translation.y) == pytest.approx((a.belief.estimate["x"], a.belief.estimate["y"]))
        q = tf.rotation
        yaw = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_euler("ZYX")[0]
        assert yaw == pytest.approx(a.belief.estimate.get("yaw", 0.0), abs=1e-9)
    estimate = topics["/scene/estimate"]
    assert len(estimate) == len(actions)
    for (_, upd), a in zip(estimate, actions):
        (ent,) = upd.entities
        assert ent.frame_id == "estimate" and ent.frame_locked and a.subtask in ent.texts[0].text
        tri = ent.triangles[0]
        n_faces = {"S1": 256, "S2": 56}[a.subtask]  # S1's bounding cylinder, S2's v-block mesh
        assert len(tri.indices) == 3 * n_faces and max(tri.indices) < len(tri.points)
    assert {a.subtask for a in actions} == {"S1", "S2"}

    clouds = topics["/particles"]
    assert [t for t, _ in clouds] == [_ns(a.timing.t) for a in actions]
    for (_, pc), a in zip(clouds, actions):
        fields = {f.name: f.offset for f in pc.fields}
        assert list(fields) == ["x", "y", "z", "yaw", "weight"] and pc.point_stride == 20
        data = np.frombuffer(pc.data, dtype="<f4").reshape(-1, 5)
        assert len(data) == len(a.particles.x)
        x = np.asarray(a.particles.x)
        assert np.allclose(data[:, 0], x[:, 0], atol=1e-6) and np.allclose(data[:, 1], x[:, 1], atol=1e-6)
        assert np.allclose(data[:, 4], a.particles.w, rtol=1e-6) and data[:, 4].sum() == pytest.approx(1.0, abs=1e-5)

    metrics = topics["/metrics"]
    assert [m["i"] for _, m in metrics] == [a.i for a in actions]
    for (t, m), a, ex in zip(metrics, actions, steps):
        assert t == _ns(m["t"]) == _ns(a.timing.t)
        assert m["mass_within"] == a.belief.mass_within and m["entropy"] == a.belief.entropy
        assert m["subtask"] == a.subtask and m["contact"] == ex.observation.contact

    # the frames at the start, the truth where it is known, the log lines
    fixed = {m.child_frame_id: m for t, m in topics["/tf"] if t == 0}
    assert set(fixed) == {"table", "truth"}
    truth = fixed["truth"]
    assert (truth.translation.x, truth.translation.y) == pytest.approx(tuple(rec.start.true_pose[:2]))
    assert [m.message for _, m in topics["/log"]][-1].startswith("LOCALIZED (localized) after 12 actions")
    assert sum("S1 -> S2" in m.message for _, m in topics["/log"]) == sum(arc.from_ == "S1" for arc in rec.arcs)


def test_the_printed_summary_counts_what_was_written(fig8_log, tmp_path, capsys):
    out = tmp_path / "deep" / "run.mcap"
    summary = _export(fig8_log, out, capsys)
    _, rows = _read(out)
    counted = {}
    for topic, *_ in rows:
        counted[topic] = counted.get(topic, 0) + 1
    assert summary["messages"] == counted and summary["bytes"] == out.stat().st_size
    assert summary["complete"] and summary["actions"] == summary["updates"] == 12 and summary["note"] == ""
    assert summary["schemas"]["/particles"] == "foxglove.PointCloud"
    assert not (tmp_path / "deep" / "run.mcap.part").exists()
    assert cli.main(["export", str(fig8_log), "--mcap", str(out)]) == cli.EXIT_OK  # the text form
    text = capsys.readouterr().out
    assert text.startswith(f"wrote {out}") and "/scene/probe" in text and "foxglove.SceneUpdate" in text


def test_a_log_cut_off_mid_run_exports_what_it_holds(fig8_log, tmp_path, capsys):
    lines = fig8_log.read_bytes().split(b"\n")
    types = [json.loads(line)["type"] for line in lines if line]
    # keep the log up to action 5's executed record (its update lost), then half of the next line
    cut = [k for k, t in enumerate(types) if t == "executed"][4] + 1
    cut_log = tmp_path / "cut.jsonl"
    cut_log.write_bytes(b"\n".join(lines[:cut]) + b"\n" + lines[cut][: len(lines[cut]) // 2])
    summary = _export(cut_log, tmp_path / "cut.mcap", capsys)
    assert not summary["complete"] and summary["actions"] == 5 and summary["updates"] == 4
    assert "ends mid-run" in summary["note"] and "torn" in summary["note"]
    assert summary["messages"]["/scene/probe"] == 5 and summary["messages"]["/particles"] == 4
    _, rows = _read(tmp_path / "cut.mcap")
    topics = _by_topic(rows)
    assert len(topics["/metrics"]) == 4 and {e.id for e in topics["/scene/probe"][-1][1].entities} >= {"path-005"}
    assert topics["/log"][-1][1].message == summary["note"]

    assert cli.main(["export", str(cut_log), "--mcap", str(tmp_path / "cut2.mcap")]) == cli.EXIT_OK
    captured = capsys.readouterr()
    assert "(the log ends mid-run)" in captured.out
    (warning,) = captured.err.splitlines()  # says so in one line
    assert warning.startswith(f"actsense: warning: {cut_log}: the log ends mid-run")


def test_a_file_that_is_no_run_log_is_one_line_naming_it(tmp_path):
    notes = tmp_path / "notes.jsonl"
    notes.write_text("this is not a run log\n")
    proc = subprocess.run(
        [sys.executable, "-m", "actsense.engine.cli.main", "export", str(notes), "--mcap", str(tmp_path / "o.mcap")],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    (line,) = proc.stderr.splitlines()
    assert line.startswith(f"actsense: error: {notes}:1") and "Traceback" not in proc.stderr
    assert not (tmp_path / "o.mcap").exists()
    empty = tmp_path / "start-only.jsonl"
    empty.write_text('{"type": "arc", "from": "S1", "to": "S2", "event": "contact", "t": 1.0}\n')
    assert cli.main(["export", str(empty), "--mcap", str(tmp_path / "o.mcap")]) == cli.EXIT_INVALID


def test_without_the_extra_one_line_names_it(fig8_log, tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "mcap_protobuf.schema", None)  # as if mcap-protobuf-support were missing
    assert cli.main(["export", str(fig8_log), "--mcap", str(tmp_path / "o.mcap")]) == cli.EXIT_INVALID
    (line,) = capsys.readouterr().err.splitlines()
    assert line == "actsense: error: actsense export --mcap needs mcap_protobuf: pip install 'actsense[export]'"

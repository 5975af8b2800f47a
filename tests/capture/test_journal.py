"""The capture journal: append-only, torn-line tolerant, safe with two writers; manifest derived from it."""

import json
import multiprocessing as mp
from datetime import datetime

import pytest

from imgpipe.capture.journal import Journal, write_manifest


def _shot(region, file, sha, **kw):
    return {"event": "shot", "run": "r1", "part": 1, "region": region, "file": file, "sha256": sha, **kw}


def test_append_and_read_back(tmp_path):
    j = Journal(tmp_path / "run")
    a = j.append(_shot(1, "region_01.jpg", "a" * 64, retries=2))
    b = j.append({"event": "pose", "run": "r1", "part": 1, "region": 1, "joints": [0.1] * 6})
    recs = j.records()
    assert recs == [a, b]
    assert recs[0]["retries"] == 2 and recs[1]["joints"] == [0.1] * 6
    # time is ISO 8601 UTC
    t = datetime.fromisoformat(recs[0]["time"].replace("Z", "+00:00"))
    assert t.utcoffset().total_seconds() == 0
    assert j.records("pose") == [b]
    # one JSON object per line
    lines = (tmp_path / "run" / "journal.jsonl").read_text().splitlines()
    assert [json.loads(x) for x in lines] == recs


def test_unknown_event_refused(tmp_path):
    with pytest.raises(ValueError):
        Journal(tmp_path).append({"event": "shoot"})
    assert not (tmp_path / "journal.jsonl").exists()


def test_torn_last_line_is_skipped_and_next_append_survives(tmp_path):
    j = Journal(tmp_path)
    j.append(_shot(1, "region_01.jpg", "1" * 64))
    with open(j.path, "ab") as f:  # a crash in the middle of an append
        f.write(b'{"event":"shot","run":"r1","file":"region_02.j')
    assert [r["file"] for r in j.records()] == ["region_01.jpg"]
    assert j.skipped == 1
    j.append(_shot(3, "region_03.jpg", "3" * 64))
    recs = j.records()
    assert [r["file"] for r in recs] == ["region_01.jpg", "region_03.jpg"]
    assert j.skipped == 1


def _writer(path, tag, n):
    j = Journal(path)
    for i in range(n):
        j.append({"event": "pose", "run": "r1", "part": 1, "region": i, "writer": tag, "pad": "x" * (i % 97) * 40})


def test_two_processes_append_whole_lines(tmp_path):
    n = 150
    ctx = mp.get_context("fork")
    ps = [ctx.Process(target=_writer, args=(tmp_path, tag, n)) for tag in ("daemon", "runner")]
    for p in ps:
        p.start()
    for p in ps:
        p.join(60)
        assert p.exitcode == 0
    j = Journal(tmp_path)
    recs = j.records()
    assert j.skipped == 0
    assert len(recs) == 2 * n
    for tag in ("daemon", "runner"):
        mine = [r for r in recs if r["writer"] == tag]
        assert [r["region"] for r in mine] == list(range(n))  # each writer's order kept
        assert all(r["pad"] == "x" * (r["region"] % 97) * 40 for r in mine)


def test_manifest_picks_last_unrejected_shot_per_region(tmp_path):
    j = Journal(tmp_path)
    j.append({"event": "run_start", "run": "r1", "part": 1, "region": None})
    j.append(_shot(2, "region_02.jpg", "b" * 64, attempt=1, joints=[1, 2, 3, 4, 5, 6], tcp_pose=[0.1] * 6))
    j.append(_shot(1, "region_01.jpg", "a" * 64, attempt=1))
    j.append(_shot(1, "region_01_a2.jpg", "c" * 64, attempt=2))
    j.append({"event": "reject", "run": "r1", "part": 1, "region": 1, "file": "region_01_a2.jpg", "reason": "blur"})
    j.append(_shot(3, "region_03.jpg", "d" * 64, attempt=1))
    j.append({"event": "reject", "run": "r1", "part": 1, "region": 3, "file": "region_03.jpg", "reason": "glare"})
    j.append(_shot(3, "region_03_a2.jpg", "e" * 64, attempt=2))
    j.append({"event": "reject", "run": "r1", "part": 1, "region": 3, "file": "region_03_a2.jpg", "reason": "glare"})
    # another run's record in the same file must not leak in
    j.append({**_shot(4, "region_04.jpg", "f" * 64), "run": "other"})
    m = write_manifest(tmp_path, part=1, run="r1")
    assert json.loads((tmp_path / "manifest.json").read_text()) == m
    assert (m["part"], m["run"]) == (1, "r1")
    got = {s["region"]: (s["file"], s["sha256"], s["attempt"], s["rejected"]) for s in m["shots"]}
    assert got == {
        1: ("region_01.jpg", "a" * 64, 1, False),  # the reshoot was rejected: the first shot stands
        2: ("region_02.jpg", "b" * 64, 1, False),
        3: ("region_03_a2.jpg", "e" * 64, 2, True),  # every shot rejected: the last one, flagged
    }
    assert [s["region"] for s in m["shots"]] == [1, 2, 3]
    r2 = m["shots"][1]
    assert r2["joints"] == [1, 2, 3, 4, 5, 6] and r2["tcp_pose"] == [0.1] * 6 and r2["nominal_tcp"] is None


def test_reject_before_reshoot_does_not_hit_the_reshoot(tmp_path):
    j = Journal(tmp_path)
    j.append(_shot(1, "region_01.jpg", "a" * 64))
    j.append({"event": "reject", "run": "r1", "part": 1, "region": 1, "file": "region_01.jpg"})
    j.append(_shot(1, "region_01_a2.jpg", "b" * 64, attempt=2))
    m = write_manifest(tmp_path, part=1, run="r1")
    assert [(s["file"], s["rejected"]) for s in m["shots"]] == [("region_01_a2.jpg", False)]


def test_long_lived_reader_sees_other_writers_and_a_replaced_file(tmp_path):
    reader, writer = Journal(tmp_path), Journal(tmp_path)
    a = writer.append(_shot(1, "region_01.jpg", "1" * 64))
    assert reader.records() == [a]
    b = writer.append(_shot(2, "region_02.jpg", "2" * 64))
    assert reader.records() == [a, b]  # the appended line, after the cached one
    assert reader.records("shot") == [a, b] and reader.records("pose") == []
    # a torn tail is skipped until the next append finishes it off as its own bad line
    with open(writer.path, "ab") as f:
        f.write(b'{"event":"pose"')
    assert reader.records() == [a, b] and reader.skipped == 1
    c = writer.append(_shot(3, "region_03.jpg", "3" * 64))
    assert reader.records() == [a, b, c] and reader.skipped == 1
    # replaced (restored from a backup, say): read from the start again
    tmp = tmp_path / "new.jsonl"
    tmp.write_text(json.dumps(c) + "\n")
    tmp.replace(writer.path)
    assert reader.records() == [c] and reader.skipped == 0
    writer.path.unlink()
    assert reader.records() == []


def test_manifest_takes_a_daemon_shots_pose_from_the_runners_pose_record(tmp_path):
    j = Journal(tmp_path)
    j.append(_shot(1, "region_01.jpg", "1" * 64, source="daemon"))  # the daemon cannot know the joints
    j.append({"event": "pose", "run": "r1", "part": 1, "region": 1, "file": "region_01.jpg",
              "joints": [0.1] * 6, "tcp_pose": [0.4, 0, 0.3, 0, 3.14, 0], "nominal_tcp": [0.4, 0, 0.3, 0, 3.14, 0]})
    j.append(_shot(2, "region_02.jpg", "2" * 64, joints=[0.2] * 6))
    j.append({"event": "pose", "run": "r1", "part": 1, "region": 2, "file": "region_02.jpg", "joints": [9.0] * 6})
    m = write_manifest(tmp_path, part=1, run="r1")
    s1, s2 = m["shots"]
    assert s1["joints"] == [0.1] * 6 and s1["tcp_pose"] == [0.4, 0, 0.3, 0, 3.14, 0]
    assert s2["joints"] == [0.2] * 6  # the shot's own record wins
    assert json.loads((tmp_path / "manifest.json").read_text()) == m


# Lines as the previous runner and daemon wrote them (untyped dicts): every key must survive the codec.
OLD_LINES = [
    '{"event":"run_start","time":"2026-12-13T18:30:00.000Z","run":"r1","part":1,"region":null,"kind":"capture",'
    '"resume":false,"regions":[1,2],"robot":"sim","via":"in-process","motion":{"speed_rad_s":0.25}}',
    '{"event":"shot","time":"2026-12-13T18:30:01.000Z","run":"r1","part":1,"region":1,"file":"region_01.jpg",'
    '"sha256":"' + "a" * 64 + '","attempt":1,"files":[{"file":"region_01.jpg","sha256":"' + "a" * 64 + '","size":9}],'
    '"settings":{"iso":"5000"},"exif":{"iso":"5000"},"retries":0,"joints":[0.1,0.2,0.3,0.4,0.5,0.6],'
    '"tcp_pose":[0.4,0,0.3,0,3.14,0],"nominal_tcp":[0.4,0,0.3,0,3.14,0],"arrival_err_rad":0.0,"exif_ok":true,'
    '"timing":{"move":0.1,"settle":0.0,"check":0.001,"shoot":0.2}}',
    '{"event":"shot","run":"r1","part":1,"region":2,"file":"region_02.jpg","sha256":"' + "b" * 64 + '",'
    '"files":[],"settings":{},"exif":{"iso":"6400"},"exif_ok":false,"retries":1,"attempt":1,"nominal_tcp":null,'
    '"tcp_pose":null,"joints":null,"source":"daemon","client":"127.0.0.1:5555","time":"2026-12-13T18:30:02.000Z"}',
    '{"event":"reject","run":"r1","part":1,"region":2,"file":"region_02.jpg","reason":"exposure: iso","source":"daemon",'
    '"time":"2026-12-13T18:30:02.100Z"}',
    '{"event":"fault","run":"r1","part":1,"region":2,"kind":"camera_busy","code":"busy","message":"busy","retry":0,'
    '"attempt":1,"source":"daemon","time":"2026-12-13T18:30:01.500Z"}',
    '{"event":"pose","time":"2026-12-13T18:30:02.200Z","run":"r1","part":1,"region":2,"file":"region_02.jpg",'
    '"attempt":1,"joints":[0.2,0.2,0.3,0.4,0.5,0.6],"tcp_pose":[0.4,0,0.3,0,3.14,0],"nominal_tcp":[0.4,0,0.3,0,3.14,0],'
    '"arrival_err_rad":0.0,"future_key":{"x":1}}',
    '{"event":"run_end","time":"2026-12-13T18:30:03.000Z","run":"r1","part":1,"region":null,"status":"fault",'
    '"missing":[2],"quarantined":[],"shots":2}',
]


def test_old_journal_lines_decode_to_typed_records_and_encode_back_unchanged(tmp_path):
    from imgpipe.capture import journal as J

    types = [J.RunStartRecord, J.ShotTakenRecord, J.ShotTakenRecord, J.RejectRecord, J.FaultRecord, J.PoseRecord,
             J.RunEndRecord]
    for line, t in zip(OLD_LINES, types):
        doc = json.loads(line)
        rec = J.decode(doc)
        assert type(rec) is t
        assert J.encode(rec) == doc  # every key, known or not, survives
    # An old run resumes: the typed reader sees what the old writer wrote.
    run_dir = tmp_path / "capture" / "part_1" / "r1"
    run_dir.mkdir(parents=True)
    (run_dir / "journal.jsonl").write_text("\n".join(OLD_LINES) + "\n")
    states = J.region_states(Journal(run_dir).read())
    assert states[1] == J.RegionState(1, "region_01.jpg") and states[2] == J.RegionState(1, None)
    assert J.next_attempt(Journal(run_dir).read(), 2) == 2
    m = write_manifest(run_dir, part=1, run="r1")
    assert [(s["region"], s["rejected"]) for s in m["shots"]] == [(1, False), (2, True)]
    assert m["shots"][1]["joints"] == [0.2, 0.2, 0.3, 0.4, 0.5, 0.6]  # from the pose record


def test_the_arm_pose_is_one_value_and_its_flat_keys_stay_where_they_were(tmp_path):
    from imgpipe.capture.journal import ArmPose, PoseRecord, ShotTakenRecord, decode, encode

    line = ('{"time":"2026-12-24T10:00:00.000Z","event":"shot","run":"r1","part":1,"region":2,"file":"region_02.jpg",'
            '"sha256":"ab","attempt":1,"retries":0,"joints":[0.1,-1.5,1.2,-1.6,-1.5,0.1],"tcp_pose":[0.5,0.1,0.3,3.1,0.0,0.0],'
            '"nominal_tcp":[0.5,0.1,0.3,3.14,0.0,0.0],"arrival_err_rad":0.0004,"timing":{"move":1.5},"client":"c"}')
    rec = decode(json.loads(line))
    assert isinstance(rec, ShotTakenRecord) and rec.extra == {}
    assert rec.pose == ArmPose([0.1, -1.5, 1.2, -1.6, -1.5, 0.1], [0.5, 0.1, 0.3, 3.1, 0.0, 0.0], [0.5, 0.1, 0.3, 3.14, 0.0, 0.0], 0.0004)
    j = Journal(tmp_path / "run")
    j.append(rec)
    assert j.path.read_text() == line + "\n"  # byte for byte: the four keys in their old place
    # A daemon's shot has no pose: its three pose keys are still written, as null; a pose record leaves them out.
    assert encode(ShotTakenRecord(region=1, file="f.jpg", source="daemon")) == {
        "event": "shot", "region": 1, "source": "daemon", "file": "f.jpg", "joints": None, "tcp_pose": None, "nominal_tcp": None}
    assert encode(PoseRecord(region=1, file="f.jpg", pose=ArmPose(joints=[0.0] * 6))) == {
        "event": "pose", "region": 1, "file": "f.jpg", "joints": [0.0] * 6}

"""The Python client against a real `seeswitch serve` over TLS, started by the Rust test
`tests/python_client.rs`, which passes where it is and whose tokens these are:

    SEESWITCH_ADDR  SEESWITCH_CA  SEESWITCH_TEACHER_TOKEN  SEESWITCH_AUDITOR_TOKEN
    SEESWITCH_ROBOT_TOKEN  SEESWITCH_SESSION (a session the robot executed on task "peg")
"""

import os

import grpc
import pytest

import seeswitch
from seeswitch.v1 import tasks_pb2


def env(name: str) -> str:
    value = os.environ.get(name)
    if not value:
        pytest.fail(f"{name} is not set: run these tests through `cargo test --test python_client`")
    return value


def client(token_var: str) -> seeswitch.Client:
    ca = open(env("SEESWITCH_CA"), "rb").read()
    return seeswitch.Client(env("SEESWITCH_ADDR"), env(token_var), ca_pem=ca, server_name="localhost")


def test_tasks_and_a_graph_as_of_a_version():
    with client("SEESWITCH_TEACHER_TOKEN") as c:
        tasks = {t.task: t.version for t in c.list_tasks()}
        assert "peg" in tasks
        first = c.graph("peg", version=1)
        assert (first.name, first.version, len(first.parts)) == ("peg pick", 1, 0)
        now = c.graph("peg")
        assert now.version == tasks["peg"]
        assert [p.id for p in now.parts] == ["s0"]
        assert "run-1-rollout" in [r.id for r in now.recordings], "the robot's run is stored"
        changes = c.diff("peg", 1, 2).changes
        assert [ch.by.actor for ch in changes] == ["teacher:alice"]


def test_history_names_who_taught_what_and_follows_live():
    with client("SEESWITCH_TEACHER_TOKEN") as c:
        lines = list(c.history(task="peg"))
        assert [(l.kind, l.actor, l.version) for l in lines[:2]] == [
            ("TaskCreated", "teacher:alice", 1),
            ("DemonstrationRecorded", "teacher:alice", 2),
        ]
        assert lines[1].modality == "scripted", "the test's demonstrator is a program"
        # The demonstration's teaching metrics: 40 samples at 20 Hz, a straight reach.
        assert abs(lines[1].duration_s - 39 / 20) < 1e-9, lines[1]
        assert lines[1].path_length_m > 0 and lines[1].sparc is not None, lines[1]
        assert lines[0].duration_s is None
        rollouts = [l for l in lines if l.kind == "RolloutRecorded"]
        assert rollouts and all(l.actor.startswith("robot:fr3") for l in rollouts)
        # Follow: a task made after the call started arrives.
        live = c.history(task="py-made", follow=True, timeout=30)
        c.tasks.CreateTask(
            tasks_pb2.CreateTaskRequest(task="py-made", name="made from Python", command_id="py-1"),
            metadata=c._metadata,
        )
        made = next(live)
        assert (made.task, made.kind, made.actor) == ("py-made", "TaskCreated", "teacher:alice")


def test_a_session_record_reads_step_by_step():
    with client("SEESWITCH_AUDITOR_TOKEN") as c:
        record = c.session(env("SEESWITCH_SESSION"))
    kinds = [e.kind for e in record]
    assert kinds[0] == "ExecutionStarted" and kinds[-1] == "ExecutionFinished", kinds
    assert record[0].message.task == "peg"
    steps = [s for e in record if e.kind == "StepsRecorded" for s in e.message.steps]
    assert len(steps) >= 40, len(steps)
    assert [s.seq for s in steps] == sorted(s.seq for s in steps)


def test_a_session_replays_bit_for_bit_at_its_own_version():
    session = env("SEESWITCH_SESSION")
    with client("SEESWITCH_TEACHER_TOKEN") as c:
        listed = {s.session: s for s in c.sessions(task="peg")}
        assert session in listed, listed
        assert listed[session].robot.startswith("robot:fr3")
        own = c.replay(session, timeout=300)
        # As of the graph before the demonstration was recorded, nothing can be executed.
        with pytest.raises(grpc.RpcError) as refused:
            c.replay(session, as_of_version=1, timeout=60)
    s = own.summary
    assert s.steps == len(own.steps) >= 40, s
    assert (s.identical_steps, s.changed_decisions, s.max_score_diff) == (s.steps, 0, 0.0), s
    assert s.recorded_version == listed[session].graph_version
    assert all(step.identical and not step.changed for step in own.steps)
    assert refused.value.code() == grpc.StatusCode.FAILED_PRECONDITION, refused.value


def test_a_robot_may_not_read_the_history():
    with client("SEESWITCH_ROBOT_TOKEN") as c:
        with pytest.raises(grpc.RpcError) as refused:
            list(c.history(task="peg"))
    assert refused.value.code() == grpc.StatusCode.PERMISSION_DENIED

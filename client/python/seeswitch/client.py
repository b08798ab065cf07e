"""A thin typed wrapper over the service's gRPC API: connect with TLS and a bearer token,
list tasks, read a graph as of a version, read and follow the teaching history, read a
session's record step by step, list sessions and replay one as of a graph version."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator, List, Optional, Sequence

import grpc

from seeswitch.v1 import events_pb2, history_pb2, history_pb2_grpc, tasks_pb2, tasks_pb2_grpc

# The prefix of every session's stream (server/domain/src/streams.rs).
SESSION_STREAM_PREFIX = "$session-"
# Events read per page of a stream (the server caps a page at 10 000 events and 3 MiB).
PAGE = 1000
# The session record's event types and the messages their payloads are.
SESSION_EVENTS = {
    "ExecutionStarted": events_pb2.ExecutionStarted,
    "ExecutionResumed": events_pb2.ExecutionResumed,
    "SwitchDecided": events_pb2.SwitchDecided,
    "StepsRecorded": events_pb2.StepsRecorded,
    "AnomalyAnswered": events_pb2.AnomalyAnswered,
    "UserCommanded": events_pb2.UserCommanded,
    "ExecutionFinished": events_pb2.ExecutionFinished,
}


@dataclass(frozen=True)
class AuditEntry:
    """One task event as a person reads it (`History.Audit`)."""

    position: int
    time_us: int
    actor: str
    modality: str
    kind: str
    task: str
    version: int
    what: str
    # A demonstration's or recovery's teaching metrics: seconds, metres of end-effector path,
    # SPARC smoothness (None for other events, and SPARC for a recording that never moves).
    duration_s: Optional[float] = None
    path_length_m: Optional[float] = None
    sparc: Optional[float] = None


def _optional(message, field: str) -> Optional[float]:
    return getattr(message, field) if message.HasField(field) else None


@dataclass(frozen=True)
class SessionEvent:
    """One event of a session's record, its payload decoded."""

    version: int
    kind: str
    actor: str
    time_us: int
    message: object


@dataclass(frozen=True)
class Replay:
    """A session decided again (`History.ReplaySession`): each recorded step beside its
    replay (`history_pb2.ReplayedStep`: `recorded`, `replayed`, `changed`, `identical`,
    `score_diff`), and the summary (`history_pb2.ReplaySummary`: `steps`,
    `changed_decisions`, `identical_steps`, `max_score_diff`, the two courses)."""

    steps: List[history_pb2.ReplayedStep]
    summary: history_pb2.ReplaySummary


class _Token(grpc.AuthMetadataPlugin):
    def __init__(self, token: str):
        self._token = token

    def __call__(self, context, callback):
        callback((("authorization", f"Bearer {self._token}"),), None)


class Client:
    """A connection to a See & Switch server as one principal.

    `address` is `host:port`. With `ca_pem` (the PEM bytes of the CA that signed the server's
    certificate) the channel is TLS and the token travels as call credentials; without, the
    channel is plain (a server started without `--tls-cert`, on loopback).
    """

    def __init__(
        self,
        address: str,
        token: str,
        ca_pem: Optional[bytes] = None,
        server_name: Optional[str] = None,
    ):
        if ca_pem is not None:
            creds = grpc.composite_channel_credentials(
                grpc.ssl_channel_credentials(root_certificates=ca_pem),
                grpc.metadata_call_credentials(_Token(token)),
            )
            options = [("grpc.ssl_target_name_override", server_name)] if server_name else []
            self._channel = grpc.secure_channel(address, creds, options=options)
            self._metadata: tuple = ()
        else:
            self._channel = grpc.insecure_channel(address)
            self._metadata = (("authorization", f"Bearer {token}"),)
        self.tasks = tasks_pb2_grpc.TasksStub(self._channel)
        self.history_stub = history_pb2_grpc.HistoryStub(self._channel)

    def close(self) -> None:
        self._channel.close()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def list_tasks(self) -> List[tasks_pb2.TaskSummary]:
        """Every task with its latest version."""
        return list(self.tasks.ListTasks(tasks_pb2.ListTasksRequest(), metadata=self._metadata).tasks)

    def graph(
        self, task: str, version: Optional[int] = None, time_us: Optional[int] = None
    ) -> tasks_pb2.Graph:
        """The task graph as of `version` (its first `version` events), or as of a time (µs
        since the Unix epoch), or the latest."""
        if version is not None and time_us is not None:
            raise ValueError("give a version or a time, not both")
        req = tasks_pb2.GetGraphRequest(task=task)
        if version is not None:
            req.version = version
        elif time_us is not None:
            req.time_us = time_us
        return self.tasks.GetGraph(req, metadata=self._metadata)

    def diff(self, task: str, from_version: int, to_version: int) -> tasks_pb2.GraphDiff:
        """What changed between two versions, and who changed it."""
        req = tasks_pb2.DiffGraphRequest(task=task, from_version=from_version, to_version=to_version)
        return self.tasks.DiffGraph(req, metadata=self._metadata)

    def history(
        self,
        task: str = "",
        principal: str = "",
        kinds: Sequence[str] = (),
        since_us: int = 0,
        until_us: int = 0,
        follow: bool = False,
        timeout: Optional[float] = None,
    ) -> Iterator[AuditEntry]:
        """The task events as people read them, filtered; up to the head, or with `follow`
        live until the caller stops iterating, closes the client or `timeout` seconds pass.
        The call starts here, so what is appended after this returns is seen."""
        req = history_pb2.AuditRequest(
            task=task,
            principal=principal,
            kinds=list(kinds),
            since_us=since_us,
            until_us=until_us,
            follow=follow,
        )
        call = self.history_stub.Audit(req, metadata=self._metadata, timeout=timeout)
        return (
            AuditEntry(
                position=e.position,
                time_us=e.time_us,
                actor=e.actor,
                modality=e.modality,
                kind=e.kind,
                task=e.task,
                version=e.version,
                what=e.what,
                duration_s=_optional(e, "duration_s"),
                path_length_m=_optional(e, "path_length_m"),
                sparc=_optional(e, "sparc"),
            )
            for e in call
        )

    def session(self, session: str) -> List[SessionEvent]:
        """A session's record (needs the auditor or admin role): every event in order, its
        payload decoded — the start, each batch of steps with its observations and
        decisions, switches, answered anomalies, the end."""
        out: List[SessionEvent] = []
        stream = SESSION_STREAM_PREFIX + session
        while True:
            req = history_pb2.ReadStreamRequest(stream=stream, from_version=len(out), max=PAGE)
            page = self.history_stub.ReadStream(req, metadata=self._metadata).events
            for e in page:
                kind = SESSION_EVENTS.get(e.event_type)
                message = kind.FromString(e.payload) if kind else e.payload
                out.append(
                    SessionEvent(
                        version=e.version,
                        kind=e.event_type,
                        actor=e.actor,
                        time_us=e.recorded_at_us,
                        message=message,
                    )
                )
            if len(page) == 0:
                return out

    def sessions(self, task: str = "") -> List[history_pb2.SessionInfo]:
        """The recorded sessions of `task` (every task's if empty), in id order: who ran
        each, on which graph version, when, and how it ended."""
        out: List[history_pb2.SessionInfo] = []
        after = ""
        while True:
            req = history_pb2.ListSessionsRequest(task=task, after=after)
            page = self.history_stub.ListSessions(req, metadata=self._metadata)
            out.extend(page.sessions)
            if not page.more or not page.sessions:
                return out
            after = page.sessions[-1].session

    def replay(
        self,
        session: str,
        as_of_version: Optional[int] = None,
        as_of_time_us: Optional[int] = None,
        timeout: Optional[float] = None,
    ) -> Replay:
        """Re-runs `session`'s frames, poses, commands and answers through the policy and the
        Switcher as of a graph version or time (default: the version it executed). At its
        own version every step comes back identical; at another, `changed` marks each step
        whose decision differs."""
        req = history_pb2.ReplayRequest(session=session)
        if as_of_version is not None:
            req.as_of_version = as_of_version
        if as_of_time_us is not None:
            req.as_of_time_us = as_of_time_us
        steps: List[history_pb2.ReplayedStep] = []
        for entry in self.history_stub.ReplaySession(req, metadata=self._metadata, timeout=timeout):
            if entry.HasField("step"):
                steps.append(entry.step)
            else:
                return Replay(steps=steps, summary=entry.summary)
        raise RuntimeError(f"the replay of {session} ended without its summary")

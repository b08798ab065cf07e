//! Identity and roles over real TLS on loopback: certificates from `seeswitch cert`, principals
//! and tokens as events of the server's own store, client certificates naming principals on
//! mutual TLS, every refusal checked to store nothing.

mod common;

use std::time::Duration;

use common::{seeswitch, Server};
use seeswitch_client::{
    ClientError, ClientTls, Endpoint, HistoryClient, PrincipalsClient, TeachClient,
};
use seeswitch_proto::v1 as pb;
use seeswitch_server::api::{ServeOptions, TlsFiles};
use seeswitch_server::principals::{now_us, PrincipalCommand, Role};
use seeswitch_store::{Direction, EventStore};

/// Certificates for 127.0.0.1 and client certificates of `robot:arm-1`, `teacher:alice` and
/// `robot:ghost` (a principal no server here knows), made by the CLI.
struct Certs {
    dir: tempfile::TempDir,
}

impl Certs {
    fn make() -> Certs {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path().to_str().unwrap();
        seeswitch(&["cert", "init", "--dir", d]);
        for name in ["robot:arm-1", "teacher:alice", "robot:ghost"] {
            seeswitch(&["cert", "client", "--dir", d, "--name", name]);
        }
        Certs { dir }
    }

    /// Client TLS presenting the certificate made for principal `name`.
    fn tls_as(&self, name: &str) -> ClientTls {
        let file = name.replace(':', "-");
        ClientTls {
            identity: Some((
                self.read(&format!("client-{file}.pem")),
                self.read(&format!("client-{file}-key.pem")),
            )),
            ..self.client(false)
        }
    }

    fn read(&self, name: &str) -> Vec<u8> {
        std::fs::read(self.dir.path().join(name)).unwrap()
    }

    fn server(&self, mutual: bool) -> TlsFiles {
        TlsFiles {
            cert_pem: self.read("server.pem"),
            key_pem: self.read("server-key.pem"),
            client_ca_pem: mutual.then(|| self.read("ca.pem")),
        }
    }

    fn client(&self, with_cert: bool) -> ClientTls {
        if with_cert {
            return self.tls_as("robot:arm-1");
        }
        ClientTls {
            ca_pem: self.read("ca.pem"),
            domain: None,
            identity: None,
        }
    }
}

async fn tls_server(certs: &Certs, mutual: bool) -> Server {
    let options = ServeOptions {
        tls: Some(certs.server(mutual)),
        ..ServeOptions::default()
    };
    let mut server = Server::start_with(false, options).await;
    server.client_tls = Some(certs.client(mutual));
    server
}

fn code<T: std::fmt::Debug>(r: Result<T, ClientError>) -> (tonic::Code, String) {
    match r {
        Err(ClientError::Status(s)) => (s.code(), s.message().to_string()),
        other => panic!("expected an error status, got {other:?}"),
    }
}

fn anomaly(id: &str) -> pb::AnomalyRequest {
    pb::AnomalyRequest {
        task: "peg".into(),
        anomaly: id.into(),
        command_id: format!("confirm-{id}"),
        expected_version: 0,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn roles_decide_and_the_actor_is_the_authenticated_principal() {
    let certs = Certs::make();
    let server = tls_server(&certs, false).await;
    let mut alice = TeachClient::connect(&server.teacher("alice"))
        .await
        .unwrap();
    let mut robot = TeachClient::connect(&server.robot("arm-1")).await.unwrap();
    let mut auditor_as_teacher = TeachClient::connect(&server.auditor()).await.unwrap();
    alice
        .create_task("peg", "peg pick", 0, "c-create")
        .await
        .unwrap();
    let head = server.store.head();

    // A robot may not confirm an anomaly: refused before the domain is asked.
    let (c, msg) = code(robot.confirm_anomaly(anomaly("a1")).await);
    assert_eq!(c, tonic::Code::PermissionDenied, "{msg}");
    assert!(
        msg.contains("robot:arm-1") && msg.contains("teacher"),
        "{msg}"
    );
    // A teacher's call reaches the domain (which knows no such anomaly).
    let (c, _) = code(alice.confirm_anomaly(anomaly("a1")).await);
    assert_eq!(c, tonic::Code::NotFound);
    // An auditor may read but not append.
    let (c, msg) = code(auditor_as_teacher.create_task("t2", "x", 0, "c2").await);
    assert_eq!(c, tonic::Code::PermissionDenied, "{msg}");
    assert_eq!(server.store.head(), head, "refused calls store nothing");
    let mut history = HistoryClient::connect(&server.auditor()).await.unwrap();
    let events = history.read_stream("peg", 0, false, 10).await.unwrap();
    assert_eq!(events[0].actor, "teacher:alice");
    // …and a teacher may not read the raw history.
    let mut teacher_history = HistoryClient::connect(&server.teacher("alice"))
        .await
        .unwrap();
    let (c, _) = code(teacher_history.read_all(0, 1).await);
    assert_eq!(c, tonic::Code::PermissionDenied);

    // A forged actor in the metadata is ignored: the event says who really called.
    let channel = seeswitch_client::connect(&server.teacher("bob"))
        .await
        .unwrap();
    let mut raw = pb::tasks_client::TasksClient::new(channel);
    let mut req = tonic::Request::new(pb::CreateTaskRequest {
        task: "forged".into(),
        name: "n".into(),
        context_window: 0,
        command_id: "c-forged".into(),
    });
    req.metadata_mut()
        .insert("seeswitch-actor", "admin:mallory".parse().unwrap());
    raw.create_task(req).await.unwrap();
    let events = history.read_stream("forged", 0, false, 10).await.unwrap();
    assert_eq!(events[0].actor, "teacher:bob");

    // System streams are not tasks: not listed, not creatable.
    let tasks = alice.list_tasks().await.unwrap();
    assert!(tasks.iter().all(|t| !t.task.starts_with('$')), "{tasks:?}");
    let (c, _) = code(alice.create_task("$principals", "x", 0, "c-sys").await);
    assert_eq!(c, tonic::Code::InvalidArgument);
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn missing_unknown_expired_and_revoked_tokens_are_unauthenticated() {
    let certs = Certs::make();
    let server = tls_server(&certs, false).await;
    let tls = certs.client(false);
    let as_token = |t: &str| Endpoint::new(server.addr.clone(), t).with_tls(tls.clone());
    for token in ["", "sst_not-a-real-token"] {
        let mut c = TeachClient::connect(&as_token(token)).await.unwrap();
        let (c, msg) = code(c.list_tasks().await);
        assert_eq!(c, tonic::Code::Unauthenticated, "{msg}");
    }

    let admin = server.endpoint("admin:root", &[Role::Admin]);
    let mut admin = PrincipalsClient::new(seeswitch_client::connect(&admin).await.unwrap());
    let soon = now_us() + 1_500_000;
    let issued = admin
        .add_principal(pb::AddPrincipalRequest {
            name: "robot:short-lived".into(),
            roles: vec![pb::Role::Robot as i32],
            token_expires_at_us: soon,
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    let mut short = TeachClient::connect(&as_token(&issued.token))
        .await
        .unwrap();
    short.list_tasks().await.unwrap();
    tokio::time::sleep(Duration::from_micros(
        (soon - now_us()).max(0) as u64 + 50_000,
    ))
    .await;
    let (c, msg) = code(short.list_tasks().await);
    assert_eq!(c, tonic::Code::Unauthenticated);
    assert!(msg.contains("expired"), "{msg}");

    let teacher = server.token("teacher:carol", &[Role::Teacher]);
    let mut carol = TeachClient::connect(&as_token(&teacher)).await.unwrap();
    carol.list_tasks().await.unwrap();
    let listed = admin
        .list_principals(pb::ListPrincipalsRequest {})
        .await
        .unwrap()
        .into_inner();
    let carol_info = listed
        .principals
        .iter()
        .find(|p| p.name == "teacher:carol")
        .unwrap();
    admin
        .revoke_token(pb::RevokeTokenRequest {
            token_id: carol_info.tokens[0].token_id.clone(),
            ..Default::default()
        })
        .await
        .unwrap();
    let (c, msg) = code(carol.list_tasks().await);
    assert_eq!(c, tonic::Code::Unauthenticated);
    assert!(msg.contains("revoked"), "{msg}");

    // Role changes take effect on the next call; they are events with the admin as actor.
    let dave = server.token("teacher:dave", &[Role::Teacher]);
    let mut dave_c = TeachClient::connect(&as_token(&dave)).await.unwrap();
    dave_c.create_task("d", "d", 0, "c-d1").await.unwrap();
    admin
        .revoke_role(pb::RoleRequest {
            name: "teacher:dave".into(),
            role: pb::Role::Teacher as i32,
            ..Default::default()
        })
        .await
        .unwrap();
    let (c, _) = code(dave_c.create_task("d2", "d", 0, "c-d2").await);
    assert_eq!(c, tonic::Code::PermissionDenied);
    let last = server.store.stream_version("$principals").unwrap().unwrap();
    let events = server
        .store
        .read_stream("$principals", last, Direction::Backward, 1)
        .unwrap();
    assert_eq!(events[0].event.event_type, "RoleRevoked");
    assert_eq!(events[0].event.actor, "admin:root");

    // Only admins manage principals.
    let mut not_admin = PrincipalsClient::new(
        seeswitch_client::connect(&server.teacher("erin"))
            .await
            .unwrap(),
    );
    let s = not_admin
        .list_principals(pb::ListPrincipalsRequest {})
        .await
        .unwrap_err();
    assert_eq!(s.code(), tonic::Code::PermissionDenied);
    // Bad admin input is refused with the right code and stores nothing.
    let head = server.store.head();
    let s = admin
        .add_principal(pb::AddPrincipalRequest {
            name: "has space".into(),
            roles: vec![pb::Role::Robot as i32],
            token_expires_at_us: 0,
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(s.code(), tonic::Code::InvalidArgument);
    let s = admin
        .grant_role(pb::RoleRequest {
            name: "robot:nobody".into(),
            role: pb::Role::Robot as i32,
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(s.code(), tonic::Code::NotFound);
    assert_eq!(server.store.head(), head);
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn plaintext_to_a_tls_port_fails_cleanly_and_mutual_tls_needs_a_client_certificate() {
    let certs = Certs::make();
    let server = tls_server(&certs, true).await;
    let token = server.token("robot:arm-1", &[Role::Robot]);
    let plain_addr = server.addr.replace("https://", "http://");

    // Plaintext: an error within seconds, never a hang, and the server keeps serving.
    let plain = tokio::time::timeout(Duration::from_secs(10), async {
        let mut c = TeachClient::connect(&Endpoint::new(plain_addr, &token)).await?;
        c.list_tasks().await
    })
    .await
    .expect("plaintext to a TLS port fails rather than hangs");
    assert!(plain.is_err(), "{plain:?}");

    // TLS without the client certificate the server requires: refused.
    let no_cert = Endpoint::new(server.addr.clone(), &token).with_tls(certs.client(false));
    let r = tokio::time::timeout(Duration::from_secs(10), async {
        let mut c = TeachClient::connect(&no_cert).await?;
        c.list_tasks().await
    })
    .await
    .unwrap();
    assert!(r.is_err(), "{r:?}");

    // With it, and a token: served.
    let mut ok = TeachClient::connect(&server.robot("arm-1")).await.unwrap();
    ok.list_tasks().await.unwrap();
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_principal_over_its_rate_or_the_message_size_is_refused_and_others_go_on() {
    let options = ServeOptions {
        limits: seeswitch_server::api::CallLimits {
            requests_per_second: 0.5,
            burst: 2,
            max_streams: 0,
        },
        max_message_bytes: 4096,
        ..ServeOptions::default()
    };
    let server = Server::start_with(false, options).await;
    let mut alice = TeachClient::connect(&server.teacher("alice"))
        .await
        .unwrap();
    alice.list_tasks().await.unwrap();
    alice.list_tasks().await.unwrap();
    let (c, msg) = code(alice.list_tasks().await);
    assert_eq!(c, tonic::Code::ResourceExhausted, "{msg}");
    assert!(
        msg.contains("teacher:alice") && msg.contains("retry in"),
        "{msg}"
    );
    // Limits are per principal.
    let mut bob = TeachClient::connect(&server.teacher("bob")).await.unwrap();
    bob.list_tasks().await.unwrap();
    let head = server.store.head();
    let big = "x".repeat(8192);
    assert!(bob.create_task("t", &big, 0, "c-big").await.is_err());
    assert_eq!(
        server.store.head(),
        head,
        "an oversized message stores nothing"
    );
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_certificate_names_its_principal_and_cannot_speak_for_another() {
    let certs = Certs::make();
    let server = tls_server(&certs, true).await;
    server.token("robot:arm-1", &[Role::Robot]);
    let alice_token = server.token("teacher:alice", &[Role::Teacher]);
    let as_cert = |name: &str| Endpoint::certificate(server.addr.clone(), certs.tls_as(name));

    // A certificate alone authenticates; the event's actor is the principal it names.
    let mut alice = TeachClient::connect(&as_cert("teacher:alice"))
        .await
        .unwrap();
    alice
        .create_task("peg", "peg pick", 0, "c-create")
        .await
        .unwrap();
    let events = server
        .store
        .read_stream("peg", 0, Direction::Forward, 10)
        .unwrap();
    assert_eq!(events[0].event.actor, "teacher:alice");
    let head = server.store.head();

    // Roles apply as for a token: a robot may not confirm an anomaly.
    let mut robot = TeachClient::connect(&as_cert("robot:arm-1")).await.unwrap();
    let (c, msg) = code(robot.confirm_anomaly(anomaly("a1")).await);
    assert_eq!(c, tonic::Code::PermissionDenied, "{msg}");
    assert!(
        msg.contains("robot:arm-1") && msg.contains("teacher"),
        "{msg}"
    );

    // A certificate of a principal the server does not know: refused, saying what to do.
    let mut ghost = TeachClient::connect(&as_cert("robot:ghost")).await.unwrap();
    let (c, msg) = code(ghost.list_tasks().await);
    assert_eq!(c, tonic::Code::Unauthenticated, "{msg}");
    assert!(
        msg.contains("robot:ghost") && msg.contains("seeswitch principal add"),
        "{msg}"
    );

    // The robot's certificate with the teacher's token: one call, two principals, refused.
    let forged =
        Endpoint::new(server.addr.clone(), &alice_token).with_tls(certs.tls_as("robot:arm-1"));
    let mut forged = TeachClient::connect(&forged).await.unwrap();
    let (c, msg) = code(forged.create_task("t2", "x", 0, "c-forged").await);
    assert_eq!(c, tonic::Code::Unauthenticated, "{msg}");
    assert!(
        msg.contains("robot:arm-1") && msg.contains("teacher:alice"),
        "{msg}"
    );
    assert_eq!(server.store.head(), head, "refused calls store nothing");

    // A certificate cannot be recalled, so the directory refuses its principal instead.
    server
        .principals()
        .execute(
            PrincipalCommand::RevokePrincipal {
                name: "robot:arm-1".into(),
            },
            "admin:root",
        )
        .unwrap();
    let (c, msg) = code(robot.list_tasks().await);
    assert_eq!(c, tonic::Code::Unauthenticated, "{msg}");
    assert!(msg.contains("revoked"), "{msg}");
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robot_with_only_its_certificate_executes_and_its_session_is_recorded_as_it() {
    use common::kinematic::{header, open, robot, samples};
    let certs = Certs::make();
    let options = ServeOptions {
        tls: Some(certs.server(true)),
        ..ServeOptions::default()
    };
    let server = Server::start_with(true, options).await;
    server.token("robot:arm-1", &[Role::Robot]);
    server.token("teacher:alice", &[Role::Teacher]);
    let as_cert = |name: &str| Endpoint::certificate(server.addr.clone(), certs.tls_as(name));
    let mut alice = TeachClient::connect(&as_cert("teacher:alice"))
        .await
        .unwrap();
    alice
        .create_task("peg", "peg pick", 10, "c0")
        .await
        .unwrap();
    alice
        .record_demonstration(header("c1", "d0", "s0"), samples(0, 0, 20))
        .await
        .unwrap();

    let mut exec = common::kinematic::executor(&as_cert("robot:arm-1")).await;
    let r = exec.run(open("run-1"), &mut robot(0), 100).await.unwrap();
    assert!(r.done, "{r:?}");

    let task = server
        .store
        .read_stream("peg", 0, Direction::Forward, 100)
        .unwrap();
    let actor = |event_type: &str| {
        task.iter()
            .find(|e| e.event.event_type == event_type)
            .map(|e| e.event.actor.clone())
    };
    assert_eq!(
        actor("DemonstrationRecorded").as_deref(),
        Some("teacher:alice")
    );
    assert_eq!(
        actor("RolloutRecorded").as_deref(),
        Some("robot:arm-1/arm-1")
    );
    let record = server
        .store
        .read_stream("$session-run-1", 0, Direction::Forward, 1000)
        .unwrap();
    assert!(!record.is_empty());
    assert!(
        // The robot's own label for itself goes after the principal's name, never instead.
        record.iter().all(|e| e.event.actor == "robot:arm-1/arm-1"),
        "{:?}",
        record.iter().map(|e| &e.event.actor).collect::<Vec<_>>()
    );
    server.stop().await;
}

/// Revoking a principal ends its open streams: an auditor's subscription stops before it
/// delivers another event (its own revocation included), and a robot's execution stream
/// gets no directive after the revocation.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn revocation_ends_the_open_streams_of_the_revoked() {
    use common::kinematic::{observation, open, taught};
    use pb::{execute_request::Msg, ExecuteRequest};
    let (server, _teacher) = taught(20).await;
    let revoke = |name: &str| {
        server
            .principals()
            .execute(
                PrincipalCommand::RevokePrincipal { name: name.into() },
                "admin:root",
            )
            .unwrap();
    };

    let mut history = HistoryClient::connect(&server.auditor()).await.unwrap();
    let mut sub = history.subscribe("", 0).await.unwrap();
    sub.message().await.unwrap().expect("the log's first event");
    revoke("auditor:audit");
    let ended = tokio::time::timeout(Duration::from_secs(10), async {
        loop {
            match sub.message().await {
                Ok(Some(e)) => assert_ne!(
                    e.event_type, "PrincipalRevoked",
                    "a revoked auditor was sent its own revocation"
                ),
                Ok(None) => panic!("the subscription ended without a status"),
                Err(status) => return status,
            }
        }
    })
    .await
    .expect("a revoked auditor's subscription ends");
    assert_eq!(ended.code(), tonic::Code::Unauthenticated, "{ended:?}");
    assert!(ended.message().contains("revoked"), "{ended:?}");

    let mut client = pb::execution_client::ExecutionClient::new(
        seeswitch_client::connect(&server.robot("arm-1"))
            .await
            .unwrap(),
    );
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    tx.send(ExecuteRequest {
        msg: Some(Msg::Open(open("revoked-robot"))),
    })
    .await
    .unwrap();
    let mut directives = client
        .execute(tokio_stream::wrappers::ReceiverStream::new(rx))
        .await
        .unwrap()
        .into_inner();
    let observe = |seq: u64| observation(0, seq);
    tx.send(observe(0)).await.unwrap();
    assert!(directives.message().await.unwrap().is_some());
    revoke("robot:arm-1");
    for seq in 1..4 {
        let _ = tx.send(observe(seq)).await;
    }
    let refused = directives.message().await.unwrap_err();
    assert_eq!(refused.code(), tonic::Code::Unauthenticated, "{refused:?}");
    server.stop().await;
}

/// A principals call retried with its command id (a client whose answer was lost) appends
/// nothing the second time: the same principal comes back, with the first token's id and no
/// secret (a token is shown once). The id used for another change is refused.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_retried_principals_call_appends_nothing_twice() {
    let server = Server::start().await;
    let admin = server.endpoint("admin:root", &[Role::Admin]);
    let mut admin = PrincipalsClient::new(seeswitch_client::connect(&admin).await.unwrap());
    let add = pb::AddPrincipalRequest {
        name: "robot:arm-7".into(),
        roles: vec![pb::Role::Robot as i32],
        token_expires_at_us: 0,
        command_id: "add-arm-7".into(),
    };
    let first = admin.add_principal(add.clone()).await.unwrap().into_inner();
    assert!(first.token.starts_with("sst_"), "{first:?}");
    let head = server.store.head();
    let again = admin.add_principal(add.clone()).await.unwrap().into_inner();
    assert_eq!(server.store.head(), head, "the retry appended nothing");
    assert_eq!(
        (again.principal.as_str(), again.token_id.as_str()),
        ("robot:arm-7", first.token_id.as_str())
    );
    assert!(again.token.is_empty(), "a token is shown once: {again:?}");
    let mut arm = TeachClient::connect(&Endpoint::new(server.addr.clone(), &first.token))
        .await
        .unwrap();
    arm.list_tasks().await.unwrap();

    let grant = pb::RoleRequest {
        name: "robot:arm-7".into(),
        role: pb::Role::Teacher as i32,
        command_id: "grant-arm-7".into(),
    };
    let granted = admin.grant_role(grant.clone()).await.unwrap().into_inner();
    let head = server.store.head();
    let regranted = admin.grant_role(grant).await.unwrap().into_inner();
    assert_eq!(server.store.head(), head);
    assert_eq!(granted, regranted);

    // The same id for another change: refused, nothing stored.
    let other = pb::AddPrincipalRequest {
        name: "robot:arm-8".into(),
        ..add
    };
    let refused = admin.add_principal(other).await.unwrap_err();
    assert_eq!(refused.code(), tonic::Code::AlreadyExists, "{refused:?}");
    assert!(
        refused.message().contains("fresh command id"),
        "{refused:?}"
    );
    assert_eq!(server.store.head(), head);
    server.stop().await;
}

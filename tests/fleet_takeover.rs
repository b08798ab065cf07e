//! Servers over one log racing to take over a session: three engines over one shared log,
//! a session opened on the first; when the first leaves the servers alive, the other two
//! take over at once and exactly one claim is stored; the first, still holding the session
//! in memory, has its next record append refused; the robot resumes on the winner and goes
//! on where the record ends.

mod common;

use std::sync::Arc;

use seeswitch_domain::session::SessionEvent;
use seeswitch_server::api::{serve, AppState};
use seeswitch_server::execution::{Fleet, Servers};
use seeswitch_server::principals::Role;
use seeswitch_store::MemoryStore;

/// Where `addr` serves, as the principal of `token`.
fn endpoint(addr: &str, token: &str) -> seeswitch_client::Endpoint {
    seeswitch_client::Endpoint::new(addr.to_string(), token)
}

/// A teacher and a robot in `state`'s directory (their tokens), and task "peg" taught
/// through `addr`.
async fn teach_peg_on(state: &AppState, addr: &str) -> (String, String) {
    let token = |role: Role, name: &str| {
        let issued = state.principals.ensure(name, &[role], "local:test");
        issued.unwrap().token
    };
    let (teacher, robot) = (
        token(Role::Teacher, "teacher:t"),
        token(Role::Robot, "robot:r"),
    );
    common::kinematic::teach_peg(&endpoint(addr, &teacher)).await;
    (teacher, robot)
}

/// The record of session "raced" in `store`.
fn raced(store: &MemoryStore) -> seeswitch_domain::session::SessionRecord {
    let schema = seeswitch_migrations::Schema::seeswitch();
    seeswitch_server::execution::read_session(store, &schema, "raced")
        .unwrap()
        .expect("its record")
}

/// A server over `store` as `id` among `servers`, served on loopback; its address.
async fn server(
    store: &Arc<MemoryStore>,
    id: &str,
    servers: &tokio::sync::watch::Receiver<Servers>,
    dir: &std::path::Path,
) -> (AppState, String) {
    let embedder = seeswitch_switcher::Embedder::from_env(1)
        .unwrap_or_else(|e| panic!("this test needs the real model: {e}"));
    let state = AppState::new(store.clone())
        .with_fleet(Fleet::new(id, servers.clone()))
        .with_switcher(
            Arc::new(embedder),
            &dir.join(format!("{id}.embeddings")),
            Default::default(),
        )
        .unwrap();
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = format!("http://{}", listener.local_addr().unwrap());
    tokio::spawn(serve(state.clone(), listener, std::future::pending()));
    (state, addr)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn of_servers_racing_to_take_over_a_session_one_claim_is_stored() {
    let dir = tempfile::tempdir().unwrap();
    let store = Arc::new(MemoryStore::default());
    let alive = Servers::from([
        ("a".to_string(), "a:1".to_string()),
        ("b".to_string(), "b:1".to_string()),
        ("c".to_string(), "c:1".to_string()),
    ]);
    let (servers_tx, servers) = tokio::sync::watch::channel(alive.clone());
    let (a, at_a) = server(&store, "a", &servers, dir.path()).await;
    let (b, at_b) = server(&store, "b", &servers, dir.path()).await;
    let (c, at_c) = server(&store, "c", &servers, dir.path()).await;
    let (_, robot) = teach_peg_on(&a, &at_a).await;
    let (tx, mut directives) =
        common::kinematic::execute_steps(&endpoint(&at_a, &robot), "raced", 20).await;
    // Past the chunk window: the 20 steps are in the record.
    tokio::time::sleep(std::time::Duration::from_millis(1500)).await;

    // `a` leaves the servers alive (as a crash looks to the others) while it still holds
    // the session: `b` and `c` take over at once.
    let mut without_a = alive;
    without_a.remove("a");
    servers_tx.send_replace(without_a);
    let (eb, ec) = (b.engine.clone().unwrap(), c.engine.clone().unwrap());
    let (tb, tc) = tokio::join!(
        tokio::task::spawn_blocking(move || eb.take_over().unwrap()),
        tokio::task::spawn_blocking(move || ec.take_over().unwrap()),
    );
    let (tb, tc) = (tb.unwrap(), tc.unwrap());
    assert_eq!(tb.parked.len() + tc.parked.len(), 1, "{tb:?} {tc:?}");
    assert!(tb.closed.is_empty() && tc.closed.is_empty());
    let record = raced(&store);
    let claims = record
        .events
        .iter()
        .filter(|(_, e)| matches!(e, SessionEvent::ExecutionTakenOver { from, .. } if from == "a"))
        .count();
    assert_eq!(claims, 1, "one claim stored");
    let winner = record.server().to_string();
    assert!(winner == "b" || winner == "c");

    // The first server steps on: its record append is refused, and the stream ends.
    let mut ended = false;
    for seq in 20..60 {
        if tx
            .send(common::kinematic::observation(0, seq))
            .await
            .is_err()
        {
            ended = true;
            break;
        }
        match directives.message().await {
            Ok(Some(_)) => {}
            Ok(None) | Err(_) => {
                ended = true;
                break;
            }
        }
    }
    assert!(
        ended,
        "the server that lost the session cannot go on with it"
    );

    // The robot resumes where the winner lives.
    let at_winner = if winner == "b" { at_b } else { at_c };
    let after = common::kinematic::resume_to_end(
        &endpoint(&at_winner, &robot),
        "raced",
        20,
        std::time::Duration::ZERO,
    )
    .await;
    assert!(after > 0);
    let record = raced(&store);
    assert_eq!(
        record.finished().map(|(o, _)| o),
        Some(seeswitch_domain::session::SessionOutcome::Done),
        "finished once, by the server that took it over"
    );
    let seqs: Vec<u64> = record.steps().map(|s| s.seq).collect();
    assert_eq!(seqs, (0..20 + after).collect::<Vec<_>>());
}

/// A teacher answering, on one server, an anomaly that waits on another is told where it
/// waits; answered there, it goes through.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_anomaly_answered_on_another_server_is_pointed_to_the_one_it_waits_on() {
    use seeswitch_proto::v1::AnswerKind;
    let dir = tempfile::tempdir().unwrap();
    let store = Arc::new(MemoryStore::default());
    let (servers_tx, servers) = tokio::sync::watch::channel(Servers::new());
    let (a, at_a) = server(&store, "a", &servers, dir.path()).await;
    let (_b, at_b) = server(&store, "b", &servers, dir.path()).await;
    servers_tx.send_replace(Servers::from([
        ("a".to_string(), at_a.clone()),
        ("b".to_string(), at_b.clone()),
    ]));
    let (teacher, robot) = teach_peg_on(&a, &at_a).await;

    // Scene 1 on a task taught on scene 0: an anomaly once the objects come into view.
    let (tx, mut directives) =
        common::kinematic::execute_steps(&endpoint(&at_a, &robot), "seen", 0).await;
    let mut anomaly = String::new();
    for seq in 0..40 {
        tx.send(common::kinematic::observation(1, seq))
            .await
            .unwrap();
        let d = directives.message().await.unwrap().expect("a directive");
        if !d.anomaly.is_empty() {
            anomaly = d.anomaly;
            break;
        }
    }
    assert!(!anomaly.is_empty(), "scene 1 raises an anomaly");

    let mut on_b = seeswitch_client::TeachClient::connect(&endpoint(&at_b, &teacher))
        .await
        .unwrap();
    let refused = on_b
        .answer_anomaly("peg", &anomaly, AnswerKind::Dismiss)
        .await
        .unwrap_err()
        .to_string();
    assert!(
        refused.contains("lives on server 'a'") && refused.contains(&at_a),
        "{refused}"
    );
    let mut on_a = seeswitch_client::TeachClient::connect(&endpoint(&at_a, &teacher))
        .await
        .unwrap();
    let answered = on_a
        .answer_anomaly("peg", &anomaly, AnswerKind::Dismiss)
        .await
        .unwrap();
    assert_eq!(answered.session, "seen");
    drop(tx);
}

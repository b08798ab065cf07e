//! The deployable server: `seeswitch serve` started as its own process — outside cargo's
//! environment, so it finds ONNX Runtime, the model and libmujoco from what the build baked
//! in — over TLS with bearer tokens made by `seeswitch principal add`; a teacher and a robot
//! reach it only over gRPC, and the robot executes a taught task with the real Switcher.

mod common;

use std::process::Command;

use common::kinematic::{header, open, robot, samples};
use common::process::{
    add_principal, bin, certificates, client_tls, free_port, run_ok, with_tls, Running,
};
use seeswitch_client::{Answer, Endpoint, Executor, Supervisor, TeachClient};

/// The variables cargo sets for its tests that a deployed binary would not have.
const CARGO_ONLY: [&str; 4] = [
    "ORT_DYLIB_PATH",
    "SEESWITCH_MODEL",
    "LD_LIBRARY_PATH",
    "MUJOCO_DYNAMIC_LINK_DIR",
];

fn outside_cargo(cmd: &mut Command) -> &mut Command {
    for var in CARGO_ONLY {
        cmd.env_remove(var);
    }
    cmd
}

#[test]
fn doctor_finds_every_file_outside_cargo() {
    let report = run_ok(outside_cargo(Command::new(bin()).arg("doctor")));
    for what in [
        "ONNX Runtime",
        "backbone model",
        "Switcher embeds",
        "FR3 model",
    ] {
        let line = report
            .lines()
            .find(|l| l.contains(what))
            .unwrap_or_else(|| {
                panic!("doctor does not report {what}:\n{report}");
            });
        assert!(line.starts_with("ok"), "{line}");
    }
    assert!(report.contains("the default of this build"), "{report}");
}

#[test]
fn serve_refuses_to_start_without_its_model_and_names_the_path() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("no-such-model.onnx");
    let out = outside_cargo(Command::new(bin()).args(["serve", "--store"]))
        .arg(dir.path().join("store"))
        .args(["--listen", &format!("127.0.0.1:{}", free_port())])
        .env("SEESWITCH_MODEL", &missing)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains(missing.to_str().unwrap()), "{stderr}");
    assert!(stderr.contains("$SEESWITCH_MODEL"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robot_executes_a_taught_task_through_the_served_binary_over_tls() {
    let dir = tempfile::tempdir().unwrap();
    let (certs, store) = (dir.path().join("certs"), dir.path().join("store"));
    certificates(&certs);
    let teacher = add_principal(&store, "teacher:alice", &["teacher"]);
    let robot_token = add_principal(&store, "robot:fr3", &["robot"]);
    let port = free_port();
    let mut server = Running(
        with_tls(
            outside_cargo(Command::new(bin()).args(["serve", "--store"])).arg(&store),
            &certs,
        )
        .args(["--listen", &format!("127.0.0.1:{port}")])
        .spawn()
        .unwrap(),
    );
    server.wait_listening(port);
    let tls = client_tls(&certs);
    let at = |token: &str| {
        Endpoint::new(format!("https://127.0.0.1:{port}"), token).with_tls(tls.clone())
    };

    common::kinematic::teach_peg(&at(&teacher)).await;
    let mut exec = Executor::connect(&at(&robot_token))
        .await
        .unwrap()
        .answer_timeout(std::time::Duration::from_secs(60));
    let r = exec.run(open("run-1"), &mut robot(0), 200).await.unwrap();
    assert!(r.done, "{r:?}");
    assert!(r.anomaly.is_none(), "{r:?}");
    assert_eq!(r.steps, 40, "{r:?}");
    assert_eq!(r.rollout, "run-1-rollout");
    assert!(r.decision_us.iter().all(|&us| us > 0), "{r:?}");

    // A scene it was not taught: the robot holds on the anomaly until the teacher, a client
    // of her own, answers it through Teaching.
    let supervisor = Supervisor::start(&at(&teacher), "peg", |_: &_| Answer::Branch)
        .await
        .unwrap();
    let r = exec.run(open("run-2"), &mut robot(1), 200).await.unwrap();
    let answered = supervisor.stop().await.unwrap();
    assert!(r.anomaly.is_some(), "{r:?}");
    assert_eq!(
        (r.answer, r.answered_by.as_str()),
        (Some(Answer::Branch), "teacher:alice")
    );
    assert_eq!(answered.len(), 1, "{answered:?}");
    assert_eq!(answered[0].anomaly.robot, "robot:fr3/arm-1");

    assert!(server.terminate().success());
    let verify = run_ok(
        Command::new(bin())
            .args(["store", "verify", "--store"])
            .arg(&store),
    );
    assert!(verify.contains("OK: no faults"), "{verify}");
    assert!(verify.contains("ExecutionFinished"), "{verify}");
}

/// The server's resident memory, from `/proc`: (now, peak), bytes.
fn rss(pid: u32) -> (u64, u64) {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    let kib = |key: &str| {
        status
            .lines()
            .find_map(|l| l.strip_prefix(key))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
            .unwrap_or_else(|| panic!("no {key} in {status}"))
            * 1024
    };
    (kib("VmRSS:"), kib("VmHWM:"))
}

/// An auditor's whole allowance of open calls — idle subscribers that never read, and reads
/// of every event at once — over a log of 0.5 MB events: the server's memory is bounded in
/// bytes, not in events, so it stays near its idle size.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn idle_subscribers_and_large_reads_of_large_events_stay_within_a_memory_bound() {
    use seeswitch_store::{EventStore, ExpectedVersion, NewEvent};
    use seeswitch_store_log::LogStore;
    const EVENTS: usize = 160;
    const EVENT_BYTES: usize = 512 << 10;
    let dir = tempfile::tempdir().unwrap();
    let store_dir = dir.path().join("store");
    {
        let store = LogStore::open(&store_dir, Default::default()).unwrap();
        for i in 0..EVENTS {
            let e = NewEvent {
                id: format!("bulk-{i}"),
                event_type: "Bulk".into(),
                schema_version: 1,
                actor: "local:test".into(),
                correlation_id: String::new(),
                payload: vec![(i % 251) as u8; EVENT_BYTES],
                blob_refs: Vec::new(),
            };
            store
                .append("$bulk", ExpectedVersion::Any, vec![e])
                .unwrap();
        }
    }
    let auditor = add_principal(&store_dir, "auditor:probe", &["auditor"]);
    let port = free_port();
    let mut server = Running(
        Command::new(bin())
            .args(["serve", "--no-execution", "--store"])
            .arg(&store_dir)
            .args(["--listen", &format!("127.0.0.1:{port}")])
            .env("RUST_LOG", "warn")
            .spawn()
            .unwrap(),
    );
    server.wait_listening(port);
    let at = Endpoint::new(format!("http://127.0.0.1:{port}"), &auditor);
    // Idle, with the store's cache warm: one reader pages through the whole log first, so
    // what is measured next is what the readers themselves cost.
    let mut warm = seeswitch_client::HistoryClient::connect(&at).await.unwrap();
    let mut from = 0;
    loop {
        let (page, head) = warm.read_all(from, 0).await.unwrap();
        from += page.len() as u64;
        if page.is_empty() || from >= head {
            break;
        }
    }
    let (idle, _) = rss(server.0.id());

    // 60 subscribers from the start of the log that never read, and 4 reads of it all.
    let mut held = Vec::new();
    for _ in 0..60 {
        let mut c = seeswitch_client::HistoryClient::connect(&at).await.unwrap();
        held.push(c.subscribe("", 0).await.unwrap());
    }
    let reads = (0..4).map(|_| {
        let at = at.clone();
        tokio::spawn(async move {
            let mut c = seeswitch_client::HistoryClient::connect(&at).await.unwrap();
            c.read_all(0, 0).await.unwrap()
        })
    });
    for r in reads.collect::<Vec<_>>() {
        let (events, _) = r.await.unwrap();
        assert!(!events.is_empty());
        let bytes: usize = events.iter().map(|e| e.payload.len()).sum();
        assert!(bytes <= 4 << 20, "one page is {bytes} bytes");
    }
    tokio::time::sleep(std::time::Duration::from_secs(3)).await;
    let (now, peak) = rss(server.0.id());
    let bound = idle + (256 << 20);
    eprintln!(
        "server RSS: idle {} MB, peak {} MB, now {} MB (bound {} MB)",
        idle >> 20,
        peak >> 20,
        now >> 20,
        bound >> 20
    );
    assert!(
        peak < bound,
        "peak {} MB over idle {} MB (now {} MB): bound {} MB",
        peak >> 20,
        idle >> 20,
        now >> 20,
        bound >> 20
    );
    drop(held);
    assert!(server.terminate().success());
}

/// kill -9 in the middle of a session: what the robot executed is in the log (a crash loses
/// at most the last chunk of steps, and this session waited past the chunk's window); the
/// next server over the log takes the session over from its record, the robot resumes it
/// where the record ends and executes it to its end — its rollout stored.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_session_survives_kill_9_of_the_server_and_its_robot_resumes_it_on_the_next() {
    use seeswitch_domain::session::SessionOutcome;
    use seeswitch_migrations::Schema;
    use seeswitch_proto::v1::{execute_request::Msg, ExecuteRequest};
    use seeswitch_store_log::LogStore;

    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let teacher = add_principal(&store, "teacher:alice", &["teacher"]);
    let robot_token = add_principal(&store, "robot:fr3", &["robot"]);
    let serve = |port: u16| {
        let mut s = Running(
            Command::new(bin())
                .args(["serve", "--store"])
                .arg(&store)
                .args(["--listen", &format!("127.0.0.1:{port}")])
                .spawn()
                .unwrap(),
        );
        s.wait_listening(port);
        s
    };
    let port = free_port();
    let mut server = serve(port);
    let at = |port: u16, token: &str| Endpoint::new(format!("http://127.0.0.1:{port}"), token);
    common::kinematic::teach_peg(&at(port, &teacher)).await;

    let connect = |port: u16| {
        let endpoint = at(port, &robot_token);
        async move {
            seeswitch_proto::v1::execution_client::ExecutionClient::new(
                seeswitch_client::connect(&endpoint).await.unwrap(),
            )
        }
    };
    let req = |m| ExecuteRequest { msg: Some(m) };
    let executed = 30u64;
    let session =
        common::kinematic::execute_steps(&at(port, &robot_token), "crashy", executed).await;
    // Past the chunk window, then no clean stop at all.
    tokio::time::sleep(std::time::Duration::from_millis(1500)).await;
    server.0.kill().unwrap();
    server.0.wait().unwrap();
    drop(session);

    let port = free_port();
    let mut server = serve(port);
    let open_again = |resume: bool| {
        let (tx, rx) = tokio::sync::mpsc::channel(1);
        tx.try_send(req(Msg::Open(seeswitch_proto::v1::ExecuteOpen {
            resume,
            ..open("crashy")
        })))
        .unwrap();
        tokio_stream::wrappers::ReceiverStream::new(rx)
    };
    let reopened = connect(port)
        .await
        .execute(open_again(false))
        .await
        .unwrap_err();
    assert_eq!(reopened.code(), tonic::Code::AlreadyExists, "{reopened:?}");
    let after = common::kinematic::resume_to_end(
        &at(port, &robot_token),
        "crashy",
        executed,
        std::time::Duration::ZERO,
    )
    .await;
    assert!(after > 0, "the robot went on after the resume");
    assert!(server.terminate().success());

    let verify = run_ok(
        Command::new(bin())
            .args(["store", "verify", "--store"])
            .arg(&store),
    );
    assert!(verify.contains("OK: no faults"), "{verify}");
    let store = LogStore::open(&store, Default::default()).unwrap();
    let record = seeswitch_server::execution::read_session(&store, &Schema::seeswitch(), "crashy")
        .unwrap()
        .expect("the session's record");
    let seqs: Vec<u64> = record.steps().map(|s| s.seq).collect();
    assert_eq!(
        seqs,
        (0..executed + after).collect::<Vec<_>>(),
        "every step executed is in the log once, before and after the crash"
    );
    let (outcome, rollout) = record.finished().expect("finished on the next server");
    assert_eq!(outcome, SessionOutcome::Done);
    assert_eq!(rollout.map(|r| r.as_str()), Some("crashy-rollout"));
}

/// The ranges of taught and sensed values are the deployment's to set (`[limits]`): a
/// narrower workspace refuses what the default admits, and limits that admit nothing stop
/// the server at start-up.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_workspace_and_gripper_limits_come_from_the_config_file() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let teacher = add_principal(&store, "teacher:alice", &["teacher"]);
    let config = dir.path().join("seeswitch.toml");
    let write = |limits: &str| std::fs::write(&config, format!("[limits]\n{limits}\n")).unwrap();
    write("gripper_min = 1.0\ngripper_max = 0.0");
    let out = Command::new(bin())
        .args(["serve", "--no-execution", "--store"])
        .arg(&store)
        .arg("--config")
        .arg(&config)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("gripper_min < gripper_max"), "{stderr}");

    write("workspace_m = 1.0");
    let port = free_port();
    let mut server = Running(
        Command::new(bin())
            .args(["serve", "--no-execution", "--store"])
            .arg(&store)
            .arg("--config")
            .arg(&config)
            .args(["--listen", &format!("127.0.0.1:{port}")])
            .spawn()
            .unwrap(),
    );
    server.wait_listening(port);
    let at = Endpoint::new(format!("http://127.0.0.1:{port}"), &teacher);
    let mut teach = TeachClient::connect(&at).await.unwrap();
    teach
        .create_task("peg", "peg pick", 10, "c0")
        .await
        .unwrap();
    let mut far = samples(0, 0, 10);
    far[4].position[1] = 1.5;
    let refused = teach
        .record_demonstration(header("c1", "d0", "s0"), far)
        .await
        .unwrap_err();
    assert!(
        refused.to_string().contains("outside the workspace (±1 m"),
        "{refused}"
    );
    teach
        .record_demonstration(header("c2", "d0", "s0"), samples(0, 0, 10))
        .await
        .unwrap();
    assert!(server.terminate().success());
}

/// A principals call retried with its command id against the served binary — also after the
/// server was restarted on its store — appends nothing: the same principal and token id come
/// back, without the secret (shown once).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_retried_principals_call_appends_nothing_even_across_a_restart() {
    use seeswitch_client::{HistoryClient, PrincipalsClient};
    use seeswitch_proto::v1 as pb;
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let admin = add_principal(&store, "admin:root", &["admin", "auditor"]);
    let serve = |port: u16| common::process::serve(&store, port, &["--no-execution"]);
    let add = pb::AddPrincipalRequest {
        name: "robot:arm-9".into(),
        roles: vec![pb::Role::Robot as i32],
        token_expires_at_us: 0,
        command_id: "add-arm-9".into(),
    };
    let mut answers = Vec::new();
    let mut lengths = Vec::new();
    for _ in 0..2 {
        let port = free_port();
        let mut server = serve(port);
        let at = Endpoint::new(format!("http://127.0.0.1:{port}"), &admin);
        let mut principals = PrincipalsClient::new(seeswitch_client::connect(&at).await.unwrap());
        let mut history = HistoryClient::connect(&at).await.unwrap();
        for _ in 0..2 {
            answers.push(
                principals
                    .add_principal(add.clone())
                    .await
                    .unwrap()
                    .into_inner(),
            );
            let log = history
                .read_stream("$principals", 0, false, 1000)
                .await
                .unwrap();
            lengths.push(log.len());
        }
        assert!(server.terminate().success());
    }
    assert!(answers[0].token.starts_with("sst_"), "{:?}", answers[0]);
    for again in &answers[1..] {
        assert_eq!(again.token_id, answers[0].token_id);
        assert!(again.token.is_empty(), "shown once: {again:?}");
    }
    assert!(lengths.iter().all(|&n| n == lengths[0]), "{lengths:?}");
}

/// `serve --head attn`: the paper's head as the authors run it, through the deployable
/// server. The robot's view is embedded as the classifier reads it (gray), the retraining
/// record names the head, input and recipe, and each scene takes its own branch.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_paper_head_served_with_head_attn_trains_on_gray_frames_and_picks_each_branch() {
    use prost::Message;
    use seeswitch_client::HistoryClient;
    use seeswitch_proto::v1::SwitcherRetrained;

    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let teacher = add_principal(&store, "teacher:alice", &["teacher"]);
    let robot_token = add_principal(&store, "robot:fr3", &["robot"]);
    let auditor = add_principal(&store, "auditor:ann", &["auditor"]);
    let port = free_port();
    let mut server = Running(
        outside_cargo(Command::new(bin()).args(["serve", "--head", "attn", "--store"]))
            .arg(&store)
            .args(["--listen", &format!("127.0.0.1:{port}")])
            .spawn()
            .unwrap(),
    );
    server.wait_listening(port);
    let at = |token: &str| Endpoint::new(format!("http://127.0.0.1:{port}"), token);
    common::kinematic::teach_peg(&at(&teacher)).await;
    let mut exec = Executor::connect(&at(&robot_token))
        .await
        .unwrap()
        .answer_timeout(std::time::Duration::from_secs(60));

    // The untaught scene is flagged by the monitor (ours, whatever the head); a teacher
    // answers Branch and demonstrates the recovery from where the robot stands.
    let supervisor = Supervisor::start(&at(&teacher), "peg", |_: &_| Answer::Branch)
        .await
        .unwrap();
    let r = exec.run(open("run-1"), &mut robot(1), 200).await.unwrap();
    supervisor.stop().await.unwrap();
    let (anomaly, t, ..) = r.anomaly.clone().expect("the new scene is an anomaly");
    let mut teach = TeachClient::connect(&at(&teacher)).await.unwrap();
    common::kinematic::teach_recovery(&mut teach, anomaly, t).await;

    let mut history = HistoryClient::connect(&at(&auditor)).await.unwrap();
    let mut sub = history.subscribe("peg", 0).await.unwrap();
    let retrained = tokio::time::timeout(std::time::Duration::from_secs(300), async {
        while let Some(e) = sub.message().await.unwrap() {
            if e.event_type == "SwitcherRetrained" {
                return SwitcherRetrained::decode(&*e.payload).unwrap();
            }
        }
        panic!("stream ended")
    })
    .await
    .expect("the Switcher retrains within 5 minutes");
    assert_eq!(retrained.method, "attn");
    for said in ["input: Gray", "recipe: Authors", "attn_keep: 0.4"] {
        assert!(retrained.config.contains(said), "{}", retrained.config);
    }

    // The authors' gate flags a view whose score for its best class is below that class's
    // 10th percentile of its own training frames' scores: by design a tenth of the taught
    // views themselves. A teacher dismisses those; each scene still takes its own branch.
    let dismissing = Supervisor::start(&at(&teacher), "peg", |_: &_| Answer::Dismiss)
        .await
        .unwrap();
    let a = exec.run(open("run-2"), &mut robot(0), 200).await.unwrap();
    assert!(a.done, "{a:?}");
    assert_eq!(a.final_part, "s0b");
    let b = exec.run(open("run-3"), &mut robot(1), 200).await.unwrap();
    assert!(b.done, "{b:?}");
    assert_eq!(b.final_part, "s1");
    let dismissed = dismissing.stop().await.unwrap();
    eprintln!(
        "attn (authors): {} false alarm(s) dismissed over the two runs",
        dismissed.len()
    );
    assert!(dismissed.len() <= 2, "{dismissed:?}");

    // An auditor draws the graph over gRPC, coloured with what changed since the
    // demonstration (version 2); the stopped server's store draws the same.
    let url = format!("http://127.0.0.1:{port}");
    let graph = |from: [&str; 4], extra: &[&str]| -> serde_json::Value {
        let out = run_ok(
            Command::new(bin())
                .args(["graph", "--task", "peg", "--format", "json"])
                .args(from)
                .args(extra),
        );
        serde_json::from_str(&out).unwrap()
    };
    let server_at = ["--server", url.as_str(), "--token", auditor.as_str()];
    let latest = graph(server_at, &[])["version"]
        .as_u64()
        .unwrap()
        .to_string();
    let since_demo = ["--as-of", "2", "--diff", latest.as_str()];
    let served = graph(server_at, &since_demo);
    let d1 = &served["decision_states"][0];
    assert_eq!(
        (&d1["id"], &d1["change"]),
        (&"d1".into(), &"added".into()),
        "{served}"
    );
    assert_eq!(d1["window"], serde_json::json!([t, t + 10]), "{served}");
    assert_eq!(
        d1["successors"],
        serde_json::json!(["s0b", "s1"]),
        "{served}"
    );
    let changes = served["changes"].as_array().unwrap();
    assert!(
        changes.iter().any(|c| c["actor"] == "teacher:alice"),
        "who taught the recovery: {served}"
    );
    let svg = dir.path().join("peg.svg");
    run_ok(
        Command::new(bin())
            .args(["graph", "--task", "peg", "--format", "svg", "--out"])
            .arg(&svg)
            .args(server_at)
            .args(since_demo),
    );
    let drawn = std::fs::read_to_string(&svg).unwrap();
    assert!(drawn.contains("<svg") && drawn.contains("d1"), "{drawn}");

    // Who taught what: the teacher for the demonstration and the recovery, the robot for
    // every rollout, one line per event with the version it made. A robot may not read it.
    let history = |from: &[&str]| -> Vec<serde_json::Value> {
        run_ok(
            Command::new(bin())
                .args(["history", "--task", "peg", "--json"])
                .args(from),
        )
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
    };
    let told = history(&server_at);
    let of = |kind: &str| -> Vec<&serde_json::Value> {
        told.iter().filter(|l| l["kind"] == kind).collect()
    };
    for kind in ["DemonstrationRecorded", "BranchAdded"] {
        assert_eq!(of(kind).len(), 1, "{told:?}");
        assert!(
            of(kind).iter().all(|l| l["actor"] == "teacher:alice"),
            "{told:?}"
        );
    }
    // Each demonstration's line carries its teaching metrics: 40 samples at 20 Hz.
    let demo = of("DemonstrationRecorded")[0];
    assert_eq!(demo["duration_s"], 1.95, "{demo}");
    assert!(demo["path_length_m"].as_f64().unwrap() > 0.0, "{demo}");
    let rollouts = of("RolloutRecorded");
    assert!(rollouts.len() >= 3, "{told:?}");
    assert!(
        rollouts
            .iter()
            .all(|l| l["actor"].as_str().unwrap().starts_with("robot:fr3")),
        "{rollouts:?}"
    );
    for (i, line) in told.iter().enumerate() {
        assert_eq!(line["version"], i as u64 + 1, "{line}");
    }
    let denied = Command::new(bin())
        .args([
            "history",
            "--task",
            "peg",
            "--server",
            &url,
            "--token",
            &robot_token,
        ])
        .output()
        .unwrap();
    assert!(!denied.status.success());
    let summary = run_ok(
        Command::new(bin())
            .args(["history", "--summary", "--json"])
            .args(server_at),
    );
    let summary: serde_json::Value = serde_json::from_str(summary.trim()).unwrap();
    assert_eq!(summary["task"], "peg");
    assert_eq!(summary["decision_states"], 1, "{summary}");
    assert!(summary["retrainings"].as_u64().unwrap() >= 1, "{summary}");

    // Every session, replayed through the served binary by the auditor, reproduces every
    // recorded decision bit for bit (the gray input and the authors' gate included); run-3,
    // replayed as of the demonstration alone, meets the anomaly run-1 met.
    let replay = |from: &[&str], extra: &[&str]| -> Vec<serde_json::Value> {
        run_ok(
            Command::new(bin())
                .args(["replay", "--json"])
                .args(from)
                .args(extra),
        )
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
    };
    let every = ["--all-sessions", "--task", "peg"];
    let replayed = replay(&server_at, &every);
    let total = replayed.last().unwrap();
    assert_eq!(total["sessions"], 3, "{total}");
    assert_eq!(total["changed_decisions"], 0, "{total}");
    assert_eq!(total["identical_steps"], total["steps"], "{total}");
    let then = replay(&server_at, &["--session", "run-3", "--as-of", "2"]);
    let then = then.last().unwrap();
    assert_eq!(then["course_changed"], true, "{then}");
    assert!(then["changed_decisions"].as_u64().unwrap() > 0, "{then}");
    let run1 = replayed.iter().find(|l| l["session"] == "run-1").unwrap();
    assert_eq!(then["replayed_course"], run1["recorded_course"], "{then}");

    assert!(server.terminate().success());
    let offline = replay(&["--store", store.to_str().unwrap()], &every);
    assert_eq!(offline.last(), replayed.last());
    assert_eq!(history(&["--store", store.to_str().unwrap()]), told);
    let offline = graph(
        ["--store", store.to_str().unwrap(), "--as-of", "2"],
        &["--diff", latest.as_str()],
    );
    assert_eq!(offline, served);
    let verify = run_ok(
        Command::new(bin())
            .args(["store", "verify", "--store"])
            .arg(&store),
    );
    assert!(verify.contains("OK: no faults"), "{verify}");
}

/// A robot on a raw execution stream that reaches every reference exactly.
struct StreamRobot {
    tx: tokio::sync::mpsc::Sender<seeswitch_proto::v1::ExecuteRequest>,
    directives: tonic::Streaming<seeswitch_proto::v1::Directive>,
    robot: common::kinematic::Kinematic,
    seq: u64,
}

impl StreamRobot {
    /// Opens (or, `resume`, resumes) session `session` on the server at `port`; returns the
    /// robot and the first directive of a resume.
    async fn open(
        port: u16,
        token: &str,
        session: &str,
        resume: bool,
    ) -> (Self, Option<seeswitch_proto::v1::Directive>) {
        use seeswitch_proto::v1::{execute_request::Msg, ExecuteOpen, ExecuteRequest};
        let endpoint = Endpoint::new(format!("http://127.0.0.1:{port}"), token);
        let mut client = seeswitch_proto::v1::execution_client::ExecutionClient::new(
            seeswitch_client::connect(&endpoint).await.unwrap(),
        );
        let (tx, rx) = tokio::sync::mpsc::channel(4);
        let open = ExecuteRequest {
            msg: Some(Msg::Open(ExecuteOpen {
                resume,
                ..open(session)
            })),
        };
        tx.send(open).await.unwrap();
        let directives = client
            .execute(tokio_stream::wrappers::ReceiverStream::new(rx))
            .await
            .unwrap()
            .into_inner();
        let mut robot = StreamRobot {
            tx,
            directives,
            robot: robot(1),
            seq: 0,
        };
        let first = if resume {
            let d = robot.next().await;
            assert!(d.resumed, "{d:?}");
            robot.seq = d.next_seq;
            robot.track(&d);
            Some(d)
        } else {
            None
        };
        (robot, first)
    }

    async fn next(&mut self) -> seeswitch_proto::v1::Directive {
        self.directives
            .message()
            .await
            .unwrap()
            .expect("a directive")
    }

    fn track(&mut self, d: &seeswitch_proto::v1::Directive) {
        use seeswitch_client::Robot;
        if let Ok(p) = <[f64; 3]>::try_from(d.reference_position.as_slice()) {
            self.robot
                .command(p, [0.0, 1.0, 0.0, 0.0], d.gripper)
                .unwrap();
        }
    }

    /// Senses, sends the observation, tracks the directive it gets.
    async fn step(&mut self) -> seeswitch_proto::v1::Directive {
        use seeswitch_client::Robot;
        use seeswitch_proto::v1::{execute_request::Msg, ExecuteRequest, Observation};
        let sensed = self.robot.sense().unwrap();
        let obs = Observation {
            seq: self.seq,
            frame: sensed.frame,
            position: sensed.position.to_vec(),
            orientation: sensed.orientation.to_vec(),
            gripper: sensed.gripper,
        };
        let req = ExecuteRequest {
            msg: Some(Msg::Observation(obs)),
        };
        self.tx.send(req).await.unwrap();
        let d = self.next().await;
        assert_eq!(d.seq, self.seq, "{d:?}");
        self.seq += 1;
        self.track(&d);
        d
    }

    /// Steps until a directive raises an anomaly; its id.
    async fn until_anomaly(&mut self) -> String {
        for _ in 0..100 {
            let d = self.step().await;
            if !d.anomaly.is_empty() {
                return d.anomaly;
            }
        }
        panic!("no anomaly in 100 steps of a scene the task was not taught");
    }

    /// Steps until the task is done.
    async fn until_done(&mut self) {
        for _ in 0..200 {
            let d = self.step().await;
            assert!(d.anomaly.is_empty(), "answered, no new anomaly: {d:?}");
            if d.done {
                return;
            }
        }
        panic!("not done in 200 steps");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_session_waiting_on_a_teacher_survives_kill_9_and_restarts_and_the_answer_reaches_its_robot(
) {
    use seeswitch_domain::session::{AnswerKind, SessionEvent, SessionOutcome};
    use seeswitch_migrations::Schema;
    use seeswitch_proto::v1::AnswerKind as Kind;
    use seeswitch_store_log::LogStore;

    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let teacher = add_principal(&store, "teacher:alice", &["teacher"]);
    let robot_token = add_principal(&store, "robot:fr3", &["robot"]);
    let serve = |port: u16, web: u16| {
        let mut s = Running(
            Command::new(bin())
                .args(["serve", "--resume-grace", "120", "--store"])
                .arg(&store)
                .args(["--listen", &format!("127.0.0.1:{port}")])
                .args(["--web", &format!("127.0.0.1:{web}")])
                .env("RUST_LOG", "warn")
                .spawn()
                .unwrap(),
        );
        s.wait_listening(port);
        s
    };
    let port = free_port();
    let mut server = serve(port, free_port());
    let as_teacher = |port: u16| Endpoint::new(format!("http://127.0.0.1:{port}"), &teacher);
    common::kinematic::teach_peg(&as_teacher(port)).await;

    // Two robots see a scene the task was not taught; each waits on a teacher.
    let (mut a, _) = StreamRobot::open(port, &robot_token, "waits-a", false).await;
    let (mut b, _) = StreamRobot::open(port, &robot_token, "waits-b", false).await;
    let anomaly_a = a.until_anomaly().await;
    let anomaly_b = b.until_anomaly().await;
    server.0.kill().unwrap();
    server.0.wait().unwrap();
    drop((a, b));

    // The next server shows both anomalies to teachers, with their sessions and robots: in
    // the console's inbox, and to WatchAnomalies.
    let (port, web) = (free_port(), free_port());
    let mut server = serve(port, web);
    server.wait_listening(web);
    let cookie = common::http::sign_in(web, &teacher).await;
    let inbox = common::http::plain(web, &common::http::get("/inbox", &cookie)).await;
    assert_eq!(inbox.status, 200, "{inbox:?}");
    for anomaly in [&anomaly_a, &anomaly_b] {
        assert!(
            inbox.body.contains(&format!("id=\"anomaly-{anomaly}\"")),
            "{inbox:?}"
        );
    }
    assert_eq!(
        inbox.body.matches("robot disconnected").count(),
        2,
        "{inbox:?}"
    );
    let mut teach = TeachClient::connect(&as_teacher(port)).await.unwrap();
    // Both, with the frame that raised each and, once the server found it in the background,
    // the part's taught frame nearest to it.
    let waiting = tokio::time::timeout(std::time::Duration::from_secs(120), async {
        loop {
            let mut watch = teach.watch_anomalies("peg").await.unwrap();
            let mut listed = Vec::new();
            for _ in 0..2 {
                listed.push(watch.message().await.unwrap().expect("a waiting anomaly"));
            }
            if listed.iter().all(|w| !w.nearest.is_empty()) {
                return listed;
            }
            tokio::time::sleep(std::time::Duration::from_millis(200)).await;
        }
    })
    .await
    .expect("the nearest frames are found within 2 minutes");
    let mut shown = Vec::new();
    for w in waiting {
        assert_eq!(w.robot, "robot:fr3/arm-1");
        assert!(w.robot_away, "{w:?}");
        assert_eq!(w.frame.len(), 64, "{w:?}");
        let nearest: Vec<_> = w.nearest.iter().map(|n| n.part.as_str()).collect();
        assert_eq!(nearest, ["s0"], "{w:?}");
        assert_eq!(w.nearest[0].frame.len(), 64, "{w:?}");
        assert!(w.nearest[0].score < w.nearest[0].threshold, "{w:?}");
        shown.push((w.anomaly, w.session));
    }
    shown.sort();
    assert_eq!(
        shown,
        [
            (anomaly_a.clone(), "waits-a".to_string()),
            (anomaly_b.clone(), "waits-b".to_string())
        ]
    );

    // A teacher answers A while its robot is still away: its resume carries the answer.
    let answered = teach
        .answer_anomaly("peg", &anomaly_a, Kind::Approve)
        .await
        .unwrap();
    assert_eq!(answered.session, "waits-a");
    let (mut a, first) = StreamRobot::open(port, &robot_token, "waits-a", true).await;
    let first = first.unwrap();
    assert_eq!(
        (
            first.anomaly.as_str(),
            first.answer,
            first.answered_by.as_str()
        ),
        (anomaly_a.as_str(), Kind::Approve as i32, "teacher:alice")
    );
    a.until_done().await;

    drop(a);

    // B waits across a clean restart too, its robot away at the time; and across another,
    // its robot connected and told to resume.
    assert!(server.terminate().success());
    let (port, web) = (free_port(), free_port());
    let mut server = serve(port, web);
    let mut teach = TeachClient::connect(&as_teacher(port)).await.unwrap();
    let w = teach
        .watch_anomalies("peg")
        .await
        .unwrap()
        .message()
        .await
        .unwrap()
        .unwrap();
    assert_eq!(
        (w.anomaly.as_str(), w.robot_away),
        (anomaly_b.as_str(), true)
    );
    let (mut b, _) = StreamRobot::open(port, &robot_token, "waits-b", true).await;
    assert!(server.terminate().success());
    let ended = b.directives.message().await.unwrap_err();
    assert_eq!(ended.code(), tonic::Code::Unavailable, "{ended:?}");
    assert!(
        ended.message().contains("still waits on its teacher"),
        "{ended:?}"
    );
    let (port, web) = (free_port(), free_port());
    let mut server = serve(port, web);
    let mut teach = TeachClient::connect(&as_teacher(port)).await.unwrap();

    // B resumes first, still waiting; the answer then reaches its stream.
    let (mut b, first) = StreamRobot::open(port, &robot_token, "waits-b", true).await;
    let first = first.unwrap();
    assert_eq!(
        (first.anomaly.as_str(), first.answer),
        (anomaly_b.as_str(), Kind::Unspecified as i32)
    );
    teach
        .answer_anomaly("peg", &anomaly_b, Kind::Dismiss)
        .await
        .unwrap();
    let told = b.next().await;
    assert_eq!(
        (
            told.anomaly.as_str(),
            told.answer,
            told.answered_by.as_str()
        ),
        (anomaly_b.as_str(), Kind::Dismiss as i32, "teacher:alice")
    );
    b.track(&told);
    b.until_done().await;
    drop(b);
    assert!(server.terminate().success());

    let store = LogStore::open(&store, Default::default()).unwrap();
    for (session, kind) in [
        ("waits-a", AnswerKind::Approve),
        ("waits-b", AnswerKind::Dismiss),
    ] {
        let record =
            seeswitch_server::execution::read_session(&store, &Schema::seeswitch(), session)
                .unwrap()
                .unwrap();
        let answers: Vec<_> = record
            .events
            .iter()
            .filter_map(|(_, e)| match e {
                SessionEvent::AnomalyAnswered { kind, teacher, .. } => {
                    Some((*kind, teacher.clone()))
                }
                _ => None,
            })
            .collect();
        assert_eq!(answers, [(kind, "teacher:alice".to_string())], "{session}");
        let (outcome, _) = record.finished().expect("finished");
        assert_eq!(outcome, SessionOutcome::Done, "{session}");
    }
}

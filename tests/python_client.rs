//! The Python client (`client/python`) against the deployable server: `seeswitch serve` as its
//! own process over TLS, a task taught and executed once through the Rust clients, then the
//! client's pytest suite (`client/python/tests`) run in the venv `.ci/setup.sh` installs it
//! into (`.deps/pyclient`), with the server's address, its CA and the principals' tokens.

mod common;

use std::path::Path;
use std::process::Command;

use common::kinematic::{open, robot, teach_peg};
use common::process::{add_principal, bin, certificates, client_tls, free_port, with_tls, Running};
use seeswitch_client::{Endpoint, Executor};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_python_client_reads_tasks_graphs_history_and_sessions_from_the_served_binary() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let python = root.join(".deps/pyclient/bin/python");
    assert!(
        python.is_file(),
        "{} is missing: run .ci/setup.sh (it installs the Python client)",
        python.display()
    );
    let dir = tempfile::tempdir().unwrap();
    let (certs, store) = (dir.path().join("certs"), dir.path().join("store"));
    certificates(&certs);
    let teacher = add_principal(&store, "teacher:alice", &["teacher"]);
    let robot_token = add_principal(&store, "robot:fr3", &["robot"]);
    let auditor = add_principal(&store, "auditor:ann", &["auditor"]);
    let port = free_port();
    let mut server = Running(
        with_tls(
            Command::new(bin()).args(["serve", "--store"]).arg(&store),
            &certs,
        )
        .args(["--listen", &format!("127.0.0.1:{port}")])
        .env("RUST_LOG", "warn")
        .spawn()
        .unwrap(),
    );
    server.wait_listening(port);
    let tls = client_tls(&certs);
    let at = |token: &str| {
        Endpoint::new(format!("https://127.0.0.1:{port}"), token).with_tls(tls.clone())
    };
    teach_peg(&at(&teacher)).await;
    let mut exec = Executor::connect(&at(&robot_token)).await.unwrap();
    let run = exec.run(open("run-1"), &mut robot(0), 200).await.unwrap();
    assert!(run.done, "{run:?}");

    let out = Command::new(&python)
        .args(["-m", "pytest", "-q", "-p", "no:cacheprovider"])
        .arg(root.join("client/python/tests"))
        .env("SEESWITCH_ADDR", format!("127.0.0.1:{port}"))
        .env("SEESWITCH_CA", certs.join("ca.pem"))
        .env("SEESWITCH_TEACHER_TOKEN", &teacher)
        .env("SEESWITCH_AUDITOR_TOKEN", &auditor)
        .env("SEESWITCH_ROBOT_TOKEN", &robot_token)
        .env("SEESWITCH_SESSION", "run-1")
        .output()
        .unwrap();
    let said = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        out.status.success(),
        "the Python client's tests failed:\n{said}"
    );
    assert!(said.contains("5 passed"), "{said}");
    assert!(server.terminate().success());
}

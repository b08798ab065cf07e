//! A served binary with a task and a session in it: the peg task taught, and session
//! `run-1` on a scene it was not taught, whose anomaly a teacher answered with a Branch.

use std::path::PathBuf;

use seeswitch_client::{Answer, Endpoint, ExecutionReport, Executor, Supervisor};

use super::kinematic::{open, robot, teach_peg};
use super::process::{add_principal, free_port, serve, Running};

/// The served binary, its store, its principals' tokens and the branched session's report.
pub struct Branched {
    pub dir: tempfile::TempDir,
    pub store: PathBuf,
    pub server: Running,
    pub port: u16,
    pub teacher: String,
    pub robot: String,
    pub run: ExecutionReport,
}

impl Branched {
    /// The server's endpoint as the principal of `token`.
    pub fn at(&self, token: &str) -> Endpoint {
        Endpoint::new(self.url(), token)
    }

    /// The server's URL.
    pub fn url(&self) -> String {
        format!("http://127.0.0.1:{}", self.port)
    }
}

/// Serves a new store with `teacher:alice` and `robot:fr3`, teaches peg, and runs `run-1`
/// on scene 1 to its anomaly, answered with a Branch.
pub async fn branched_session() -> Branched {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let teacher = add_principal(&store, "teacher:alice", &["teacher"]);
    let robot_token = add_principal(&store, "robot:fr3", &["robot"]);
    let port = free_port();
    let server = serve(&store, port, &[]);
    let at = |token: &str| Endpoint::new(format!("http://127.0.0.1:{port}"), token);
    teach_peg(&at(&teacher)).await;
    let supervisor = Supervisor::start(&at(&teacher), "peg", |_: &_| Answer::Branch)
        .await
        .unwrap();
    let mut exec = Executor::connect(&at(&robot_token)).await.unwrap();
    let run = exec.run(open("run-1"), &mut robot(1), 200).await.unwrap();
    supervisor.stop().await.unwrap();
    assert!(
        run.anomaly.is_some(),
        "the new scene is an anomaly: {run:?}"
    );
    Branched {
        dir,
        store,
        server,
        port,
        teacher,
        robot: robot_token,
        run,
    }
}

//! The teacher beside the robot, as a client of its own: it watches the anomalies robots'
//! sessions wait on and answers each through `Teaching.AnswerAnomaly`, with a teacher's
//! credential. A [`User`] decides the answer: a person at a prompt, a joystick's buttons, or
//! a script.

use seeswitch_proto::v1::{AnswerKind, WaitingAnomaly};

use crate::{Answer, ClientError, Endpoint, TeachClient};

/// The person (or script) supervising execution, through any input modality.
pub trait User: Send {
    /// Called once per anomaly a session waits on.
    fn on_anomaly(&mut self, anomaly: &WaitingAnomaly) -> Answer;
}

impl<F: FnMut(&WaitingAnomaly) -> Answer + Send> User for F {
    fn on_anomaly(&mut self, anomaly: &WaitingAnomaly) -> Answer {
        self(anomaly)
    }
}

/// One anomaly answered.
#[derive(Debug, Clone)]
pub struct Answered {
    /// What waited.
    pub anomaly: WaitingAnomaly,
    /// The answer given.
    pub answer: Answer,
}

/// A running supervisor; [`Supervisor::stop`] ends it and returns what it answered.
pub struct Supervisor {
    task: tokio::task::JoinHandle<Result<Vec<Answered>, ClientError>>,
    stop: tokio::sync::oneshot::Sender<()>,
}

fn kind(answer: Answer) -> AnswerKind {
    match answer {
        Answer::Approve => AnswerKind::Approve,
        Answer::Branch => AnswerKind::Branch,
        Answer::Dismiss => AnswerKind::Dismiss,
    }
}

impl Supervisor {
    /// Connects as the teacher of `endpoint` and starts answering the anomalies of `task`
    /// (empty: every task). Returns once it is watching, so no anomaly raised after is missed.
    pub async fn start(
        endpoint: &Endpoint,
        task: &str,
        mut user: impl User + 'static,
    ) -> Result<Self, ClientError> {
        let mut teach = TeachClient::connect(endpoint).await?;
        let mut waiting = teach.watch_anomalies(task).await?;
        let (stop, mut stopped) = tokio::sync::oneshot::channel::<()>();
        let task = tokio::spawn(async move {
            let mut answered = Vec::new();
            loop {
                let w = tokio::select! {
                    next = waiting.message() => match next? {
                        Some(w) => w,
                        None => break,
                    },
                    _ = &mut stopped => break,
                };
                let answer = user.on_anomaly(&w);
                tracing::info!(task = w.task, session = w.session, anomaly = w.anomaly, t = w.t, part = w.part, answer = ?answer, "the teacher answers");
                match teach
                    .answer_anomaly(&w.task, &w.anomaly, kind(answer))
                    .await
                {
                    Ok(_) => answered.push(Answered { anomaly: w, answer }),
                    // Answered by someone else, or its robot dropped: it comes again if it
                    // still waits once the robot resumes.
                    Err(ClientError::Status(s)) if s.code() == tonic::Code::FailedPrecondition => {
                        tracing::warn!(anomaly = w.anomaly, status = %s, "answer not taken");
                    }
                    Err(e) => return Err(e),
                }
            }
            Ok(answered)
        });
        Ok(Supervisor { task, stop })
    }

    /// Stops watching; returns every answer given.
    pub async fn stop(self) -> Result<Vec<Answered>, ClientError> {
        let _ = self.stop.send(());
        self.task
            .await
            .map_err(|e| ClientError::Invalid(format!("the supervisor failed: {e}")))?
    }
}

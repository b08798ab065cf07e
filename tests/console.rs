//! The console in a real browser: `seeswitch serve --web` started as its own process, a
//! headless Chromium driven over WebDriver. A teacher answers the anomaly a robot raised with
//! Branch, teaches the recovery and the robot goes on; an auditor reads the history and
//! moves the graph's slider to an older version; an auditor's answer and a form without its
//! CSRF token are refused.

mod common;

use std::time::Duration;

use common::browser::Browser;
use common::kinematic::{open, robot, teach_peg, teach_recovery};
use common::process::{add_principal, free_port, serve};
use fantoccini::Locator;
use seeswitch_client::{Answer, Endpoint, Executor, HistoryClient, TeachClient};

/// Submits a form built in the page to `action`, with `fields` (a CSRF token or not).
async fn post_form(browser: &Browser, action: &str, fields: serde_json::Value) {
    let script = "const [action, fields] = arguments; const f = document.createElement('form'); \
                  f.method = 'post'; f.action = action; \
                  for (const [k, v] of Object.entries(fields)) { const i = \
                  document.createElement('input'); i.type = 'hidden'; i.name = k; i.value = v; \
                  f.appendChild(i); } document.body.appendChild(f); f.submit();";
    browser
        .client
        .execute(script, vec![action.into(), fields])
        .await
        .unwrap();
}

/// The session's CSRF token, from the sign-out form every page has.
async fn csrf(browser: &Browser) -> String {
    browser
        .client
        .find(Locator::Css("nav input[name=csrf]"))
        .await
        .unwrap()
        .attr("value")
        .await
        .unwrap()
        .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn console_a_teacher_branches_an_anomaly_and_an_auditor_reads_how() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let teacher = add_principal(&store, "teacher:alice", &["teacher"]);
    let auditor = add_principal(&store, "auditor:bob", &["auditor"]);
    let robot_token = add_principal(&store, "robot:fr3", &["robot"]);
    let (port, web) = (free_port(), free_port());
    let mut server = serve(&store, port, &["--web", &format!("127.0.0.1:{web}")]);
    let console = format!("http://127.0.0.1:{web}");
    let at = |token: &str| Endpoint::new(format!("http://127.0.0.1:{port}"), token);
    teach_peg(&at(&teacher)).await;

    let browser = Browser::start().await;
    // A robot's token does not sign in.
    browser.submit_token(&console, &robot_token).await;
    let refused = browser.text(".error").await;
    assert!(
        refused.contains("robots cannot use the console"),
        "{refused}"
    );

    assert_eq!(browser.sign_in(&console, &teacher).await, "/inbox");
    browser.wait_css("#empty", 10).await;
    // A scene it was not taught: the robot raises an anomaly and waits; the inbox shows it
    // (the page reloads itself when the list changes).
    let mut exec = Executor::connect(&at(&robot_token)).await.unwrap();
    let run = tokio::spawn(async move {
        let r = exec.run(open("run-1"), &mut robot(1), 200).await.unwrap();
        (exec, r)
    });
    let card = browser.wait_css(".anomaly", 120).await;
    let shown = card.text().await.unwrap();
    assert!(
        shown.contains("robot:fr3") && shown.contains("peg"),
        "{shown}"
    );
    browser.wait_css(".anomaly img", 10).await;
    // Beside it, the taught frame of the part it stands on nearest to the view, and the
    // view's match with it against the part's threshold.
    browser
        .wait_css(".anomaly .nearest figure[data-part=s0] img", 10)
        .await;
    let compared = browser.text(".anomaly .nearest figure[data-part=s0]").await;
    assert!(
        compared.starts_with("s0: ") && compared.contains(" / "),
        "{compared}"
    );
    browser.screenshot("inbox").await;
    // The running session, with its last frame and decision.
    browser
        .client
        .goto(&format!("{console}/sessions"))
        .await
        .unwrap();
    let live = browser
        .wait_css("#live tr.live", 10)
        .await
        .text()
        .await
        .unwrap();
    assert!(live.contains("run-1") && live.contains("anomaly"), "{live}");
    browser.wait_css("#live img.thumb", 10).await;
    browser
        .client
        .goto(&format!("{console}/inbox"))
        .await
        .unwrap();
    browser.wait_css(".anomaly", 10).await;
    browser.click(".anomaly button.branch").await;
    let (mut exec, r) = tokio::time::timeout(Duration::from_secs(60), run)
        .await
        .expect("the answer reaches the robot")
        .unwrap();
    assert_eq!(r.answer, Some(Answer::Branch), "{r:?}");
    assert_eq!(r.answered_by, "teacher:alice");
    browser.wait_css("#empty", 30).await;

    // The teacher teaches the recovery; once the Switcher retrained, the robot goes on along it.
    let (anomaly, t, ..) = r.anomaly.clone().unwrap();
    let mut teach = TeachClient::connect(&at(&teacher)).await.unwrap();
    teach_recovery(&mut teach, anomaly.clone(), t).await;
    let mut history = HistoryClient::connect(&at(&auditor)).await.unwrap();
    let mut sub = history.subscribe("peg", 0).await.unwrap();
    tokio::time::timeout(Duration::from_secs(300), async {
        while let Some(e) = sub.message().await.unwrap() {
            if e.event_type == "SwitcherRetrained" {
                return;
            }
        }
    })
    .await
    .expect("the Switcher retrains within 5 minutes");
    let b = exec.run(open("run-2"), &mut robot(1), 200).await.unwrap();
    assert!(b.done && b.anomaly.is_none(), "{b:?}");
    assert_eq!(b.final_part, "s1");

    // Signed out, then in as the auditor: the history names the teacher as the actor of the
    // confirmation and of the recovery.
    browser.click("nav button").await;
    browser.wait_css("#token", 10).await;
    assert_eq!(browser.sign_in(&console, &auditor).await, "/history");
    let lines = browser
        .client
        .find_all(Locator::Css("#history tr.line"))
        .await
        .unwrap();
    let mut by_teacher = Vec::new();
    for line in &lines {
        let kind = line.attr("data-kind").await.unwrap().unwrap_or_default();
        let actor = line
            .find(Locator::Css(".actor"))
            .await
            .unwrap()
            .text()
            .await
            .unwrap();
        if actor == "teacher:alice" {
            by_teacher.push(kind);
        }
    }
    for kind in ["AnomalyConfirmed", "BranchAdded", "DemonstrationRecorded"] {
        assert!(
            by_teacher.iter().any(|k| k == kind),
            "{kind}: {by_teacher:?}"
        );
    }
    // The recovery's line links to its frames.
    browser
        .click("#history tr.line[data-kind=BranchAdded] a.frames")
        .await;
    browser.wait_css("#frames img", 10).await;
    assert!(browser.text("h1").await.contains("r1"));

    // The sessions: the branched one with its anomaly marked, the one that went on along the
    // recovery with its switch; each downloads as MCAP.
    browser
        .client
        .goto(&format!("{console}/sessions/run-1"))
        .await
        .unwrap();
    browser.wait_css(".filmstrip .step.anomaly", 10).await;
    browser
        .client
        .goto(&format!("{console}/sessions/run-2"))
        .await
        .unwrap();
    let switch = browser
        .wait_css("#steps tr.step.switch", 10)
        .await
        .text()
        .await
        .unwrap();
    assert!(switch.contains("switch to s1"), "{switch}");
    browser.screenshot("session").await;
    let magic = browser
        .client
        .execute_async(
            "const done = arguments[arguments.length - 1]; \
             fetch('/sessions/run-2/mcap').then(r => r.arrayBuffer()).then(b => \
             done(Array.from(new Uint8Array(b.slice(0, 8)))));",
            vec![],
        )
        .await
        .unwrap();
    assert_eq!(
        magic,
        serde_json::json!([0x89, b'M', b'C', b'A', b'P', b'0', b'\r', b'\n'])
    );

    // The graph, then the slider moved back to version 2 (created, demonstrated): the older
    // graph, without the recovery's part.
    browser
        .client
        .goto(&format!("{console}/tasks/peg"))
        .await
        .unwrap();
    browser.wait_css("#graph svg", 20).await;
    let latest = browser.text("#shown-version").await;
    assert!(browser.text("#graph").await.contains("s1"));
    browser.screenshot("graph").await;
    browser
        .client
        .execute(
            "const s = document.getElementById('version'); s.value = '2'; \
             s.dispatchEvent(new Event('change'));",
            vec![],
        )
        .await
        .unwrap();
    browser
        .client
        .wait()
        .at_most(Duration::from_secs(20))
        .for_url(&format!("{console}/tasks/peg?version=2").parse().unwrap())
        .await
        .unwrap();
    browser.wait_css("#graph svg", 20).await;
    assert_eq!(browser.text("#shown-version").await, "2");
    assert_ne!(latest, "2");
    assert!(!browser.text("#graph").await.contains("s1"));

    // An auditor may not answer; a form without the session's CSRF token is refused.
    let token = csrf(&browser).await;
    let answer = |csrf: &str| serde_json::json!({"csrf": csrf, "task": "peg", "anomaly": anomaly, "kind": "approve"});
    post_form(&browser, "/inbox/answer", answer(&token)).await;
    let refused = browser.wait_css("#refusal", 10).await.text().await.unwrap();
    assert!(refused.contains("may not answer anomalies"), "{refused}");
    browser
        .client
        .goto(&format!("{console}/history"))
        .await
        .unwrap();
    browser.wait_css("nav", 10).await;
    post_form(&browser, "/inbox/answer", answer("")).await;
    let refused = browser.wait_css("#refusal", 10).await.text().await.unwrap();
    assert!(refused.contains("CSRF"), "{refused}");

    browser.client.clone().close().await.unwrap();
    assert!(server.terminate().success());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn console_a_person_signs_in_with_a_client_certificate_and_a_robot_cannot() {
    use common::process::{certificates, run_ok, with_tls, Running};
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    add_principal(&store, "teacher:alice", &["teacher"]);
    add_principal(&store, "robot:arm-1", &["robot"]);
    let certs = dir.path().join("certs");
    certificates(&certs);
    for name in ["teacher:alice", "robot:arm-1"] {
        run_ok(
            std::process::Command::new(common::process::bin())
                .args(["cert", "client", "--dir"])
                .arg(&certs)
                .args(["--name", name]),
        );
    }
    let identity = |name: &str| {
        let file = name.replace(':', "-");
        let read = |f: String| std::fs::read(certs.join(f)).unwrap();
        Some((
            read(format!("client-{file}.pem")),
            read(format!("client-{file}-key.pem")),
        ))
    };
    let ca = std::fs::read(certs.join("ca.pem")).unwrap();
    let (port, web) = (free_port(), free_port());
    let mut serve = std::process::Command::new(common::process::bin());
    serve.arg("serve").arg("--store").arg(&store);
    with_tls(&mut serve, &certs)
        .arg("--client-ca")
        .arg(certs.join("ca.pem"))
        .args(["--listen", &format!("127.0.0.1:{port}")])
        .args(["--web", &format!("127.0.0.1:{web}")])
        .env("RUST_LOG", "warn");
    let mut server = Running(serve.spawn().unwrap());
    server.wait_listening(web);

    use common::http::{get, post, tls};
    // The sign-in page offers the certificate's principal; its form carries the nonce.
    let sign_in_as = |name: &'static str| {
        let ca = ca.clone();
        let identity = identity(name);
        async move {
            let form = tls(web, &ca, identity.clone(), &get("/signin", "")).await;
            assert_eq!(form.status, 200, "{form:?}");
            let offer = format!("Sign in as {name} with your certificate");
            assert!(form.body.contains(&offer), "{form:?}");
            let nonce = form.cookie("seeswitch_signin").expect("the form's cookie");
            let cookie = format!("seeswitch_signin={nonce}");
            let sent = post("/signin/certificate", &cookie, &format!("nonce={nonce}"));
            tls(web, &ca, identity, &sent).await
        }
    };
    let signed_in = sign_in_as("teacher:alice").await;
    assert_eq!(signed_in.status, 303, "{signed_in:?}");
    let head = &signed_in.head;
    assert!(head.contains("location: /inbox"), "{head}");
    for attribute in ["HttpOnly", "SameSite=Strict", "Secure"] {
        assert!(head.contains(attribute), "{head}");
    }
    let session = signed_in.cookie("seeswitch_session").expect("a session");
    let cookie = format!("seeswitch_session={session}");
    let inbox = tls(web, &ca, identity("teacher:alice"), &get("/inbox", &cookie)).await;
    assert_eq!(inbox.status, 200);
    assert!(
        inbox.body.contains("teacher:alice") && inbox.body.contains("Anomalies"),
        "{inbox:?}"
    );
    // The session is good only where the certificate is presented.
    for other in [None, identity("robot:arm-1")] {
        let elsewhere = tls(web, &ca, other, &get("/inbox", &cookie)).await;
        assert_eq!(elsewhere.status, 303, "{elsewhere:?}");
        assert!(
            elsewhere.head.contains("location: /signin"),
            "{elsewhere:?}"
        );
    }

    // Without a certificate there is nothing to sign in with but a token.
    let form = tls(web, &ca, None, &get("/signin", "")).await;
    assert!(!form.body.contains("with your certificate"), "{form:?}");
    let nonce = form.cookie("seeswitch_signin").unwrap();
    let cookie = format!("seeswitch_signin={nonce}");
    let sent = post("/signin/certificate", &cookie, &format!("nonce={nonce}"));
    let refused = tls(web, &ca, None, &sent).await;
    assert_eq!(refused.status, 401);
    assert!(
        refused
            .body
            .contains("no client certificate naming a principal"),
        "{refused:?}"
    );

    // A robot's certificate names a principal, which is not a person.
    let robot = sign_in_as("robot:arm-1").await;
    assert_eq!(robot.status, 403);
    assert!(
        robot.body.contains("robots cannot use the console"),
        "{robot:?}"
    );
    assert!(server.terminate().success());
}

//! A real browser for the console's tests: Debian's headless Chromium driven over WebDriver
//! (`chromedriver`, which `.ci/setup.sh` installs) with fantoccini.

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use fantoccini::wd::Capabilities;
use fantoccini::{Client, ClientBuilder, Locator};

use super::process::{free_port, Running};

/// A chromedriver child process and a browser session on it.
pub struct Browser {
    pub client: Client,
    _driver: Running,
    _profile: tempfile::TempDir,
}

impl Browser {
    /// Starts chromedriver and a headless Chromium with a fresh profile.
    pub async fn start() -> Browser {
        assert!(
            Path::new("/usr/bin/chromedriver").is_file(),
            "/usr/bin/chromedriver is missing: run .ci/setup.sh (it installs Debian's chromium \
             and chromium-driver)"
        );
        let port = free_port();
        let mut driver = Running(
            Command::new("/usr/bin/chromedriver")
                .arg(format!("--port={port}"))
                .stdout(std::process::Stdio::null())
                .spawn()
                .unwrap(),
        );
        driver.wait_listening(port);
        let profile = tempfile::tempdir().unwrap();
        let args = [
            "--headless=new".to_string(),
            "--no-sandbox".into(),
            "--disable-gpu".into(),
            "--disable-quic".into(),
            "--no-first-run".into(),
            "--disable-background-networking".into(),
            "--disable-component-update".into(),
            "--disable-sync".into(),
            "--disable-dev-shm-usage".into(),
            "--window-size=1280,1000".into(),
            format!("--user-data-dir={}", profile.path().display()),
        ];
        let mut caps = Capabilities::new();
        caps.insert(
            "goog:chromeOptions".into(),
            serde_json::json!({ "binary": "/usr/bin/chromium", "args": args }),
        );
        let connector = hyper_util::client::legacy::connect::HttpConnector::new();
        let client = ClientBuilder::new(connector)
            .capabilities(caps)
            .connect(&format!("http://127.0.0.1:{port}"))
            .await
            .expect("chromedriver starts a Chromium session");
        Browser {
            client,
            _driver: driver,
            _profile: profile,
        }
    }

    /// The element matching CSS `selector`, waiting up to `secs` for it.
    pub async fn wait_css(&self, selector: &str, secs: u64) -> fantoccini::elements::Element {
        self.client
            .wait()
            .at_most(Duration::from_secs(secs))
            .for_element(Locator::Css(selector))
            .await
            .unwrap_or_else(|e| panic!("no {selector} within {secs} s: {e}"))
    }

    /// The text of the element matching `selector`.
    pub async fn text(&self, selector: &str) -> String {
        self.client
            .find(Locator::Css(selector))
            .await
            .unwrap_or_else(|e| panic!("no {selector}: {e}"))
            .text()
            .await
            .unwrap()
    }

    /// Clicks the element matching CSS `selector`.
    pub async fn click(&self, selector: &str) {
        self.client
            .find(Locator::Css(selector))
            .await
            .unwrap_or_else(|e| panic!("no {selector}: {e}"))
            .click()
            .await
            .unwrap();
    }

    /// Types `token` into the sign-in form at `console` and sends it.
    pub async fn submit_token(&self, console: &str, token: &str) {
        self.client
            .goto(&format!("{console}/signin"))
            .await
            .unwrap();
        let field = self.wait_css("#token", 10).await;
        field.send_keys(token).await.unwrap();
        self.click("#signin").await;
    }

    /// Signs in at `console` with `token`; returns the page it lands on.
    pub async fn sign_in(&self, console: &str, token: &str) -> String {
        self.submit_token(console, token).await;
        self.wait_css("nav .who", 10).await;
        self.client.current_url().await.unwrap().path().to_string()
    }

    /// A screenshot, into `target/console/NAME.png` — and `docs/console/NAME.png` when
    /// `SEESWITCH_WRITE_SCREENSHOTS=1` (how the docs' pictures are made).
    pub async fn screenshot(&self, name: &str) {
        let png = self.client.screenshot().await.unwrap();
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let mut dirs = vec![root.join("target/console")];
        if std::env::var("SEESWITCH_WRITE_SCREENSHOTS").as_deref() == Ok("1") {
            dirs.push(root.join("docs/console"));
        }
        for dir in dirs {
            std::fs::create_dir_all(&dir).unwrap();
            std::fs::write(dir.join(format!("{name}.png")), &png).unwrap();
        }
    }
}

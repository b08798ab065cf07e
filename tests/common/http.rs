//! One HTTP/1.1 request to the console on loopback, plaintext or over TLS, its answer read to
//! the end (`Connection: close`): a browser's request without a browser, for what a browser
//! cannot easily do in a test (present a client certificate, outlive a server restart).

use std::sync::Arc;

use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};
use tokio_rustls::rustls::pki_types::pem::PemObject;
use tokio_rustls::rustls::pki_types::{CertificateDer, PrivateKeyDer, ServerName};
use tokio_rustls::rustls::{ClientConfig, RootCertStore};

/// The console's answer.
#[derive(Debug)]
pub struct Answer {
    /// Its status code.
    pub status: u16,
    /// The status line and headers.
    pub head: String,
    /// The body.
    pub body: String,
}

impl Answer {
    /// The value of cookie `name` the answer sets.
    pub fn cookie(&self, name: &str) -> Option<String> {
        self.head
            .lines()
            .filter_map(|l| l.strip_prefix("set-cookie: "))
            .find_map(|c| c.strip_prefix(&format!("{name}=")))
            .map(|c| c.split(';').next().unwrap().to_string())
    }
}

/// `GET path` with `cookie`.
pub fn get(path: &str, cookie: &str) -> String {
    format!(
        "GET {path} HTTP/1.1\r\nHost: localhost\r\nCookie: {cookie}\r\nConnection: close\r\n\r\n"
    )
}

/// `POST path` of the form `body` with `cookie`.
pub fn post(path: &str, cookie: &str, body: &str) -> String {
    format!(
        "POST {path} HTTP/1.1\r\nHost: localhost\r\nCookie: {cookie}\r\nContent-Type: \
         application/x-www-form-urlencoded\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    )
}

async fn exchange(mut io: impl AsyncRead + AsyncWrite + Unpin, request: &str) -> Answer {
    io.write_all(request.as_bytes()).await.unwrap();
    let mut answer = Vec::new();
    // A TLS peer may close without close_notify: what arrived is the answer.
    let _ = io.read_to_end(&mut answer).await;
    let answer = String::from_utf8_lossy(&answer).to_string();
    let (head, body) = answer.split_once("\r\n\r\n").unwrap_or((&answer, ""));
    let status = head.split(' ').nth(1).unwrap().parse().unwrap();
    Answer {
        status,
        head: head.to_string(),
        body: body.to_string(),
    }
}

/// `request` to the plaintext console on 127.0.0.1:`port`.
pub async fn plain(port: u16, request: &str) -> Answer {
    let tcp = tokio::net::TcpStream::connect(("127.0.0.1", port))
        .await
        .unwrap();
    exchange(tcp, request).await
}

/// `request` to the console over TLS on 127.0.0.1:`port` (its certificate names
/// `localhost`, signed by `ca`), presenting the client certificate `identity` (certificate
/// and key, PEM) if given.
pub async fn tls(
    port: u16,
    ca: &[u8],
    identity: Option<(Vec<u8>, Vec<u8>)>,
    request: &str,
) -> Answer {
    let mut roots = RootCertStore::empty();
    for c in CertificateDer::pem_slice_iter(ca) {
        roots.add(c.unwrap()).unwrap();
    }
    let config = ClientConfig::builder().with_root_certificates(roots);
    let config = match identity {
        Some((cert, key)) => {
            let chain = CertificateDer::pem_slice_iter(&cert)
                .collect::<Result<Vec<_>, _>>()
                .unwrap();
            let key = PrivateKeyDer::from_pem_slice(&key).unwrap();
            config.with_client_auth_cert(chain, key).unwrap()
        }
        None => config.with_no_client_auth(),
    };
    let tcp = tokio::net::TcpStream::connect(("127.0.0.1", port))
        .await
        .unwrap();
    let name = ServerName::try_from("localhost").unwrap();
    let stream = tokio_rustls::TlsConnector::from(Arc::new(config))
        .connect(name, tcp)
        .await
        .unwrap();
    exchange(stream, request).await
}

/// Signs in to the plaintext console on `port` with `token`: the session's cookie.
pub async fn sign_in(port: u16, token: &str) -> String {
    let form = plain(port, &get("/signin", "")).await;
    let nonce = form.cookie("seeswitch_signin").expect("the form's cookie");
    let body = format!("nonce={nonce}&token={token}");
    let cookie = format!("seeswitch_signin={nonce}");
    let signed_in = plain(port, &post("/signin", &cookie, &body)).await;
    assert_eq!(signed_in.status, 303, "{signed_in:?}");
    let session = signed_in.cookie("seeswitch_session").expect("a session");
    format!("seeswitch_session={session}")
}

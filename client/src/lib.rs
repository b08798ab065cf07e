//! See & Switch client library: typed clients of the `seeswitch.v1` services.
//!
//! The executor drives a [`Robot`] through an execution session; the teaching client creates
//! tasks and streams demonstrations; the history client reads and follows the log. Each
//! connects to an [`Endpoint`]: every call carries the principal's bearer token, or, on a
//! mutual-TLS server, the connection's client certificate names the principal.

pub mod execute;
pub mod graph_view;
pub mod history;
pub mod supervise;
pub mod teach;

pub use execute::{Answer, ExecutionReport, Executor, Reconnect, Robot, Sensed, MAX_BACKOFF};
pub use history::HistoryClient;
pub use supervise::{Answered, Supervisor, User};
pub use teach::{GraphAt, TeachClient};

/// The `seeswitch.v1` principals API, for admins (the raw generated client over a [`Connection`]).
pub type PrincipalsClient = seeswitch_proto::v1::principals_client::PrincipalsClient<Connection>;

/// Why a client call failed.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// Could not reach the server.
    #[error("cannot connect to {addr}: {source} (is `seeswitch serve` running there?)")]
    Connect {
        /// The address tried.
        addr: String,
        /// The transport's error.
        #[source]
        source: tonic::transport::Error,
    },
    /// A malformed argument (address, token).
    #[error("{0}")]
    Invalid(String),
    /// The robot failed (sensing or commanding).
    #[error("robot: {0}")]
    Robot(Box<dyn std::error::Error + Send + Sync>),
    /// No teacher answered an anomaly within the executor's answer timeout.
    #[error("no teacher answered the anomaly within {waited:?}: answer it through Teaching.AnswerAnomaly (or the console), or run a supervisor")]
    NoAnswer {
        /// How long the robot held.
        waited: std::time::Duration,
    },
    /// The server answered with an error status.
    #[error("server said {}: {}", .0.code(), .0.message())]
    Status(#[from] tonic::Status),
}

/// Where a client connects and as whom: the server's address, a principal's bearer token
/// (or its client certificate alone), and TLS (required unless the server listens on
/// plaintext loopback).
#[derive(Clone)]
pub struct Endpoint {
    addr: String,
    /// `None`: no token is sent; the client certificate names the principal.
    token: Option<String>,
    tls: Option<ClientTls>,
}

/// TLS of a client: which CA signs the server's certificate, and optionally the client's own
/// certificate for servers that require mutual TLS. All PEM-encoded.
#[derive(Clone)]
pub struct ClientTls {
    /// The CA certificate the server's certificate must chain to.
    pub ca_pem: Vec<u8>,
    /// The name the server's certificate must carry; `None`: the address's host.
    pub domain: Option<String>,
    /// The client's certificate and key (mutual TLS).
    pub identity: Option<(Vec<u8>, Vec<u8>)>,
}

impl Endpoint {
    /// `addr` (e.g. `http://127.0.0.1:50051`, or `https://…` with [`Endpoint::with_tls`]) as
    /// the principal whose bearer `token` this is.
    pub fn new(addr: impl Into<String>, token: impl Into<String>) -> Self {
        Endpoint {
            addr: addr.into(),
            token: Some(token.into()),
            tls: None,
        }
    }

    /// `addr` over mutual TLS as the principal that the client certificate of `tls` names
    /// (`seeswitch cert client --name`): no token is sent.
    pub fn certificate(addr: impl Into<String>, tls: ClientTls) -> Self {
        Endpoint {
            addr: addr.into(),
            token: None,
            tls: Some(tls),
        }
    }

    /// The same over TLS.
    pub fn with_tls(mut self, tls: ClientTls) -> Self {
        self.tls = Some(tls);
        self
    }

    /// The server's address.
    pub fn addr(&self) -> &str {
        &self.addr
    }
}

/// Adds the principal's bearer token, if it has one, to every call of a channel.
#[derive(Clone)]
pub struct Credentials(Option<tonic::metadata::MetadataValue<tonic::metadata::Ascii>>);

impl tonic::service::Interceptor for Credentials {
    fn call(&mut self, mut r: tonic::Request<()>) -> Result<tonic::Request<()>, tonic::Status> {
        if let Some(bearer) = &self.0 {
            r.metadata_mut().insert("authorization", bearer.clone());
        }
        Ok(r)
    }
}

/// A channel whose calls carry the endpoint's credentials.
pub type Connection =
    tonic::service::interceptor::InterceptedService<tonic::transport::Channel, Credentials>;

/// Connects to `endpoint`: TLS if configured, every call authenticated with its token (or by
/// its client certificate alone).
pub async fn connect(endpoint: &Endpoint) -> Result<Connection, ClientError> {
    let (e, bearer) = transport(endpoint)?;
    let channel = e.connect().await.map_err(|source| ClientError::Connect {
        addr: endpoint.addr.clone(),
        source,
    })?;
    Ok(tonic::service::interceptor::InterceptedService::new(
        channel,
        Credentials(bearer),
    ))
}

/// Like [`connect`], but connects on first use (and again after a drop): for a server that
/// may be down now, such as another server over the same log to fail over to.
pub fn connect_lazy(endpoint: &Endpoint) -> Result<Connection, ClientError> {
    let (e, bearer) = transport(endpoint)?;
    Ok(tonic::service::interceptor::InterceptedService::new(
        e.connect_lazy(),
        Credentials(bearer),
    ))
}

/// The transport endpoint of `endpoint` (TLS if configured) and its bearer header.
fn transport(
    endpoint: &Endpoint,
) -> Result<
    (
        tonic::transport::Endpoint,
        Option<tonic::metadata::MetadataValue<tonic::metadata::Ascii>>,
    ),
    ClientError,
> {
    let addr = endpoint.addr.clone();
    let mut e = tonic::transport::Channel::from_shared(addr.clone())
        .map_err(|e| ClientError::Invalid(format!("address {addr:?}: {e}")))?;
    if let Some(tls) = &endpoint.tls {
        let mut config = tonic::transport::ClientTlsConfig::new()
            .ca_certificate(tonic::transport::Certificate::from_pem(&tls.ca_pem));
        if let Some(d) = &tls.domain {
            config = config.domain_name(d.clone());
        }
        if let Some((cert, key)) = &tls.identity {
            config = config.identity(tonic::transport::Identity::from_pem(cert, key));
        }
        e = e
            .tls_config(config)
            .map_err(|source| ClientError::Connect {
                addr: addr.clone(),
                source,
            })?;
    }
    let bearer = endpoint
        .token
        .as_ref()
        .map(|t| format!("Bearer {t}").parse())
        .transpose()
        .map_err(|_| ClientError::Invalid("the token must be printable ASCII".into()))?;
    Ok((e, bearer))
}

//! `seeswitch cert …`: a local certificate authority and the certificates a lab needs, so the
//! server can listen on TLS (and require client certificates) without outside infrastructure.

use std::path::{Path, PathBuf};

use anyhow::Context;
use rcgen::{
    string::Ia5String, BasicConstraints, CertificateParams, DistinguishedName, DnType,
    ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair, KeyUsagePurpose, SanType,
};

/// The CA's subject; a client certificate made later is signed under the same name.
const CA_NAME: &str = "See & Switch local CA";

/// `cert` subcommands.
#[derive(clap::Subcommand)]
pub enum CertCommand {
    /// Make a CA (ca.pem, ca-key.pem) and a server certificate signed by it (server.pem,
    /// server-key.pem) in DIR. Give ca.pem to clients; keep the keys private.
    Init {
        /// Directory to write to (created if missing; existing files are not overwritten).
        #[arg(long)]
        dir: PathBuf,
        /// Names and addresses clients reach the server by (repeat the flag).
        #[arg(long = "host", default_values = ["localhost", "127.0.0.1"])]
        hosts: Vec<String>,
        /// Validity in days.
        #[arg(long, default_value_t = 365)]
        days: i64,
    },
    /// Make a client certificate for mutual TLS (client-NAME.pem, client-NAME-key.pem), signed
    /// by the CA in DIR. It names principal NAME (subject alternative name URI
    /// `seeswitch:principal:NAME`, common name NAME): a server with `--client-ca` takes it as
    /// that principal's credential, with or without its token.
    Client {
        /// Directory holding ca.pem and ca-key.pem.
        #[arg(long)]
        dir: PathBuf,
        /// The principal, e.g. `robot:fr3-1`.
        #[arg(long)]
        name: String,
        /// Validity in days.
        #[arg(long, default_value_t = 365)]
        days: i64,
    },
}

/// Runs a `cert` subcommand.
pub fn run(c: CertCommand) -> anyhow::Result<()> {
    match c {
        CertCommand::Init { dir, hosts, days } => init(&dir, hosts, days),
        CertCommand::Client { dir, name, days } => client(&dir, &name, days),
    }
}

fn validity(p: &mut CertificateParams, days: i64) -> anyhow::Result<()> {
    anyhow::ensure!(days > 0, "--days must be at least 1");
    let now = time::OffsetDateTime::now_utc();
    // An hour back: machines of one lab disagree about the time by a little.
    p.not_before = now - time::Duration::hours(1);
    p.not_after = now + time::Duration::days(days);
    Ok(())
}

fn ca_params() -> CertificateParams {
    let mut p = CertificateParams::default();
    p.distinguished_name = DistinguishedName::new();
    p.distinguished_name.push(DnType::CommonName, CA_NAME);
    p.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    p.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    p
}

/// Writes `text` to `path`, refusing to replace an existing file (a CA key is not to be lost).
fn write_new(path: &Path, text: &str, private: bool) -> anyhow::Result<()> {
    use std::io::Write;
    let mut o = std::fs::OpenOptions::new();
    o.write(true).create_new(true);
    if private {
        use std::os::unix::fs::OpenOptionsExt;
        o.mode(0o600);
    }
    let mut f = o.open(path).with_context(|| {
        format!(
            "cannot create {} (if it exists, remove it or pick another --dir)",
            path.display()
        )
    })?;
    f.write_all(text.as_bytes())?;
    println!("wrote {}", path.display());
    Ok(())
}

fn init(dir: &Path, hosts: Vec<String>, days: i64) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let ca_key = KeyPair::generate()?;
    let mut ca = ca_params();
    validity(&mut ca, days)?;
    let ca_cert = ca.self_signed(&ca_key)?;

    let mut server = CertificateParams::new(hosts.clone())
        .context("--host must be DNS names or IP addresses")?;
    server.distinguished_name.push(
        DnType::CommonName,
        hosts.first().cloned().unwrap_or_default(),
    );
    server.extended_key_usages = vec![ExtendedKeyUsagePurpose::ServerAuth];
    validity(&mut server, days)?;
    let server_key = KeyPair::generate()?;
    let issuer = Issuer::new(ca, &ca_key);
    let server_cert = server.signed_by(&server_key, &issuer)?;

    write_new(&dir.join("ca.pem"), &ca_cert.pem(), false)?;
    write_new(&dir.join("ca-key.pem"), &ca_key.serialize_pem(), true)?;
    write_new(&dir.join("server.pem"), &server_cert.pem(), false)?;
    write_new(
        &dir.join("server-key.pem"),
        &server_key.serialize_pem(),
        true,
    )?;
    Ok(())
}

fn client(dir: &Path, name: &str, days: i64) -> anyhow::Result<()> {
    let key_path = dir.join("ca-key.pem");
    let pem = std::fs::read_to_string(&key_path).with_context(|| {
        format!(
            "reading {} (make the CA first: seeswitch cert init --dir {})",
            key_path.display(),
            dir.display()
        )
    })?;
    let ca_key = KeyPair::from_pem(&pem).context("ca-key.pem is not a private key")?;
    // The issuer is named as the CA was: the CA certificate itself need not be parsed.
    let issuer = Issuer::new(ca_params(), &ca_key);
    seeswitch_server::principals::check_name(name)?;
    let uri = seeswitch_server::principals::certificate_uri(name);
    let uri = Ia5String::try_from(uri.as_str()).with_context(|| {
        format!("{name:?}: a certificate names principals in ASCII only; pick an ASCII name")
    })?;
    let mut p = CertificateParams::default();
    // The URI is what the server reads; the common name is for people reading the file.
    p.subject_alt_names = vec![SanType::URI(uri)];
    p.distinguished_name.push(DnType::CommonName, name);
    p.extended_key_usages = vec![ExtendedKeyUsagePurpose::ClientAuth];
    validity(&mut p, days)?;
    let key = KeyPair::generate()?;
    let cert = p.signed_by(&key, &issuer)?;
    let file = name.replace(['/', ':'], "-");
    write_new(&dir.join(format!("client-{file}.pem")), &cert.pem(), false)?;
    write_new(
        &dir.join(format!("client-{file}-key.pem")),
        &key.serialize_pem(),
        true,
    )?;
    Ok(())
}

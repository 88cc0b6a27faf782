//! `serve --tls-cert --tls-key`: both listeners speak TLS only; the CLI (`--tls-ca`), the
//! supervised local workers and an HTTPS client work through it, cleartext clients do not,
//! and a bad certificate or key stops `serve` naming the file.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio_rustls::rustls;

use crate::helpers::*;

/// A self-signed certificate for `localhost` and 127.0.0.1 in `dir`: (cert, key) paths.
fn self_signed(dir: &Path) -> (PathBuf, PathBuf) {
    let c =
        rcgen::generate_simple_self_signed(vec!["localhost".into(), "127.0.0.1".into()]).unwrap();
    let (cert, key) = (dir.join("cert.pem"), dir.join("key.pem"));
    std::fs::write(&cert, c.cert.pem()).unwrap();
    std::fs::write(&key, c.signing_key.serialize_pem()).unwrap();
    (cert, key)
}

/// One HTTPS GET (HTTP/1.1) trusting only `ca`: status line and body.
async fn https_get(addr: &str, path: &str, ca: &Path) -> (String, String) {
    use rustls::pki_types::CertificateDer;
    use rustls::pki_types::pem::PemObject;
    let mut roots = rustls::RootCertStore::empty();
    for c in CertificateDer::pem_file_iter(ca).unwrap() {
        roots.add(c.unwrap()).unwrap();
    }
    #[allow(deprecated)] // the provider the server uses (server/src/tls.rs says why)
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let config = rustls::ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .unwrap()
        .with_root_certificates(roots)
        .with_no_client_auth();
    let tcp = tokio::net::TcpStream::connect(addr).await.unwrap();
    let name = rustls::pki_types::ServerName::try_from("localhost").unwrap();
    let mut tls = tokio_rustls::TlsConnector::from(Arc::new(config))
        .connect(name, tcp)
        .await
        .unwrap();
    let req = format!("GET {path} HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n");
    tls.write_all(req.as_bytes()).await.unwrap();
    let mut raw = vec![];
    // A peer that closes without close_notify is fine here: the whole response is in.
    let _ = tls.read_to_end(&mut raw).await;
    let raw = String::from_utf8_lossy(&raw).into_owned();
    let (head, body) = raw.split_once("\r\n\r\n").unwrap_or((&raw, ""));
    (
        head.lines().next().unwrap_or("").to_string(),
        body.to_string(),
    )
}

#[tokio::test]
async fn a_tls_server_trains_for_the_cli_over_https_and_refuses_cleartext() {
    let certs = tempfile::tempdir().unwrap();
    let (cert, key) = self_signed(certs.path());
    let s = spawn_server(ServeOpts {
        workers: 1,
        extra: vec![
            "--tls-cert".into(),
            cert.to_str().unwrap().into(),
            "--tls-key".into(),
            key.to_str().unwrap().into(),
        ],
        ..Default::default()
    })
    .await;
    assert!(s.grpc.starts_with("https://"), "{}", s.grpc);
    let api_key = s.tenant("tls", 1, 10);
    let spec = s.dir.path().join("tiny.toml");
    std::fs::write(
        &spec,
        "name = \"tls-tiny\"\nalgorithm = \"ppo\"\nbudget_env_steps = 128\neval_interval = 0\n\
         eval_episodes = 1\n[env]\nmax_steps = 50\n\
         [networks]\npolicy = { layers = 1, units = 16 }\ncritic = { layers = 1, units = 16 }\n\
         [ppo]\nrollout_steps = 64\nnum_minibatches = 2\nupdate_epochs = 1\n",
    )
    .unwrap();
    let cli = |args: &[&str]| {
        Command::new(BIN)
            .args(args)
            .env("COALITION_SERVER", &s.grpc)
            .env("COALITION_KEY", &api_key)
            .env("COALITION_TLS_CA", &cert)
            .output()
            .unwrap()
    };
    let out = cli(&["submit", spec.to_str().unwrap(), "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let id = v["id"].as_str().unwrap().to_string();
    // The supervised worker dials the server over TLS too, or the run never ends.
    let watched = cli(&["watch", &id]);
    let watched_out = String::from_utf8_lossy(&watched.stdout);
    assert!(
        watched_out.contains("succeeded after 128 env steps"),
        "{watched_out} / {}",
        String::from_utf8_lossy(&watched.stderr)
    );
    let policy = s.dir.path().join("tls.safetensors");
    let got = cli(&["download", &id, "-o", policy.to_str().unwrap()]);
    assert!(
        got.status.success(),
        "{}",
        String::from_utf8_lossy(&got.stderr)
    );
    assert!(std::fs::metadata(&policy).unwrap().len() > 0);

    // The dashboard over HTTPS, verified against the same certificate.
    let (status, body) = https_get(&s.http, &format!("/api/v1/experiments/{id}"), &cert).await;
    assert!(status.contains("401"), "{status}: {body}");
    let (status, body) = https_get(&s.http, "/healthz", &cert).await;
    assert!(status.contains("200"), "{status}: {body}");

    // Cleartext is refused on both ports.
    let plain_grpc = s.grpc.replace("https://", "http://");
    let plain = Command::new(BIN)
        .args(["list", "--server", &plain_grpc])
        .env("COALITION_KEY", &api_key)
        .output()
        .unwrap();
    assert!(
        !plain.status.success(),
        "a cleartext gRPC client got an answer"
    );
    let mut tcp = tokio::net::TcpStream::connect(&s.http).await.unwrap();
    tcp.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n")
        .await
        .unwrap();
    let mut raw = vec![];
    let _ = tcp.read_to_end(&mut raw).await;
    assert!(
        !String::from_utf8_lossy(&raw).contains("200 OK"),
        "a cleartext HTTP client got an answer"
    );
    // Without the CA the certificate is not trusted (it is self-signed).
    let untrusted = Command::new(BIN)
        .args(["list", "--server", &s.grpc])
        .env("COALITION_KEY", &api_key)
        .env_remove("COALITION_TLS_CA")
        .output()
        .unwrap();
    assert!(!untrusted.status.success());
}

#[test]
fn serve_stops_naming_a_missing_certificate_or_a_key_that_does_not_fit() {
    let dir = tempfile::tempdir().unwrap();
    let (cert, _) = self_signed(dir.path());
    let other = tempfile::tempdir().unwrap();
    let (_, wrong_key) = self_signed(other.path());
    let serve = |cert: &Path, key: &Path| {
        Command::new(BIN)
            .args([
                "serve",
                "--grpc-addr",
                "127.0.0.1:0",
                "--http-addr",
                "127.0.0.1:0",
            ])
            .args(["--workers", "0", "--data"])
            .arg(dir.path().join("data"))
            .arg("--tls-cert")
            .arg(cert)
            .arg("--tls-key")
            .arg(key)
            .output()
            .unwrap()
    };
    let missing = dir.path().join("missing.pem");
    let out = serve(&missing, &wrong_key);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("missing.pem"), "{err}");
    let out = serve(&cert, &wrong_key);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("does not fit"), "{err}");
}

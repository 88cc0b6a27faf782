//! gRPC endpoints of workers and clients: `http://` in the clear, `https://` over TLS, the
//! server's certificate verified against a CA file (PEM) when one is given, else against the
//! system's roots.

use std::path::PathBuf;

use tonic::transport::{Certificate, ClientTlsConfig, Endpoint};

/// How to verify a TLS server (`https://` addresses only).
#[derive(Debug, Clone, Default)]
pub struct TlsClient {
    /// CA certificate(s), PEM, that signed the server's certificate (a self-signed certificate
    /// is its own CA). None: the system's roots.
    pub ca: Option<PathBuf>,
    /// The name the certificate must carry, when it is not the address's host (a worker
    /// dialling `127.0.0.1` of a server whose certificate names `coalition.lab.example`).
    pub domain: Option<String>,
}

impl TlsClient {
    /// Whether any TLS option was given.
    pub fn is_set(&self) -> bool {
        self.ca.is_some() || self.domain.is_some()
    }
}

/// The endpoint of `addr` (`http://host:port` or `https://host:port`); an error that says
/// what is wrong with the address or the TLS options.
pub fn endpoint(addr: &str, tls: &TlsClient) -> Result<Endpoint, String> {
    let ep = Endpoint::from_shared(addr.to_string())
        .map_err(|_| format!("bad server address `{addr}`"))?;
    if !addr.starts_with("https://") {
        if tls.is_set() {
            return Err(format!(
                "TLS options were given but `{addr}` is not an https:// address"
            ));
        }
        return Ok(ep);
    }
    let mut cfg = ClientTlsConfig::new();
    cfg = match &tls.ca {
        Some(path) => {
            let pem = std::fs::read(path)
                .map_err(|e| format!("reading the TLS CA file {}: {e}", path.display()))?;
            cfg.ca_certificate(Certificate::from_pem(pem))
        }
        None => cfg.with_native_roots(),
    };
    if let Some(d) = &tls.domain {
        cfg = cfg.domain_name(d.clone());
    }
    ep.tls_config(cfg)
        .map_err(|e| format!("TLS configuration for `{addr}`: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tls_options_on_a_cleartext_address_are_refused() {
        let tls = TlsClient {
            ca: Some("ca.pem".into()),
            domain: None,
        };
        let e = endpoint("http://127.0.0.1:1", &tls).unwrap_err();
        assert!(e.contains("not an https:// address"), "{e}");
        assert!(endpoint("http://127.0.0.1:1", &TlsClient::default()).is_ok());
    }

    #[test]
    fn a_missing_ca_file_is_named() {
        let tls = TlsClient {
            ca: Some("/nonexistent/ca.pem".into()),
            domain: None,
        };
        let e = endpoint("https://127.0.0.1:1", &tls).unwrap_err();
        assert!(e.contains("/nonexistent/ca.pem"), "{e}");
    }
}

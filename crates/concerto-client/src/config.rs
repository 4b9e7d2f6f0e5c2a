//! Where the learner is and how to prove who we are.

use std::path::Path;
use std::time::Duration;

use crate::ClientError;

/// TLS towards the learner: the PEM certificate(s) of the CA that signed the learner's
/// certificate, and the name to check it against (default: the URL's host).
#[derive(Clone, Debug)]
pub struct ClientTls {
    pub ca_pem: Vec<u8>,
    pub domain: Option<String>,
}

/// Everything needed to reach a learner.
#[derive(Clone, Debug)]
pub struct ClientConfig {
    /// `http://host:port`, or `https://host:port` with [`ClientConfig::tls`].
    pub url: String,
    /// Sent as `authorization: Bearer <token>` with every call.
    pub token: Option<String>,
    pub tls: Option<ClientTls>,
    /// Deadline of each unary call and of each message of a download.
    pub rpc_deadline: Duration,
    /// Deadline of a TCP (and TLS) connect.
    pub connect_timeout: Duration,
}

impl ClientConfig {
    /// Plain-text connection without a token, 10 s call deadlines, 3 s connect timeout.
    pub fn new(url: impl Into<String>) -> Self {
        Self {
            url: url.into(),
            token: None,
            tls: None,
            rpc_deadline: Duration::from_secs(10),
            connect_timeout: Duration::from_secs(3),
        }
    }

    /// Reads the token (first line, trimmed) and the CA certificate from files, as the command
    /// line gives them (a token on the command line would be visible in `ps`).
    pub fn with_files(
        mut self,
        token_file: Option<&Path>,
        tls_ca: Option<&Path>,
        tls_domain: Option<String>,
    ) -> Result<Self, ClientError> {
        if let Some(p) = token_file {
            self.token = Some(read_token(p)?);
        }
        if let Some(p) = tls_ca {
            let ca_pem = std::fs::read(p).map_err(|source| ClientError::File {
                path: p.display().to_string(),
                source,
            })?;
            self.tls = Some(ClientTls {
                ca_pem,
                domain: tls_domain,
            });
        } else if tls_domain.is_some() {
            return Err(ClientError::Config(
                "a TLS domain needs a CA certificate (--tls-ca)".into(),
            ));
        }
        Ok(self)
    }
}

/// The first line of a token file, trimmed; an empty token is an error, not "no token".
pub fn read_token(p: &Path) -> Result<String, ClientError> {
    let text = std::fs::read_to_string(p).map_err(|source| ClientError::File {
        path: p.display().to_string(),
        source,
    })?;
    let token = text.lines().next().unwrap_or("").trim().to_string();
    if token.is_empty() {
        return Err(ClientError::Config(format!(
            "token file {} is empty",
            p.display()
        )));
    }
    Ok(token)
}

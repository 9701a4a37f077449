//! Bearer-token authentication. With `--auth-token-file`, every RewardCritic
//! call needs `authorization: Bearer <token>` with a token from the file; the
//! caller's identity is the SHA-256 of its token (tokens are never stored).
//! Without it, every caller is the same anonymous tenant.
//!
//! The file is read again on [`Auth::reload`] (the server calls it on SIGHUP):
//! new tokens work from the next call, removed ones are refused from the next
//! call, and open streams of a removed token are closed ([`Auth::changes`]). A
//! file that cannot be read or holds no token keeps the tokens in force.
//!
//! With `--tls-client-ca` (mutual TLS), a call without a bearer token (every
//! call, when there is no token file) is identified by its client certificate
//! instead: the tenant is the SHA-256 of `x509:` and the certificate's identity
//! ([`certificate_identity`]), so a certificate and a token never share a tenant.

use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::sync::{Arc, RwLock};

use sha2::{Digest, Sha256};
use tokio::sync::watch;
use tonic::{Request, Status};

/// The caller's identity, put into each request's extensions by [`Auth`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Tenant {
    /// Owner id of its sessions: a SHA-256 in hex (empty without auth).
    pub id: String,
    /// Identified by a client certificate, not a token (a token reload never removes it).
    pub by_certificate: bool,
}

/// The interceptor; cheap to clone (clones share the token set).
#[derive(Clone, Debug, Default)]
pub struct Auth {
    /// The token file and its accepted tokens; `None`: no token authentication.
    tokens: Option<Arc<TokenFile>>,
    /// Calls without a token are identified by their verified client certificate.
    client_certificates: bool,
}

#[derive(Debug)]
struct TokenFile {
    path: PathBuf,
    /// SHA-256 (hex) of each accepted token.
    ids: RwLock<Arc<HashSet<String>>>,
    /// Bumped on every reload that changed the set.
    generation: watch::Sender<u64>,
}

pub fn token_id(token: &str) -> String {
    hex::encode(Sha256::digest(token.as_bytes()))
}

/// Why a token file cannot be used (at start-up the server stops; on a reload the
/// tokens in force are kept).
#[derive(Debug, thiserror::Error)]
pub enum TokenFileError {
    #[error("auth token file {}: {source}", path.display())]
    Unreadable { path: PathBuf, source: std::io::Error },
    #[error("auth token file {} holds no token", path.display())]
    Empty { path: PathBuf },
}

/// The tokens of a file: one per line; blank lines and `#` comments are skipped.
fn read_tokens(path: &Path) -> Result<HashSet<String>, TokenFileError> {
    let text = std::fs::read_to_string(path).map_err(|source| TokenFileError::Unreadable { path: path.to_path_buf(), source })?;
    let tokens: HashSet<String> =
        text.lines().map(str::trim).filter(|l| !l.is_empty() && !l.starts_with('#')).map(token_id).collect();
    if tokens.is_empty() {
        return Err(TokenFileError::Empty { path: path.to_path_buf() });
    }
    Ok(tokens)
}

impl Auth {
    pub fn disabled() -> Self {
        Auth { tokens: None, client_certificates: false }
    }

    /// Identifies calls without a token by their client certificate (mutual TLS;
    /// the TLS layer verified it against `--tls-client-ca`).
    pub fn with_client_certificates(self, on: bool) -> Self {
        Auth { client_certificates: on, ..self }
    }

    /// Tokens from a file: one per line; blank lines and `#` comments are skipped.
    ///
    /// # Errors
    /// When the file cannot be read or holds no token.
    pub fn from_file(path: &Path) -> Result<Self, TokenFileError> {
        let ids = read_tokens(path)?;
        let file = TokenFile { path: path.to_path_buf(), ids: RwLock::new(Arc::new(ids)), generation: watch::Sender::new(0) };
        Ok(Auth { tokens: Some(Arc::new(file)), client_certificates: false })
    }

    /// Reads the token file again; returns how many tokens are now accepted
    /// (`Ok(0)` without auth).
    ///
    /// # Errors
    /// When the file cannot be read or holds no token: the old tokens stay in force.
    pub fn reload(&self) -> Result<usize, TokenFileError> {
        let Some(file) = &self.tokens else { return Ok(0) };
        let ids = read_tokens(&file.path)?;
        let count = ids.len();
        let changed = {
            let mut current = file.ids.write().unwrap_or_else(|p| p.into_inner());
            let changed = **current != ids;
            *current = Arc::new(ids);
            changed
        };
        if changed {
            file.generation.send_modify(|g| *g += 1);
        }
        Ok(count)
    }

    /// Whether `tenant` (a token's id, as [`Tenant`] holds it) is accepted now.
    pub fn accepts(&self, tenant: &str) -> bool {
        match &self.tokens {
            None => true,
            Some(file) => file.ids.read().unwrap_or_else(|p| p.into_inner()).contains(tenant),
        }
    }

    /// Changes when a reload changed the accepted tokens (never without auth):
    /// long-lived calls recheck their tenant then.
    pub fn changes(&self) -> Option<watch::Receiver<u64>> {
        self.tokens.as_ref().map(|f| f.generation.subscribe())
    }

    /// Checks the request's bearer token and records its tenant.
    ///
    /// # Errors
    /// UNAUTHENTICATED for a missing, malformed or unknown token.
    #[allow(clippy::result_large_err)] // tonic's interceptor signature
    pub fn check(&self, req: Request<()>) -> Result<Request<()>, Status> {
        self.admit(req).inspect_err(|refused| {
            // Refused calls never reach a handler: counted and logged here.
            metrics::counter!(crate::metric::REQUESTS, "method" => "(auth)", "code" => format!("{:?}", refused.code()))
                .increment(1);
            tracing::warn!(reason = refused.message(), "refused a call without a valid token");
        })
    }

    #[allow(clippy::result_large_err)] // tonic's interceptor signature
    fn admit(&self, mut req: Request<()>) -> Result<Request<()>, Status> {
        let header = req.metadata().get("authorization").map(|h| h.to_str().unwrap_or(""));
        let tenant = if self.client_certificates && (self.tokens.is_none() || header.is_none()) {
            let identity = peer_identity(&req).ok_or_else(|| {
                Status::unauthenticated(if self.tokens.is_some() {
                    "no bearer token and no client certificate"
                } else {
                    "this server identifies callers by client certificate (mutual TLS): present one signed by its client CA"
                })
            })?;
            Tenant { id: token_id(&format!("x509:{identity}")), by_certificate: true }
        } else {
            Tenant { id: self.tenant_of(header).map_err(Status::unauthenticated)?, by_certificate: false }
        };
        req.extensions_mut().insert(tenant);
        Ok(req)
    }

    /// Whether tokens are required.
    /// Whether calls need a token (a token file is set).
    pub fn enabled(&self) -> bool {
        self.tokens.is_some()
    }

    /// The tenant of an `authorization` header value (empty without auth).
    ///
    /// # Errors
    /// Why the header does not name an accepted token.
    pub fn tenant_of(&self, authorization: Option<&str>) -> Result<String, &'static str> {
        if self.tokens.is_none() {
            return Ok(String::new());
        }
        let header = authorization.ok_or("missing authorization: Bearer <token>")?;
        let token = header.strip_prefix("Bearer ").ok_or("authorization must be 'Bearer <token>'")?;
        // Exactly the token: no trimming, so " tok " is not "tok".
        let id = token_id(token);
        if self.accepts(&id) {
            Ok(id)
        } else {
            Err("unknown token")
        }
    }
}

/// The identity of the verified client certificate the call came with, if any.
fn peer_identity(req: &Request<()>) -> Option<String> {
    use tonic::transport::server::TlsConnectInfo;
    let info = req.extensions().get::<TlsConnectInfo<crate::idle::IdleConnectInfo>>()?;
    let chain = info.peer_certs()?;
    certificate_identity(chain.first()?.as_ref())
}

/// A certificate's identity: its first URI, DNS or email subject alternative name
/// (`uri:spiffe://...`, `dns:...`, `email:...`), else its subject's common name
/// (`cn:...`), else its whole subject (`subject:...`). `None` for bytes that are
/// not a certificate.
pub fn certificate_identity(der: &[u8]) -> Option<String> {
    use x509_parser::extensions::GeneralName;
    let (_, cert) = x509_parser::parse_x509_certificate(der).ok()?;
    if let Ok(Some(san)) = cert.subject_alternative_name() {
        for name in &san.value.general_names {
            match name {
                GeneralName::URI(u) => return Some(format!("uri:{u}")),
                GeneralName::DNSName(d) => return Some(format!("dns:{d}")),
                GeneralName::RFC822Name(e) => return Some(format!("email:{e}")),
                _ => {}
            }
        }
    }
    let common_name = cert.subject().iter_common_name().next().and_then(|cn| cn.as_str().ok()).map(str::to_string);
    Some(common_name.map_or_else(|| format!("subject:{}", cert.subject()), |cn| format!("cn:{cn}")))
}

//! Bearer-token authentication. With `--auth-token-file`, every RewardCritic
//! call needs `authorization: Bearer <token>` with a token from the file; the
//! caller's identity is the SHA-256 of its token (tokens are never stored).
//! Without it, every caller is the same anonymous tenant.

use std::collections::HashSet;
use std::sync::Arc;

use sha2::{Digest, Sha256};
use tonic::{Request, Status};

/// The caller's identity, put into each request's extensions by [`Auth`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Tenant(pub String);

/// The interceptor; cheap to clone.
#[derive(Clone, Debug, Default)]
pub struct Auth {
    /// SHA-256 (hex) of each accepted token; `None`: authentication is off.
    tokens: Option<Arc<HashSet<String>>>,
}

pub fn token_id(token: &str) -> String {
    hex::encode(Sha256::digest(token.as_bytes()))
}

impl Auth {
    pub fn disabled() -> Self {
        Auth { tokens: None }
    }

    /// Tokens from a file: one per line; blank lines and `#` comments are skipped.
    ///
    /// # Errors
    /// When the file cannot be read or holds no token.
    pub fn from_file(path: &std::path::Path) -> Result<Self, String> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("auth token file {}: {e}", path.display()))?;
        let tokens: HashSet<String> =
            text.lines().map(str::trim).filter(|l| !l.is_empty() && !l.starts_with('#')).map(token_id).collect();
        if tokens.is_empty() {
            return Err(format!("auth token file {} holds no token", path.display()));
        }
        Ok(Auth { tokens: Some(Arc::new(tokens)) })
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
        let tenant = self.tenant_of(header).map_err(Status::unauthenticated)?;
        req.extensions_mut().insert(Tenant(tenant));
        Ok(req)
    }

    /// Whether tokens are required.
    pub fn enabled(&self) -> bool {
        self.tokens.is_some()
    }

    /// The tenant of an `authorization` header value (empty without auth).
    ///
    /// # Errors
    /// Why the header does not name an accepted token.
    pub fn tenant_of(&self, authorization: Option<&str>) -> Result<String, &'static str> {
        let Some(tokens) = &self.tokens else { return Ok(String::new()) };
        let header = authorization.ok_or("missing authorization: Bearer <token>")?;
        let token = header.strip_prefix("Bearer ").ok_or("authorization must be 'Bearer <token>'")?;
        // Exactly the token: no trimming, so " tok " is not "tok".
        let id = token_id(token);
        if tokens.contains(&id) {
            Ok(id)
        } else {
            Err("unknown token")
        }
    }
}

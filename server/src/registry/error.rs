//! The registry's errors (the gRPC edge maps them onto status codes: `handlers.rs`).

use reward_critic::critic::InvalidArgument;

/// Errors of registry operations, one per gRPC code they map onto.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    #[error("{0}")]
    Invalid(#[from] InvalidArgument),
    #[error("session {0} not found")]
    NotFound(String),
    #[error("session {0} belongs to another token")]
    PermissionDenied(String),
    /// Over a server-wide limit; `message` says by how much.
    #[error("{message}")]
    Exhausted { limit: Limit, message: String },
    /// Over a tenant's own limit: `subject` names the tenant for the QuotaFailure detail.
    #[error("{message}")]
    Quota { limit: Limit, subject: String, message: String },
    #[error("{0}")]
    Unavailable(String),
    #[error("{0}")]
    Cancelled(String),
    #[error("{0}")]
    Internal(String),
}

/// The limit a RESOURCE_EXHAUSTED answer enforced: each is a server flag.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Limit {
    Sessions,
    TotalParams,
    SessionParams,
    RoundWork,
    BatchSamples,
    FeatureDim,
    TenantSessions,
    TenantParams,
    TotalMemory,
    TenantMemory,
}

impl Limit {
    /// The flag that sets it (the label of the refusals metric).
    pub fn flag(self) -> &'static str {
        match self {
            Limit::Sessions => "--max-sessions",
            Limit::TotalParams => "--max-total-params",
            Limit::SessionParams => "--max-session-params",
            Limit::RoundWork => "--max-round-work",
            Limit::BatchSamples => "--max-batch-samples",
            Limit::FeatureDim => "--max-feature-dim",
            Limit::TenantSessions => "--max-sessions-per-tenant",
            Limit::TenantParams => "--max-params-per-tenant",
            Limit::TotalMemory => "--max-total-memory",
            Limit::TenantMemory => "--max-memory-per-tenant",
        }
    }
}

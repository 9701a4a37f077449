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
    #[error("{0}")]
    Exhausted(String),
    /// Over a tenant's own limit: `subject` names the tenant for the QuotaFailure detail.
    #[error("{message}")]
    Quota { subject: String, message: String },
    #[error("{0}")]
    Unavailable(String),
    #[error("{0}")]
    Cancelled(String),
    #[error("{0}")]
    Internal(String),
}

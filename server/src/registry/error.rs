//! The registry's errors and the gRPC codes they map onto.

use tonic::Status;

use reward_critic::critic::InvalidArgument;

/// Errors of registry operations, mapped onto gRPC codes.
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

impl From<ServiceError> for Status {
    fn from(e: ServiceError) -> Status {
        let msg = e.to_string();
        match e {
            // The field also goes as a google.rpc.BadRequest detail, for clients to read.
            ServiceError::Invalid(ia) => {
                let details = tonic_types::ErrorDetails::with_bad_request_violation(ia.field, ia.reason);
                <Status as tonic_types::StatusExt>::with_error_details(tonic::Code::InvalidArgument, msg, details)
            }
            ServiceError::NotFound(_) => Status::not_found(msg),
            ServiceError::PermissionDenied(_) => Status::permission_denied(msg),
            ServiceError::Exhausted(_) => Status::resource_exhausted(msg),
            // The tenant and its limit also go as a google.rpc.QuotaFailure detail.
            ServiceError::Quota { subject, message } => {
                let details = tonic_types::ErrorDetails::with_quota_failure_violation(subject, message);
                <Status as tonic_types::StatusExt>::with_error_details(tonic::Code::ResourceExhausted, msg, details)
            }
            ServiceError::Unavailable(_) => Status::unavailable(msg),
            ServiceError::Cancelled(_) => Status::cancelled(msg),
            ServiceError::Internal(_) => Status::internal(msg),
        }
    }
}

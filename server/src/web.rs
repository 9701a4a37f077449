//! The HTTP listener of `--metrics-listen`: Prometheus text at `/metrics` and a
//! live page of the sessions at `/` (HTML, script and charts embedded in the
//! binary: no external assets), fed by JSON:
//!
//! - `GET /api/sessions`: every session the caller may see, with its method,
//!   rounds, samples, chosen bin count, memory and last activity;
//! - `GET /api/sessions/{id}?after_round=N`: its statistics and the per-round
//!   records after round N (the page asks only for what it has not drawn).
//!
//! With auth on, the JSON needs `Authorization: Bearer <token>` and shows only
//! that token's sessions (another's is 404, as if absent); `/metrics` and the
//! page itself carry no session data and need none. Reads take the committed
//! state's read lock, which a training round never holds.

use std::sync::Arc;

use axum::extract::{Path, RawQuery, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};
use metrics_exporter_prometheus::PrometheusHandle;
use serde::Serialize;

use crate::auth::Auth;
use crate::registry::{Registry, Resident, ServiceError};
use reward_critic::critic::{Method, RoundRecord, Stats};

const PAGE: &str = include_str!("web/index.html");
/// Records per detail response: a session's whole history (it holds at most this many),
/// so the page needs one request; it asks again only for rounds added since.
const RECORDS_PER_RESPONSE: usize = reward_critic::critic::HISTORY_LIMIT;

#[derive(Clone)]
pub struct Web {
    pub registry: Arc<Registry>,
    pub auth: Auth,
    pub metrics: Option<PrometheusHandle>,
}

pub fn router(web: Web) -> Router {
    Router::new()
        .route("/", get(|| async { Html(PAGE) }))
        .route("/metrics", get(metrics))
        .route("/api/sessions", get(sessions))
        .route("/api/sessions/{id}", get(session))
        .with_state(web)
}

async fn metrics(State(web): State<Web>) -> Response {
    match &web.metrics {
        Some(handle) => ([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], handle.render()).into_response(),
        None => StatusCode::NOT_FOUND.into_response(),
    }
}

#[derive(Serialize)]
struct Summary {
    id: String,
    method: Method,
    rounds: u64,
    samples_seen: u64,
    chosen_bins: Option<u32>,
    memory_bytes: u64,
    /// The most it can hold: what the memory limits charge it.
    memory_bound_bytes: u64,
    created_unix: u64,
    last_active_unix: u64,
    /// In memory (false: idled out, read back on its next call).
    loaded: bool,
    /// When it is deleted without a call first (no ttl: none).
    expires_unix: Option<u64>,
}

#[derive(Serialize)]
struct SessionList {
    auth: bool,
    sessions: Vec<Summary>,
}

#[derive(Serialize)]
struct Detail {
    id: String,
    stats: Stats,
    pending_samples: usize,
    /// The most it can hold: what the memory limits charge it.
    memory_bound_bytes: u64,
    records: Vec<RoundRecord>,
    more: bool,
}

fn summary(s: &Resident, loaded: bool) -> Summary {
    let snap = s.snapshot();
    Summary {
        id: s.meta.id.clone(),
        method: snap.stats.method,
        rounds: snap.stats.rounds,
        samples_seen: snap.stats.samples_seen,
        chosen_bins: snap.stats.chosen_bins,
        memory_bytes: (snap.stats.memory_bytes + snap.buffer_bytes) as u64,
        memory_bound_bytes: s.memory_bound,
        created_unix: s.meta.created_unix,
        last_active_unix: s.last_active_unix(),
        loaded,
        expires_unix: s.expires_unix(),
    }
}

/// The caller's tenant, or the response that refuses it.
fn tenant(web: &Web, headers: &HeaderMap) -> Result<String, Response> {
    let authorization = headers.get(header::AUTHORIZATION).map(|h| h.to_str().unwrap_or(""));
    web.auth.tenant_of(authorization).map_err(|why| {
        (StatusCode::UNAUTHORIZED, [(header::WWW_AUTHENTICATE, "Bearer")], Json(serde_json::json!({ "error": why })))
            .into_response()
    })
}

fn refused(e: &ServiceError) -> Response {
    let status = match e {
        // Another token's session is reported as absent: the page must not reveal it exists.
        ServiceError::NotFound(_) | ServiceError::PermissionDenied(_) => StatusCode::NOT_FOUND,
        ServiceError::Unavailable(_) => StatusCode::SERVICE_UNAVAILABLE,
        _ => StatusCode::INTERNAL_SERVER_ERROR,
    };
    let message = if status == StatusCode::NOT_FOUND { "no such session".to_string() } else { e.to_string() };
    (status, Json(serde_json::json!({ "error": message }))).into_response()
}

async fn sessions(State(web): State<Web>, headers: HeaderMap) -> Response {
    let owner = match tenant(&web, &headers) {
        Ok(t) => t,
        Err(r) => return r,
    };
    match web.registry.list(&owner) {
        Ok(list) => {
            Json(SessionList { auth: web.auth.enabled(), sessions: list.iter().map(|(s, loaded)| summary(s, *loaded)).collect() })
                .into_response()
        }
        Err(e) => refused(&e),
    }
}

async fn session(State(web): State<Web>, headers: HeaderMap, Path(id): Path<String>, RawQuery(query): RawQuery) -> Response {
    let owner = match tenant(&web, &headers) {
        Ok(t) => t,
        Err(r) => return r,
    };
    let after_round =
        query.as_deref().unwrap_or("").split('&').find_map(|kv| kv.strip_prefix("after_round=")).map_or(Ok(0), str::parse::<u64>);
    let Ok(after_round) = after_round else {
        return (StatusCode::BAD_REQUEST, Json(serde_json::json!({ "error": "after_round must be a round number" })))
            .into_response();
    };
    // Reads an unloaded session back (its history is in its state), but is no call
    // on it: watching the page does not keep a session from idling out or expiring.
    match web.registry.get_async(&owner, &id).await {
        Ok(s) => {
            let snap = s.resident.snapshot();
            let (records, more) = s.history_page(after_round, RECORDS_PER_RESPONSE);
            Json(Detail {
                id: s.meta().id.clone(),
                stats: snap.stats,
                pending_samples: snap.pending,
                memory_bound_bytes: s.resident.memory_bound,
                records,
                more,
            })
            .into_response()
        }
        Err(e) => refused(&e),
    }
}

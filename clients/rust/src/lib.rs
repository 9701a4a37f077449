//! Typed async client for the reward-critic gRPC service.
//!
//! ```no_run
//! # async fn demo() -> Result<(), reward_critic_client::Error> {
//! use reward_critic_client::{config, Batch, Client, ConnectOptions};
//!
//! let mut client = Client::connect("http://127.0.0.1:50051", ConnectOptions::default()).await?;
//! let session = client.create_session(config("gdrc", 11, 3)).await?;
//! let (obs, actions, rewards) = (vec![0.0f32; 2 * 11], vec![0.0f32; 2 * 3], vec![1.0f32, 0.5]);
//! let batch = Batch { obs: &obs, obs_dim: 11, actions: &actions, act_dim: 3, rewards: &rewards, next_obs: None, trusted: None };
//! let out = client.correct(&session.id, &batch, true).await?;
//! println!("{:?} (corrected: {})", out.rewards, out.corrected);
//! # Ok(()) }
//! ```

use std::time::Duration;

use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::metadata::MetadataValue;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint, Identity};
use tonic::{Code, Request, Status, Streaming};

/// Generated protobuf types and the raw tonic client (the `reward-critic-proto` crate).
pub use reward_critic_proto::v1 as pb;

pub use pb::{RoundRecord, Session, SessionConfig, SessionStats};

/// An INVALID_ARGUMENT: the server's message, and the field at fault (from the
/// status's `google.rpc.BadRequest` detail). Reads as the message (`Deref<Target = str>`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Invalid {
    pub message: String,
    /// e.g. `n_bins`, `obs`, `confusion_matrix[2]`; `None` when the server sent no detail.
    pub field: Option<String>,
}

impl std::fmt::Display for Invalid {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::ops::Deref for Invalid {
    type Target = str;
    fn deref(&self) -> &str {
        &self.message
    }
}

impl From<&str> for Invalid {
    fn from(message: &str) -> Self {
        Invalid { message: message.into(), field: None }
    }
}

/// A failed call, by gRPC status, with the server's message.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("invalid argument: {0}")]
    InvalidArgument(Invalid),
    #[error("not found: {0}")]
    NotFound(String),
    #[error("unauthenticated: {0}")]
    Unauthenticated(String),
    #[error("permission denied: {0}")]
    PermissionDenied(String),
    #[error("resource exhausted: {0}")]
    ResourceExhausted(String),
    /// A message over the transport's size limit.
    #[error("out of range: {0}")]
    OutOfRange(String),
    /// The server is loading, shutting down or unreachable; safe to retry.
    #[error("unavailable: {0}")]
    Unavailable(String),
    /// The call's deadline (`ConnectOptions::timeout`) passed; a round it started was not applied.
    #[error("deadline exceeded: {0}")]
    DeadlineExceeded(String),
    #[error("{0}")]
    Other(Status),
    #[error("transport: {0}")]
    Transport(#[from] tonic::transport::Error),
    #[error("bad response: {0}")]
    BadResponse(String),
}

impl From<Status> for Error {
    fn from(s: Status) -> Self {
        let m = s.message().to_string();
        match s.code() {
            Code::InvalidArgument => {
                let field = tonic_types::StatusExt::get_details_bad_request(&s)
                    .and_then(|b| b.field_violations.into_iter().next())
                    .map(|v| v.field);
                Error::InvalidArgument(Invalid { message: m, field })
            }
            Code::NotFound => Error::NotFound(m),
            Code::Unauthenticated => Error::Unauthenticated(m),
            Code::PermissionDenied => Error::PermissionDenied(m),
            Code::ResourceExhausted => Error::ResourceExhausted(m),
            Code::OutOfRange => Error::OutOfRange(m),
            Code::Unavailable => Error::Unavailable(m),
            Code::DeadlineExceeded => Error::DeadlineExceeded(m),
            _ => Error::Other(s),
        }
    }
}

/// How to connect.
#[derive(Clone, Debug, Default)]
pub struct ConnectOptions {
    /// Bearer token, sent on every call.
    pub token: Option<String>,
    /// PEM root certificate for an `https://` address (the system roots are not used).
    pub tls_ca_pem: Option<Vec<u8>>,
    /// TLS server name, when it differs from the address's host.
    pub tls_domain: Option<String>,
    /// PEM certificate chain and key of this client, for a server with `--tls-client-ca`
    /// (mutual TLS: the certificate names the tenant when no token is sent).
    pub tls_client_identity: Option<(Vec<u8>, Vec<u8>)>,
    /// Per-call deadline (none when unset).
    pub timeout: Option<Duration>,
}

/// Adds `authorization: Bearer <token>`.
#[derive(Clone)]
pub struct BearerToken(Option<MetadataValue<tonic::metadata::Ascii>>);

impl tonic::service::Interceptor for BearerToken {
    fn call(&mut self, mut req: Request<()>) -> Result<Request<()>, Status> {
        if let Some(v) = &self.0 {
            req.metadata_mut().insert("authorization", v.clone());
        }
        Ok(req)
    }
}

type Raw = pb::reward_critic_client::RewardCriticClient<InterceptedService<Channel, BearerToken>>;

/// A batch of samples, row-major float32.
#[derive(Clone, Copy, Debug)]
pub struct Batch<'a> {
    pub obs: &'a [f32],
    pub obs_dim: usize,
    pub actions: &'a [f32],
    pub act_dim: usize,
    pub rewards: &'a [f32],
    pub next_obs: Option<&'a [f32]>,
    /// Rows whose reward is known to be right (given as its true value): returned as
    /// given and kept by the session as anchors (`CorrectRequest.trusted`).
    pub trusted: Option<&'a [bool]>,
}

/// Corrected rewards of one batch.
#[derive(Clone, Debug, PartialEq)]
pub struct Corrected {
    pub rewards: Vec<f32>,
    /// False until the session's first training round (the rewards are the observed ones).
    pub corrected: bool,
    /// A training round ran during this call.
    pub trained: bool,
    pub rounds: u64,
    pub chosen_bins: Option<u32>,
    /// Rewards the critic would have moved but kept as observed (a `margin`, or the
    /// `posterior` decoder finding the observation more likely).
    pub held: u64,
    /// Rewards moved although the new bin is less than twice as likely as the observed one.
    pub unsure: u64,
    /// Trusted rows, returned as given.
    pub trusted: u64,
}

/// The request for `batch` on `session_id`.
pub fn request(session_id: &str, batch: &Batch, train: bool) -> pb::CorrectRequest {
    let rows = batch.rewards.len() as u64;
    pb::CorrectRequest {
        session_id: session_id.to_string(),
        obs: Some(pb::Tensor::from_f32(batch.obs, vec![rows, batch.obs_dim as u64])),
        actions: Some(pb::Tensor::from_f32(batch.actions, vec![rows, batch.act_dim as u64])),
        rewards: Some(pb::Tensor::from_f32(batch.rewards, vec![rows])),
        next_obs: batch.next_obs.map(|n| pb::Tensor::from_f32(n, vec![rows, batch.obs_dim as u64])),
        terminated: Vec::new(),
        truncated: Vec::new(),
        train,
        trusted: batch.trusted.map_or_else(Vec::new, <[bool]>::to_vec),
    }
}

fn corrected(r: pb::CorrectResponse) -> Result<Corrected, Error> {
    let t = r.rewards.ok_or_else(|| Error::BadResponse("no rewards".into()))?;
    if t.data.len() % 4 != 0 {
        return Err(Error::BadResponse("rewards are not float32".into()));
    }
    let rewards = t.to_f32();
    Ok(Corrected {
        rewards,
        corrected: r.corrected,
        trained: r.trained,
        rounds: r.rounds,
        chosen_bins: r.chosen_bins,
        held: r.held,
        unsure: r.unsure,
        trusted: r.trusted,
    })
}

/// A session config with the method's defaults (set more fields as needed).
pub fn config(method: &str, obs_dim: u32, act_dim: u32) -> SessionConfig {
    SessionConfig { method: method.to_string(), obs_dim, act_dim, ..Default::default() }
}

/// A connection to a server. Cheap to clone (calls share one HTTP/2 channel).
#[derive(Clone)]
pub struct Client {
    raw: Raw,
    timeout: Option<Duration>,
}

impl Client {
    /// Connects to `addr` (`http://host:port`, or `https://` with `tls_ca_pem`).
    ///
    /// # Errors
    /// A bad address, token or TLS setting, or an unreachable server.
    pub async fn connect(addr: &str, options: ConnectOptions) -> Result<Client, Error> {
        let mut endpoint = Endpoint::from_shared(addr.to_string())?.connect_timeout(Duration::from_secs(10)).tcp_nodelay(true);
        if let Some(ca) = &options.tls_ca_pem {
            let mut tls = ClientTlsConfig::new().ca_certificate(Certificate::from_pem(ca));
            if let Some(domain) = &options.tls_domain {
                tls = tls.domain_name(domain.clone());
            }
            if let Some((cert, key)) = &options.tls_client_identity {
                tls = tls.identity(Identity::from_pem(cert, key));
            }
            endpoint = endpoint.tls_config(tls)?;
        }
        let channel = endpoint.connect().await?;
        let token = match &options.token {
            Some(t) => Some(format!("Bearer {t}").parse().map_err(|_| {
                Error::InvalidArgument(Invalid { message: "token: not valid in a header".into(), field: Some("token".into()) })
            })?),
            None => None,
        };
        let raw = pb::reward_critic_client::RewardCriticClient::with_interceptor(channel, BearerToken(token))
            .max_decoding_message_size(usize::MAX)
            .max_encoding_message_size(usize::MAX);
        Ok(Client { raw, timeout: options.timeout })
    }

    fn req<T>(&self, msg: T) -> Request<T> {
        let mut r = Request::new(msg);
        if let Some(t) = self.timeout {
            r.set_timeout(t);
        }
        r
    }

    /// # Errors
    /// INVALID_ARGUMENT naming the bad field, RESOURCE_EXHAUSTED over the server's limits.
    pub async fn create_session(&mut self, config: SessionConfig) -> Result<Session, Error> {
        self.create_session_with_ttl(config, None).await
    }

    /// [`Client::create_session`] for a session the server deletes once it had no
    /// call for `ttl` (whole seconds; `None`: the server's `--session-ttl`).
    ///
    /// # Errors
    /// As [`Client::create_session`].
    pub async fn create_session_with_ttl(&mut self, config: SessionConfig, ttl: Option<Duration>) -> Result<Session, Error> {
        let ttl_seconds = ttl.map_or(0, |t| t.as_secs().max(1));
        Ok(self.raw.create_session(self.req(pb::CreateSessionRequest { config: Some(config), ttl_seconds })).await?.into_inner())
    }

    /// The session's config and live stats.
    ///
    /// # Errors
    /// NOT_FOUND, PERMISSION_DENIED.
    pub async fn get_session(&mut self, id: &str) -> Result<Session, Error> {
        Ok(self.raw.get_session(self.req(pb::GetSessionRequest { session_id: id.into() })).await?.into_inner())
    }

    /// # Errors
    /// As any call.
    pub async fn list_sessions(&mut self) -> Result<Vec<Session>, Error> {
        Ok(self.raw.list_sessions(self.req(pb::ListSessionsRequest {})).await?.into_inner().sessions)
    }

    /// # Errors
    /// NOT_FOUND, PERMISSION_DENIED.
    pub async fn delete_session(&mut self, id: &str) -> Result<(), Error> {
        self.raw.delete_session(self.req(pb::DeleteSessionRequest { session_id: id.into() })).await?;
        Ok(())
    }

    /// Every per-round record of the session, oldest first (fetched page by page).
    ///
    /// # Errors
    /// NOT_FOUND, PERMISSION_DENIED.
    pub async fn history(&mut self, id: &str) -> Result<Vec<RoundRecord>, Error> {
        let mut records = Vec::new();
        let mut after_round = 0;
        loop {
            let page = self.history_page(id, after_round, 0).await?;
            records.extend(page.records);
            if !page.more {
                return Ok(records);
            }
            after_round = page.next_after_round;
        }
    }

    /// One page of records of rounds after `after_round` (`limit` 0: the server's default).
    ///
    /// # Errors
    /// NOT_FOUND, PERMISSION_DENIED.
    pub async fn history_page(&mut self, id: &str, after_round: u64, limit: u32) -> Result<pb::GetHistoryResponse, Error> {
        let req = self.req(pb::GetHistoryRequest { session_id: id.into(), after_round, limit });
        Ok(self.raw.get_history(req).await?.into_inner())
    }

    /// Corrects one batch; with `train`, trains on it as the session's round semantics say.
    ///
    /// # Errors
    /// INVALID_ARGUMENT (shapes, NaN/Inf), NOT_FOUND, RESOURCE_EXHAUSTED (batch size).
    pub async fn correct(&mut self, session_id: &str, batch: &Batch<'_>, train: bool) -> Result<Corrected, Error> {
        corrected(self.raw.correct(self.req(request(session_id, batch, train))).await?.into_inner())
    }

    /// Opens a CorrectStream: send requests with [`CorrectStream::send`], read
    /// their answers in order with [`CorrectStream::next`].
    ///
    /// # Errors
    /// When the stream cannot be opened.
    pub async fn correct_stream(&mut self) -> Result<CorrectStream, Error> {
        let (tx, rx) = mpsc::channel(16);
        let responses = self.raw.correct_stream(Request::new(ReceiverStream::new(rx))).await?.into_inner();
        Ok(CorrectStream { tx, responses })
    }
}

/// An open CorrectStream.
pub struct CorrectStream {
    tx: mpsc::Sender<pb::CorrectRequest>,
    responses: Streaming<pb::CorrectResponse>,
}

impl CorrectStream {
    /// Queues a batch (build it with [`request`]).
    ///
    /// # Errors
    /// When the stream has closed.
    pub async fn send(&mut self, req: pb::CorrectRequest) -> Result<(), Error> {
        self.tx.send(req).await.map_err(|_| Error::Unavailable("stream closed".into()))
    }

    /// The answer to the oldest unanswered batch; `None` once the server ended the stream.
    ///
    /// # Errors
    /// The status that ended the stream (e.g. INVALID_ARGUMENT for a bad batch).
    pub async fn next(&mut self) -> Result<Option<Corrected>, Error> {
        match self.responses.message().await? {
            Some(r) => Ok(Some(corrected(r)?)),
            None => Ok(None),
        }
    }

    /// Sends one batch and waits for its answer.
    ///
    /// # Errors
    /// As [`CorrectStream::next`]; a stream that ended without an answer is UNAVAILABLE.
    pub async fn correct(&mut self, session_id: &str, batch: &Batch<'_>, train: bool) -> Result<Corrected, Error> {
        self.send(request(session_id, batch, train)).await?;
        self.next().await?.ok_or_else(|| Error::Unavailable("stream ended".into()))
    }

    /// Closes the sending side; remaining answers can still be read.
    pub fn finish(self) -> Streaming<pb::CorrectResponse> {
        self.responses
    }
}

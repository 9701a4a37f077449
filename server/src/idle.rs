//! Closing connections that stay idle: gRPC's `max_connection_idle`.
//!
//! A connection is idle while it has no open stream (no call in flight); one
//! idle for `--max-connection-idle` is closed. Clients reconnect on their next
//! call as they do after any connection loss, and no open call is cut: a long
//! `CorrectStream` keeps its connection however quiet it is. HTTP/2 keepalive
//! (in `server.rs`) closes the other kind, connections whose peer is gone.
//!
//! The close is the socket's, not an HTTP/2 GOAWAY (tonic does not hand out its
//! connections), so a call sent at the very moment of closing fails UNAVAILABLE
//! rather than being retried transparently. To keep that window small, a
//! connection that delivered bytes in the last [`GRACE`] is never closed: a
//! request already read has that long to become a counted stream.
//!
//! Two halves: [`IdleIo`] wraps each accepted socket and ends its reads (EOF,
//! so hyper closes the connection) once the connection has been idle long
//! enough; [`CountStreams`] is a tower layer that counts each connection's open
//! streams from request to the end of the response body.

use std::future::Future;
use std::io;
use std::pin::Pin;
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::time::{Instant, Sleep};
use tonic::transport::server::{Connected, TcpConnectInfo};

/// A connection that read bytes this recently is not closed (see the module docs).
pub const GRACE: Duration = Duration::from_secs(1);

/// One connection's open streams, and since when it has had none.
#[derive(Debug)]
pub struct Activity {
    state: Mutex<(usize, Instant)>,
}

impl Activity {
    fn new() -> Arc<Self> {
        Arc::new(Activity { state: Mutex::new((0, Instant::now())) })
    }

    /// When the connection became idle; `None` while a stream is open.
    fn idle_since(&self) -> Option<Instant> {
        let (open, since) = *self.state.lock().unwrap_or_else(|p| p.into_inner());
        (open == 0).then_some(since)
    }

    fn open_stream(self: &Arc<Self>) -> StreamGuard {
        self.state.lock().unwrap_or_else(|p| p.into_inner()).0 += 1;
        StreamGuard(self.clone())
    }
}

/// An open stream, counted until this is dropped.
#[derive(Debug)]
pub struct StreamGuard(Arc<Activity>);

impl Drop for StreamGuard {
    fn drop(&mut self) {
        let mut state = self.0.state.lock().unwrap_or_else(|p| p.into_inner());
        state.0 -= 1;
        if state.0 == 0 {
            state.1 = Instant::now();
        }
    }
}

/// An accepted connection that reads EOF once it has been idle for `limit`
/// (`None`: never).
pub struct IdleIo<T> {
    io: T,
    activity: Arc<Activity>,
    limit: Option<(Duration, Pin<Box<Sleep>>)>,
    last_read: Instant,
    closed: bool,
}

impl<T> IdleIo<T> {
    pub fn new(io: T, limit: Option<Duration>) -> Self {
        let limit = limit.map(|l| (l, Box::pin(tokio::time::sleep(l))));
        IdleIo { io, activity: Activity::new(), limit, last_read: Instant::now(), closed: false }
    }
}

impl<T: AsyncRead + Unpin> AsyncRead for IdleIo<T> {
    fn poll_read(self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &mut ReadBuf<'_>) -> Poll<io::Result<()>> {
        let this = self.get_mut();
        if this.closed {
            return Poll::Ready(Ok(()));
        }
        let before = buf.filled().len();
        if let Poll::Ready(read) = Pin::new(&mut this.io).poll_read(cx, buf) {
            if buf.filled().len() > before {
                this.last_read = Instant::now();
            }
            return Poll::Ready(read);
        }
        let Some((limit, timer)) = &mut this.limit else {
            return Poll::Pending;
        };
        // hyper always has a read pending, so this timer is always armed.
        while timer.as_mut().poll(cx).is_ready() {
            let next = match this.activity.idle_since() {
                _ if this.last_read.elapsed() < GRACE => this.last_read + GRACE,
                Some(since) if since.elapsed() >= *limit => {
                    tracing::debug!(?limit, "closing an idle connection");
                    this.closed = true;
                    return Poll::Ready(Ok(())); // EOF: hyper ends the connection
                }
                Some(since) => since + *limit,
                None => Instant::now() + *limit,
            };
            timer.as_mut().reset(next);
        }
        Poll::Pending
    }
}

impl<T: AsyncWrite + Unpin> AsyncWrite for IdleIo<T> {
    fn poll_write(self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &[u8]) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.get_mut().io).poll_write(cx, buf)
    }

    fn poll_write_vectored(self: Pin<&mut Self>, cx: &mut Context<'_>, bufs: &[io::IoSlice<'_>]) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.get_mut().io).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.io.is_write_vectored()
    }

    fn poll_flush(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.get_mut().io).poll_flush(cx)
    }

    fn poll_shutdown(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.get_mut().io).poll_shutdown(cx)
    }
}

/// The TCP connection's info, and its activity for [`CountStreams`].
#[derive(Clone, Debug)]
pub struct IdleConnectInfo {
    pub tcp: TcpConnectInfo,
    activity: Arc<Activity>,
}

impl Connected for IdleIo<tokio::net::TcpStream> {
    type ConnectInfo = IdleConnectInfo;

    fn connect_info(&self) -> IdleConnectInfo {
        IdleConnectInfo { tcp: self.io.connect_info(), activity: self.activity.clone() }
    }
}

/// Counts each connection's open streams (see the module docs).
#[derive(Clone, Copy, Debug, Default)]
pub struct CountStreams;

impl<S> tower::Layer<S> for CountStreams {
    type Service = Counted<S>;

    fn layer(&self, inner: S) -> Counted<S> {
        Counted(inner)
    }
}

#[derive(Clone, Debug)]
pub struct Counted<S>(S);

type BoxFuture<T> = Pin<Box<dyn Future<Output = T> + Send>>;

impl<S, B, R> tower::Service<http::Request<B>> for Counted<S>
where
    S: tower::Service<http::Request<B>, Response = http::Response<R>>,
    S::Future: Send + 'static,
{
    type Response = http::Response<Guarded<R>>;
    type Error = S::Error;
    type Future = BoxFuture<Result<Self::Response, S::Error>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), S::Error>> {
        self.0.poll_ready(cx)
    }

    fn call(&mut self, mut request: http::Request<B>) -> Self::Future {
        // tonic puts the socket's info in the extensions (over TLS as well). Its
        // own `TcpConnectInfo` goes back in, so `Request::remote_addr` still works.
        let info = request.extensions().get::<IdleConnectInfo>().cloned();
        let guard = info.map(|info| {
            request.extensions_mut().insert(info.tcp.clone());
            info.activity.open_stream()
        });
        let response = self.0.call(request);
        Box::pin(async move {
            let response = response.await?;
            Ok(response.map(|body| Guarded { body, _guard: guard }))
        })
    }
}

/// A response body that keeps its stream counted until it is dropped (hyper
/// drops it once the body has ended or the stream was reset).
#[derive(Debug)]
pub struct Guarded<B> {
    body: B,
    _guard: Option<StreamGuard>,
}

impl<B: http_body::Body + Unpin> http_body::Body for Guarded<B> {
    type Data = B::Data;
    type Error = B::Error;

    fn poll_frame(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Result<http_body::Frame<B::Data>, B::Error>>> {
        Pin::new(&mut self.get_mut().body).poll_frame(cx)
    }

    fn is_end_stream(&self) -> bool {
        self.body.is_end_stream()
    }

    fn size_hint(&self) -> http_body::SizeHint {
        self.body.size_hint()
    }
}

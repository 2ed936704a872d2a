//! An MJPEG stream client that keeps its stream: it reconnects after a lost connection with
//! exponential back-off, and counts what it skipped and how long the stream was gone.

use crate::stream::{Event, Part, Skip, StreamError, StreamReader};
use std::io::{BufReader, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use thiserror::Error;

/// A URL the client cannot use.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("camera.source.url {url:?}: {reason}")]
pub struct UrlError {
    /// The URL.
    pub url: String,
    /// What is wrong.
    pub reason: String,
}

/// An `http://HOST[:PORT][/PATH]` URL, split.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HttpUrl {
    /// The host (a name or an address).
    pub host: String,
    /// The port (80 unless given).
    pub port: u16,
    /// The path with its query (`/` unless given).
    pub path: String,
}

impl HttpUrl {
    /// Parses a plain-HTTP URL.
    pub fn parse(url: &str) -> Result<HttpUrl, UrlError> {
        let bad = |reason: &str| UrlError {
            url: url.to_owned(),
            reason: reason.to_owned(),
        };
        let rest = url
            .strip_prefix("http://")
            .ok_or_else(|| bad("only http:// is supported"))?;
        let (authority, path) = match rest.find('/') {
            Some(i) => (&rest[..i], &rest[i..]),
            None => (rest, "/"),
        };
        if authority.is_empty() || authority.contains('@') {
            return Err(bad("expected http://HOST:PORT/PATH"));
        }
        let (host, port) = match authority.rsplit_once(':') {
            Some((h, p)) if !h.ends_with(']') || h.starts_with('[') => (
                h,
                p.parse::<u16>()
                    .map_err(|_| bad("the port is not a number 0-65535"))?,
            ),
            _ => (authority, 80),
        };
        let host = host.trim_start_matches('[').trim_end_matches(']');
        if host.is_empty() {
            return Err(bad("no host"));
        }
        if path
            .bytes()
            .any(|b| b.is_ascii_whitespace() || b.is_ascii_control())
        {
            return Err(bad("the path holds spaces or control characters"));
        }
        Ok(HttpUrl {
            host: host.to_owned(),
            port,
            path: path.to_owned(),
        })
    }
}

/// How the client connects and reconnects.
#[derive(Debug, Clone)]
pub struct ClientConfig {
    /// The stream's URL.
    pub url: HttpUrl,
    /// The first wait before reconnecting; doubled after each failed attempt.
    pub reconnect: Duration,
    /// The longest wait between attempts.
    pub max_backoff: Duration,
    /// A stream silent this long is lost; also the connect timeout.
    pub timeout: Duration,
    /// The largest part accepted, bytes.
    pub max_part_bytes: usize,
}

/// What the client counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ClientCounts {
    /// JPEGs delivered.
    pub frames: u64,
    /// Parts skipped (any reason).
    pub skipped: u64,
    /// Times the stream was lost after it had been up.
    pub lost: u64,
    /// Connection attempts that failed.
    pub failed_attempts: u64,
    /// Time without a stream, from each loss to the reconnection.
    pub down: Duration,
}

/// What [`MjpegClient::next`] gave.
#[derive(Debug)]
pub enum ClientEvent<'a> {
    /// A JPEG, and when its last byte arrived.
    Frame(Part<'a>, Instant),
    /// A part skipped.
    Skipped(Skip),
    /// The stream was lost (why); the client reconnects on the next call.
    Lost(String),
    /// The stream is up again after `down` without it.
    Reconnected {
        /// Time from the loss to this connection.
        down: Duration,
    },
}

/// A client of one MJPEG stream (see the module docs). Blocking: each call waits for the next
/// event, at most `timeout` for a part.
#[derive(Debug)]
pub struct MjpegClient {
    config: ClientConfig,
    stream: Option<StreamReader<BufReader<TcpStream>>>,
    /// When the stream was lost (or the client started), while it is down.
    lost_at: Option<Instant>,
    /// Whether the stream has ever been up.
    was_up: bool,
    backoff: Duration,
    counts: ClientCounts,
}

fn resolve(url: &HttpUrl) -> std::io::Result<Vec<SocketAddr>> {
    Ok((url.host.as_str(), url.port).to_socket_addrs()?.collect())
}

impl MjpegClient {
    /// A client; it connects on the first call to [`next`](Self::next).
    pub fn new(config: ClientConfig) -> Self {
        let backoff = config.reconnect;
        Self {
            config,
            stream: None,
            lost_at: Some(Instant::now()),
            was_up: false,
            backoff,
            counts: ClientCounts::default(),
        }
    }

    /// What it counted so far.
    pub fn counts(&self) -> ClientCounts {
        self.counts
    }

    fn connect(&self) -> Result<StreamReader<BufReader<TcpStream>>, StreamError> {
        let url = &self.config.url;
        let mut last = None;
        for addr in resolve(url)? {
            match TcpStream::connect_timeout(&addr, self.config.timeout) {
                Ok(tcp) => {
                    tcp.set_nodelay(true)?;
                    tcp.set_read_timeout(Some(self.config.timeout))?;
                    tcp.set_write_timeout(Some(self.config.timeout))?;
                    let host = if url.host.contains(':') {
                        format!("[{}]:{}", url.host, url.port)
                    } else {
                        format!("{}:{}", url.host, url.port)
                    };
                    write!(
                        &tcp,
                        "GET {} HTTP/1.1\r\nHost: {host}\r\nUser-Agent: uvs-camera\r\nAccept: multipart/x-mixed-replace\r\nConnection: close\r\n\r\n",
                        url.path
                    )?;
                    return StreamReader::new(
                        BufReader::with_capacity(64 * 1024, tcp),
                        self.config.max_part_bytes,
                    );
                }
                Err(e) => last = Some(e),
            }
        }
        Err(StreamError::Io(last.unwrap_or_else(|| {
            std::io::Error::new(std::io::ErrorKind::NotFound, "the host has no address")
        })))
    }

    /// Sleeps `d` in slices, unless `stop` is set; returns whether it was.
    fn nap(d: Duration, stop: &AtomicBool) -> bool {
        let until = Instant::now() + d;
        while Instant::now() < until {
            if stop.load(Ordering::Relaxed) {
                return true;
            }
            std::thread::sleep((until - Instant::now()).min(Duration::from_millis(20)));
        }
        stop.load(Ordering::Relaxed)
    }

    /// The next event; `None` once `stop` is set. While the stream is down it retries, waiting
    /// `reconnect`, then twice as long after each failed attempt, up to `max_backoff`.
    pub fn next(&mut self, stop: &AtomicBool) -> Option<ClientEvent<'_>> {
        if stop.load(Ordering::Relaxed) {
            return None;
        }
        while self.stream.is_none() {
            if stop.load(Ordering::Relaxed) {
                return None;
            }
            match self.connect() {
                Ok(s) => {
                    self.stream = Some(s);
                    self.backoff = self.config.reconnect;
                    let down = self.lost_at.take().map(|t| t.elapsed()).unwrap_or_default();
                    if self.was_up {
                        self.counts.down += down;
                        return Some(ClientEvent::Reconnected { down });
                    }
                    self.was_up = true;
                }
                Err(e) => {
                    self.counts.failed_attempts += 1;
                    tracing::debug!("mjpeg: cannot connect: {e}");
                    if Self::nap(self.backoff, stop) {
                        return None;
                    }
                    self.backoff = (self.backoff * 2).min(self.config.max_backoff);
                }
            }
        }
        let stream = self.stream.as_mut()?;
        match stream.next_event() {
            Ok(Event::Part) => {
                self.counts.frames += 1;
                let at = Instant::now();
                self.stream
                    .as_ref()
                    .map(|s| ClientEvent::Frame(s.part(), at))
            }
            Ok(Event::Skipped(skip)) => {
                self.counts.skipped += 1;
                Some(ClientEvent::Skipped(skip))
            }
            Err(e) => {
                let why = e.to_string();
                self.stream = None;
                self.counts.lost += 1;
                self.lost_at = Some(Instant::now());
                Some(ClientEvent::Lost(why))
            }
        }
    }
}

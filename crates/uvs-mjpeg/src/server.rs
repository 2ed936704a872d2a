//! Serving JPEGs as an MJPEG stream, as an IP camera does: every client that connects (any
//! path) gets `multipart/x-mixed-replace` parts of the newest frame, each with its
//! `Content-Length` and `X-Timestamp`. A slow client misses frames (it always gets the newest),
//! it never holds the camera up.

use crate::stream::format_timestamp;
use std::io::{BufRead, BufReader, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, SystemTime};

/// The boundary the server writes.
pub const BOUNDARY: &str = "uvsframe";

/// A frame being served.
#[derive(Debug, Default)]
struct Newest {
    /// 0 before the first frame.
    number: u64,
    jpeg: Arc<Vec<u8>>,
    timestamp: Option<SystemTime>,
}

#[derive(Debug, Default)]
struct Shared {
    newest: Mutex<Newest>,
    fresh: Condvar,
    stop: AtomicBool,
    clients: AtomicUsize,
}

/// An MJPEG server on its own threads: one accepting, one per client.
#[derive(Debug)]
pub struct MjpegServer {
    shared: Arc<Shared>,
    addr: SocketAddr,
    accept: Option<std::thread::JoinHandle<()>>,
}

impl MjpegServer {
    /// Listens on `addr` (port 0: any free port; [`local_addr`](Self::local_addr) says which).
    pub fn bind(addr: &str) -> std::io::Result<MjpegServer> {
        let listener = TcpListener::bind(addr)?;
        let addr = listener.local_addr()?;
        let shared = Arc::new(Shared::default());
        let accept = {
            let shared = shared.clone();
            std::thread::Builder::new()
                .name("mjpeg-accept".into())
                .spawn(move || accept_loop(listener, shared))?
        };
        Ok(MjpegServer {
            shared,
            addr,
            accept: Some(accept),
        })
    }

    /// Where it listens.
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// The clients connected now.
    pub fn clients(&self) -> usize {
        self.shared.clients.load(Ordering::Relaxed)
    }

    /// Serves `jpeg` as the newest frame, taken at `timestamp`.
    pub fn publish(&self, jpeg: Arc<Vec<u8>>, timestamp: SystemTime) {
        if let Ok(mut n) = self.shared.newest.lock() {
            n.number += 1;
            n.jpeg = jpeg;
            n.timestamp = Some(timestamp);
        }
        self.shared.fresh.notify_all();
    }
}

impl Drop for MjpegServer {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        self.shared.fresh.notify_all();
        // The accept thread blocks in accept(): a connection of our own wakes it.
        let _ = TcpStream::connect_timeout(&self.addr, Duration::from_secs(1));
        if let Some(t) = self.accept.take() {
            let _ = t.join();
        }
    }
}

fn accept_loop(listener: TcpListener, shared: Arc<Shared>) {
    loop {
        let accepted = listener.accept();
        if shared.stop.load(Ordering::Relaxed) {
            break;
        }
        match accepted {
            Ok((tcp, peer)) => {
                let shared = shared.clone();
                let spawned = std::thread::Builder::new()
                    .name("mjpeg-client".into())
                    .spawn(move || {
                        shared.clients.fetch_add(1, Ordering::Relaxed);
                        if let Err(e) = serve_client(tcp, &shared) {
                            tracing::debug!(%peer, "mjpeg client gone: {e}");
                        }
                        shared.clients.fetch_sub(1, Ordering::Relaxed);
                    });
                if let Err(e) = spawned {
                    tracing::warn!("mjpeg: cannot serve {peer}: {e}");
                }
            }
            Err(e) => {
                tracing::warn!("mjpeg: accept: {e}");
                std::thread::sleep(Duration::from_millis(100));
            }
        }
    }
}

fn serve_client(tcp: TcpStream, shared: &Shared) -> std::io::Result<()> {
    tcp.set_nodelay(true)?;
    tcp.set_read_timeout(Some(Duration::from_secs(5)))?;
    tcp.set_write_timeout(Some(Duration::from_secs(5)))?;
    // The request: its head is read and otherwise ignored (any path is the stream).
    let mut reader = BufReader::new(tcp.try_clone()?);
    let mut line = String::new();
    for _ in 0..100 {
        line.clear();
        if reader.read_line(&mut line)? == 0 || line.trim().is_empty() {
            break;
        }
    }
    let mut out = std::io::BufWriter::with_capacity(64 * 1024, tcp);
    write!(
        out,
        "HTTP/1.0 200 OK\r\nServer: uvs camera-server\r\nConnection: close\r\nCache-Control: no-cache, private\r\nPragma: no-cache\r\nContent-Type: multipart/x-mixed-replace; boundary={BOUNDARY}\r\n\r\n"
    )?;
    out.flush()?;
    let mut sent = 0u64;
    while !shared.stop.load(Ordering::Relaxed) {
        let (jpeg, timestamp, number) = {
            let guard = shared
                .newest
                .lock()
                .map_err(|_| std::io::Error::other("poisoned"))?;
            let (n, _) = shared
                .fresh
                .wait_timeout_while(guard, Duration::from_millis(200), |n| {
                    n.number == sent && !shared.stop.load(Ordering::Relaxed)
                })
                .map_err(|_| std::io::Error::other("poisoned"))?;
            if n.number == sent {
                continue;
            }
            (n.jpeg.clone(), n.timestamp, n.number)
        };
        sent = number;
        write!(
            out,
            "--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {}\r\n",
            jpeg.len()
        )?;
        if let Some(t) = timestamp {
            write!(out, "X-Timestamp: {}\r\n", format_timestamp(t))?;
        }
        out.write_all(b"\r\n")?;
        out.write_all(&jpeg)?;
        out.write_all(b"\r\n")?;
        out.flush()?;
    }
    Ok(())
}

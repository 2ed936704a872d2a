//! The camera service on an IP camera's MJPEG stream (`camera.source = { kind = "mjpeg" }`,
//! real time only).
//!
//! A reader thread keeps the stream ([`uvs_mjpeg::MjpegClient`]: reconnects with back-off) and
//! decodes each JPEG straight into a loaned shared-memory frame. No ground truth is read: a
//! frame's capture time is the camera's own `X-Timestamp` where the stream carries one (moved
//! from the wall clock onto CLOCK_MONOTONIC at arrival), else its arrival, and its sequence
//! number is the robot tick of that time (the newest odometry tick that began at or before
//! it), which is what the estimator aligns odometry by. A second frame within one tick, a frame
//! before the run's first tick, a part the stream reader skipped, and a JPEG that does not
//! decode to the configured geometry are each counted and dropped, never a panic; a tick
//! without a frame is a gap in the frame numbers, as for the rendering camera. The counts are
//! logged at the end.
//!
//! The main thread answers the supervisor's control port as every service does; it reports
//! ready for a run only once the stream has delivered its first JPEG (or after
//! [`STREAM_WAIT`], with a warning), so that no run starts before its camera does.

use anyhow::{Context, Result};
use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, SystemTime};
use uvs_bus::Bus;
use uvs_config::CameraSource;
use uvs_mjpeg::{ClientConfig, ClientEvent, HttpUrl, MjpegClient};
use uvs_msg::{FrameHeader, Header, Odometry, StageId, monotonic_ns, topic};
use uvs_service::{Flow, RunEvent, Service, ServiceArgs, Wake, millis};

/// No run yet.
const NO_RUN: u64 = u64::MAX;

/// The longest a run's start waits for the stream's first JPEG.
pub const STREAM_WAIT: Duration = Duration::from_secs(5);

/// Odometry ticks kept to number frames by (a frame older than the oldest is dropped).
const TICKS_KEPT: usize = 64;

/// What the reader thread counted.
#[derive(Debug, Default, Clone, Copy)]
struct Counts {
    sent: u64,
    skipped_parts: u64,
    undecodable: u64,
    same_tick: u64,
    outside_run: u64,
    lost: u64,
    down: Duration,
}

/// The capture time of a frame on CLOCK_MONOTONIC: the camera's wall-clock timestamp moved by
/// the wall-to-monotonic offset read at `arrived_ns`, or the arrival itself. A stamp later than
/// the arrival (a camera clock ahead) is taken as the arrival.
pub fn capture_ns(timestamp: Option<SystemTime>, arrived_ns: u64, arrived_wall: SystemTime) -> u64 {
    let Some(t) = timestamp else {
        return arrived_ns;
    };
    match arrived_wall.duration_since(t) {
        Ok(age) => arrived_ns.saturating_sub(age.as_nanos() as u64),
        Err(_) => arrived_ns,
    }
}

/// Numbers frames by the robot's ticks: tick k began at its odometry's recorded time.
#[derive(Debug, Default)]
pub struct TickClock {
    /// (tick, when it began), oldest first.
    ticks: VecDeque<(u64, u64)>,
}

impl TickClock {
    /// Notes that `tick` began at `ns`.
    pub fn push(&mut self, tick: u64, ns: u64) {
        if self.ticks.back().is_some_and(|&(k, _)| k >= tick) {
            return;
        }
        if self.ticks.len() == TICKS_KEPT {
            self.ticks.pop_front();
        }
        self.ticks.push_back((tick, ns));
    }

    /// Forgets every tick (a new run).
    pub fn clear(&mut self) {
        self.ticks.clear();
    }

    /// The tick of time `ns`: the newest that began at or before it (`None` before the oldest
    /// kept).
    pub fn tick_of(&self, ns: u64) -> Option<u64> {
        self.ticks
            .iter()
            .rev()
            .find(|&&(_, t)| t <= ns)
            .map(|&(k, _)| k)
    }
}

/// Hosts the camera on an MJPEG stream until `EXIT` or a signal.
pub fn run(args: &ServiceArgs, svc: Service) -> Result<()> {
    let s = svc.scenario.clone();
    let CameraSource::Mjpeg {
        url,
        reconnect_ms,
        max_backoff_ms,
        timeout_ms,
        max_part_bytes,
    } = &s.camera.source
    else {
        anyhow::bail!("the MJPEG host without an MJPEG source");
    };
    let config = ClientConfig {
        url: HttpUrl::parse(url).map_err(|e| uvs_service::UsageError(e.to_string()))?,
        reconnect: millis(*reconnect_ms),
        max_backoff: millis(*max_backoff_ms),
        timeout: millis(*timeout_ms),
        max_part_bytes: *max_part_bytes as usize,
    };
    let run = Arc::new(AtomicU64::new(NO_RUN));
    let stop = Arc::new(AtomicBool::new(false));
    let (opened_tx, opened_rx) = crossbeam_channel::bounded::<Result<(), String>>(1);
    let (up_tx, up_rx) = crossbeam_channel::bounded::<()>(1);
    let reader = {
        let (prefix, run, stop) = (args.prefix.clone(), run.clone(), stop.clone());
        std::thread::Builder::new()
            .name("mjpeg".into())
            .spawn(move || read_stream(&prefix, &s, config, &run, &stop, opened_tx, up_tx))
            .context("cannot start the MJPEG reader thread")?
    };
    // Ready only once the frame publisher is there.
    match opened_rx.recv() {
        Ok(Ok(())) => {}
        Ok(Err(e)) => anyhow::bail!("camera: {e}"),
        Err(_) => {
            return reader
                .join()
                .map_err(|_| anyhow::anyhow!("the MJPEG reader thread panicked"))?;
        }
    }
    let mut up = false;
    let served = svc.serve(&[], |wake| {
        if let Wake::Control(RunEvent::Start { run: r, .. }) = wake {
            run.store(*r, Ordering::Relaxed);
            if !up {
                up = up_rx.recv_timeout(STREAM_WAIT).is_ok();
                if !up {
                    tracing::warn!(
                        "camera: no JPEG from the mjpeg stream within {} s: the run starts without frames",
                        STREAM_WAIT.as_secs()
                    );
                }
            }
        }
        Ok(Flow::Continue)
    });
    stop.store(true, Ordering::Relaxed);
    // The reader wakes within its stream timeout; it is not waited for longer than a moment
    // (the process ends, and the stream with it).
    let deadline = std::time::Instant::now() + Duration::from_millis(500);
    while !reader.is_finished() && std::time::Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(10));
    }
    if reader.is_finished() {
        reader
            .join()
            .map_err(|_| anyhow::anyhow!("the MJPEG reader thread panicked"))??;
    }
    served
}

/// Rate-limits a kind of warning: the first few, then every 100th.
fn worth_saying(n: u64) -> bool {
    n <= 5 || n.is_multiple_of(100)
}

fn read_stream(
    prefix: &str,
    s: &uvs_config::Scenario,
    config: ClientConfig,
    run: &AtomicU64,
    stop: &AtomicBool,
    opened: crossbeam_channel::Sender<Result<(), String>>,
    first_jpeg: crossbeam_channel::Sender<()>,
) -> Result<()> {
    let geometry = s.frame_geometry();
    let opened_ports = (|| -> Result<_> {
        let bus = Bus::open(prefix, "camera-mjpeg")?;
        let frame_len = geometry.byte_len()?;
        let frames = bus.frame_publisher(topic::FRAME, frame_len, &uvs_service::frame_qos(s))?;
        let odometry = bus.subscriber::<Odometry>(topic::ODOMETRY, &uvs_service::data_qos(s))?;
        Ok((bus, frames, odometry, frame_len))
    })();
    let (_bus, frames, odometry, frame_len) = match opened_ports {
        Ok(p) => {
            let _ = opened.send(Ok(()));
            p
        }
        Err(e) => {
            let _ = opened.send(Err(format!("{e:#}")));
            return Err(e);
        }
    };
    let url = format!("{}:{}{}", config.url.host, config.url.port, config.url.path);
    let mut client = MjpegClient::new(config);
    let mut clock = TickClock::default();
    let mut counts = Counts::default();
    let mut current = NO_RUN;
    let mut last_seq: Option<u64> = None;
    let mut up = false;
    while let Some(event) = client.next(stop) {
        let arrived = match event {
            ClientEvent::Frame(part, at) => (part, at),
            ClientEvent::Skipped(skip) => {
                counts.skipped_parts += 1;
                if worth_saying(counts.skipped_parts) {
                    tracing::warn!(
                        skipped = counts.skipped_parts,
                        "camera: mjpeg: skipped {skip}"
                    );
                }
                continue;
            }
            ClientEvent::Lost(why) => {
                counts.lost += 1;
                tracing::warn!(
                    lost = counts.lost,
                    "camera: mjpeg stream {url} lost ({why}); reconnecting"
                );
                continue;
            }
            ClientEvent::Reconnected { down } => {
                counts.down += down;
                tracing::warn!(
                    down_ms = down.as_secs_f64() * 1e3,
                    "camera: mjpeg stream {url} back after {:.0} ms",
                    down.as_secs_f64() * 1e3
                );
                continue;
            }
        };
        let arrived_ns = monotonic_ns();
        let arrived_wall = SystemTime::now();
        if !up {
            up = true;
            let _ = first_jpeg.try_send(());
            tracing::info!("camera: mjpeg stream {url} up");
        }
        let (part, _) = arrived;
        let r = run.load(Ordering::Relaxed);
        if r != current {
            current = r;
            clock.clear();
            last_seq = None;
        }
        while let Some(o) = odometry.receive()? {
            if o.run != current {
                continue;
            }
            if let Some(ns) = o
                .header
                .hops()
                .iter()
                .find(|h| h.stage == StageId::Odometry as u32)
                .map(|h| h.recv_ns)
            {
                clock.push(o.header.tick, ns);
            }
        }
        let captured = capture_ns(part.timestamp, arrived_ns, arrived_wall);
        let Some(seq) = clock.tick_of(captured).filter(|_| current != NO_RUN) else {
            counts.outside_run += 1;
            continue;
        };
        if last_seq.is_some_and(|l| seq <= l) {
            counts.same_tick += 1;
            continue;
        }
        let mut loan = frames.loan(frame_len)?;
        if let Err(e) = uvs_jpeg::decode_into(part.jpeg, &geometry, loan.payload_mut()) {
            counts.undecodable += 1;
            if worth_saying(counts.undecodable) {
                tracing::warn!(
                    undecodable = counts.undecodable,
                    "camera: mjpeg: a JPEG skipped: {e}"
                );
            }
            continue;
        }
        // The ticks without a frame are gaps in the numbers, as a rendering camera's skips.
        if let Some(l) = last_seq
            && seq > l + 1
        {
            frames.skip(seq - l - 1);
        }
        let mut header = Header::new(seq);
        header.frame_seq = seq;
        header.capture_ns = captured;
        header.push_hop(StageId::Camera, captured, monotonic_ns());
        *loan.user_header_mut() = FrameHeader {
            header,
            run: current,
            width: geometry.width,
            height: geometry.height,
            stride: geometry.stride,
            format: FrameHeader::format_code(geometry.format),
            valid: 1,
            reserved: 0,
        };
        frames.send(loan)?;
        last_seq = Some(seq);
        counts.sent += 1;
    }
    let c = client.counts();
    tracing::info!(
        frames_sent = counts.sent,
        parts_received = c.frames,
        parts_skipped = counts.skipped_parts,
        undecodable = counts.undecodable,
        second_in_a_tick = counts.same_tick,
        outside_a_run = counts.outside_run,
        lost = counts.lost,
        down_ms = counts.down.as_secs_f64() * 1e3,
        failed_attempts = c.failed_attempts,
        "camera: mjpeg stream {url} counts"
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_are_numbered_by_the_tick_of_their_capture() {
        let mut c = TickClock::default();
        assert_eq!(c.tick_of(5), None);
        for k in 0..100u64 {
            c.push(k, 1_000 + k * 20);
        }
        // Only the newest TICKS_KEPT are kept.
        assert_eq!(c.tick_of(1_000), None);
        assert_eq!(c.tick_of(1_000 + 99 * 20 + 5), Some(99));
        assert_eq!(c.tick_of(1_000 + 50 * 20), Some(50));
        assert_eq!(c.tick_of(1_000 + 50 * 20 - 1), Some(49));
        // Ticks out of order are ignored.
        c.push(10, 0);
        assert_eq!(c.tick_of(1_000 + 99 * 20), Some(99));
        c.clear();
        assert_eq!(c.tick_of(u64::MAX), None);
    }

    #[test]
    fn a_camera_timestamp_is_moved_onto_the_monotonic_clock() {
        let wall = SystemTime::UNIX_EPOCH + Duration::from_secs(1_700_000_000);
        let ts = wall - Duration::from_micros(3_500);
        assert_eq!(
            capture_ns(Some(ts), 10_000_000, wall),
            10_000_000 - 3_500_000
        );
        assert_eq!(capture_ns(None, 10_000_000, wall), 10_000_000);
        // A camera clock ahead of ours: the arrival.
        assert_eq!(
            capture_ns(Some(wall + Duration::from_secs(1)), 10_000_000, wall),
            10_000_000
        );
    }
}

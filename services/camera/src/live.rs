//! The camera service on a live source, real time only: an IP camera's MJPEG stream
//! (`camera.source = { kind = "mjpeg" }`, [`MjpegSource`]) or a local V4L2 device
//! (`kind = "v4l2"`, `crate::v4l2`, behind the `v4l2` feature).
//!
//! A reader thread takes the source's frames and decodes each (JPEG, YUYV, RGB24 or grey)
//! straight into a loaned shared-memory frame. No ground truth is read: a frame's capture time
//! is the source's own (the MJPEG part's `X-Timestamp`, moved from the wall clock onto
//! CLOCK_MONOTONIC at arrival; the V4L2 buffer's monotonic timestamp), else its arrival, and
//! its sequence number is the robot tick of that time (the newest odometry tick that began at
//! or before it), which is what the estimator aligns odometry by. A second frame within one
//! tick, a frame before the run's first tick, a part the stream reader skipped, and a frame
//! that does not decode to the configured geometry are each counted and dropped, never a
//! panic; a tick without a frame is a gap in the frame numbers, as for the rendering camera.
//! The counts are logged at the end.
//!
//! The main thread answers the supervisor's control port as every service does; it reports
//! ready for a run only once the source has delivered its first frame (or after
//! [`STREAM_WAIT`], with a warning), so that no run starts before its camera does.

use anyhow::{Context, Result};
use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, SystemTime};
use uvs_bus::Bus;
use uvs_config::CameraSource;
use uvs_core::image::{FrameGeometry, PixelFormat};
use uvs_mjpeg::{ClientConfig, ClientEvent, HttpUrl, MjpegClient};
use uvs_msg::{FrameHeader, Header, Odometry, StageId, monotonic_ns, topic};
use uvs_service::{Flow, RunEvent, Service, ServiceArgs, Wake, millis};

/// No run yet.
const NO_RUN: u64 = u64::MAX;

/// The longest a run's start waits for the source's first frame.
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

/// How a live frame's bytes are laid out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Encoding {
    /// A JPEG.
    Jpeg,
    /// YUYV 4:2:2 (Y0 U Y1 V per two pixels), rows `stride` bytes apart.
    Yuyv {
        /// Pixels per row.
        width: u32,
        /// Rows.
        height: u32,
        /// Bytes per row.
        stride: u32,
    },
    /// R G B bytes per pixel.
    Rgb24 {
        /// Pixels per row.
        width: u32,
        /// Rows.
        height: u32,
        /// Bytes per row.
        stride: u32,
    },
    /// One grey byte per pixel.
    Grey {
        /// Pixels per row.
        width: u32,
        /// Rows.
        height: u32,
        /// Bytes per row.
        stride: u32,
    },
}

/// One frame of a live source.
#[derive(Debug, Clone, Copy)]
pub struct LiveFrame<'a> {
    /// Its bytes.
    pub data: &'a [u8],
    /// Their layout.
    pub encoding: Encoding,
    /// When it was captured, CLOCK_MONOTONIC ns.
    pub captured_ns: u64,
}

/// What a live source gave.
#[derive(Debug)]
pub enum LiveEvent<'a> {
    /// A frame.
    Frame(LiveFrame<'a>),
    /// Something skipped (why).
    Skipped(String),
    /// The source was lost (why); it is reopened.
    Lost(String),
    /// The source is back after `down` without it.
    Reconnected {
        /// Time without it.
        down: Duration,
    },
}

/// A source of live frames, read on the camera's reader thread.
pub trait LiveSource: Send {
    /// The next event, blocking; `None` once `stop` is set.
    fn next(&mut self, stop: &AtomicBool) -> Option<LiveEvent<'_>>;
    /// What it is, for the log (a URL, a device).
    fn name(&self) -> String;
    /// Its own counts, for the last log line.
    fn counts(&self) -> String;
}

/// Why a live frame could not become a frame of the configured geometry.
#[derive(Debug, thiserror::Error)]
pub enum DecodeError {
    /// The JPEG did not decode into the geometry.
    #[error(transparent)]
    Jpeg(#[from] uvs_jpeg::JpegError),
    /// A raw frame of another size.
    #[error("a {width}×{height} frame, where {frame_width}×{frame_height} was expected")]
    Size {
        /// Its width.
        width: u32,
        /// Its height.
        height: u32,
        /// The configured width.
        frame_width: u32,
        /// The configured height.
        frame_height: u32,
    },
    /// A raw frame shorter than its layout says.
    #[error("a raw frame of {len} bytes, its layout needs {needed}")]
    Short {
        /// Its length.
        len: usize,
        /// The bytes its layout needs.
        needed: usize,
    },
}

/// BT.601 (limited range) YCbCr to R G B.
fn yuv_to_rgb(y: u8, u: u8, v: u8) -> [u8; 3] {
    let c = 1.164_383 * (y as f64 - 16.0);
    let (d, e) = (u as f64 - 128.0, v as f64 - 128.0);
    let q = |x: f64| x.round().clamp(0.0, 255.0) as u8;
    [
        q(c + 1.596_027 * e),
        q(c - 0.391_762 * d - 0.812_968 * e),
        q(c + 2.017_232 * d),
    ]
}

/// Decodes a live frame into `out`, a frame of `geometry` (converting colour: a colour
/// source into a mono8 frame gives its luma, a grey one into rgb8 grey in every channel).
pub fn decode_into(
    frame: &LiveFrame<'_>,
    geometry: &FrameGeometry,
    out: &mut [u8],
) -> Result<(), DecodeError> {
    let (width, height, stride, bytes_per_pixel) = match frame.encoding {
        Encoding::Jpeg => return Ok(uvs_jpeg::decode_into(frame.data, geometry, out)?),
        Encoding::Yuyv {
            width,
            height,
            stride,
        } => (width, height, stride, 2),
        Encoding::Rgb24 {
            width,
            height,
            stride,
        } => (width, height, stride, 3),
        Encoding::Grey {
            width,
            height,
            stride,
        } => (width, height, stride, 1),
    };
    if (width, height) != (geometry.width, geometry.height) {
        return Err(DecodeError::Size {
            width,
            height,
            frame_width: geometry.width,
            frame_height: geometry.height,
        });
    }
    let (w, h, stride) = (width as usize, height as usize, stride as usize);
    let row = w * bytes_per_pixel;
    let needed = if h == 0 {
        0
    } else {
        (h - 1) * stride.max(row) + row
    };
    if stride < row
        || frame.data.len() < needed
        || out.len() < geometry.byte_len().unwrap_or(usize::MAX)
    {
        return Err(DecodeError::Short {
            len: frame.data.len(),
            needed,
        });
    }
    let ch = geometry.format.channels();
    let out_stride = geometry.stride as usize;
    for y in 0..h {
        let src = &frame.data[y * stride..y * stride + row];
        let dst = &mut out[y * out_stride..y * out_stride + w * ch];
        match (frame.encoding, geometry.format) {
            (Encoding::Yuyv { .. }, PixelFormat::Mono8) => {
                for (d, s) in dst.iter_mut().zip(src.chunks_exact(2)) {
                    // Full-range grey from limited-range luma.
                    *d = (1.164_383 * (s[0] as f64 - 16.0)).round().clamp(0.0, 255.0) as u8;
                }
            }
            (Encoding::Yuyv { .. }, PixelFormat::Rgb8) => {
                for (d, s) in dst.chunks_exact_mut(6).zip(src.chunks_exact(4)) {
                    d[..3].copy_from_slice(&yuv_to_rgb(s[0], s[1], s[3]));
                    d[3..].copy_from_slice(&yuv_to_rgb(s[2], s[1], s[3]));
                }
                if w % 2 == 1 {
                    // An odd last pixel shares the pair it starts.
                    let s = &src[(w - 1) * 2..];
                    let (u, v) = (s[1], s.get(3).copied().unwrap_or(128));
                    dst[(w - 1) * 3..].copy_from_slice(&yuv_to_rgb(s[0], u, v));
                }
            }
            (Encoding::Rgb24 { .. }, PixelFormat::Rgb8)
            | (Encoding::Grey { .. }, PixelFormat::Mono8) => {
                dst.copy_from_slice(src);
            }
            (Encoding::Rgb24 { .. }, PixelFormat::Mono8) => {
                for (d, s) in dst.iter_mut().zip(src.chunks_exact(3)) {
                    let l = 0.299 * s[0] as f64 + 0.587 * s[1] as f64 + 0.114 * s[2] as f64;
                    *d = l.round().clamp(0.0, 255.0) as u8;
                }
            }
            (Encoding::Grey { .. }, PixelFormat::Rgb8) => {
                for (d, &s) in dst.chunks_exact_mut(3).zip(src) {
                    d.fill(s);
                }
            }
            (Encoding::Jpeg, _) => unreachable!("decoded above"),
        }
    }
    Ok(())
}

/// An IP camera's MJPEG stream as a live source.
pub struct MjpegSource {
    client: MjpegClient,
    url: String,
}

impl MjpegSource {
    /// The stream of `config`.
    pub fn new(config: ClientConfig) -> Self {
        let url = format!("{}:{}{}", config.url.host, config.url.port, config.url.path);
        Self {
            client: MjpegClient::new(config),
            url,
        }
    }
}

impl LiveSource for MjpegSource {
    fn next(&mut self, stop: &AtomicBool) -> Option<LiveEvent<'_>> {
        Some(match self.client.next(stop)? {
            ClientEvent::Frame(part, _) => LiveEvent::Frame(LiveFrame {
                data: part.jpeg,
                encoding: Encoding::Jpeg,
                captured_ns: capture_ns(part.timestamp, monotonic_ns(), SystemTime::now()),
            }),
            ClientEvent::Skipped(skip) => LiveEvent::Skipped(skip.to_string()),
            ClientEvent::Lost(why) => LiveEvent::Lost(why),
            ClientEvent::Reconnected { down } => LiveEvent::Reconnected { down },
        })
    }

    fn name(&self) -> String {
        format!("mjpeg stream {}", self.url)
    }

    fn counts(&self) -> String {
        let c = self.client.counts();
        format!(
            "parts_received={} failed_attempts={}",
            c.frames, c.failed_attempts
        )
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

/// The live source a scenario's `camera.source` names.
pub fn open_source(s: &uvs_config::Scenario) -> Result<Box<dyn LiveSource>> {
    match &s.camera.source {
        CameraSource::Mjpeg {
            url,
            reconnect_ms,
            max_backoff_ms,
            timeout_ms,
            max_part_bytes,
        } => Ok(Box::new(MjpegSource::new(ClientConfig {
            url: HttpUrl::parse(url).map_err(|e| uvs_service::UsageError(e.to_string()))?,
            reconnect: millis(*reconnect_ms),
            max_backoff: millis(*max_backoff_ms),
            timeout: millis(*timeout_ms),
            max_part_bytes: *max_part_bytes as usize,
        }))),
        #[cfg(feature = "v4l2")]
        CameraSource::V4l2 { .. } => Ok(Box::new(crate::v4l2::V4l2Source::open(s)?)),
        #[cfg(not(feature = "v4l2"))]
        CameraSource::V4l2 { device, .. } => Err(uvs_service::UsageError(format!(
            "camera.source.kind = \"v4l2\" ({}): this uvs-camera was built without the v4l2 feature (cargo build --release -p uvs-cli --features v4l2; it needs libclang for the V4L2 bindings)",
            device.display()
        ))
        .into()),
        other => anyhow::bail!("camera.source.kind = {:?} is not a live source", other.kind()),
    }
}

/// Hosts the camera on its live source until `EXIT` or a signal.
pub fn run(args: &ServiceArgs, svc: Service) -> Result<()> {
    let s = svc.scenario.clone();
    let source = open_source(&s)?;
    let run = Arc::new(AtomicU64::new(NO_RUN));
    let stop = Arc::new(AtomicBool::new(false));
    let (opened_tx, opened_rx) = crossbeam_channel::bounded::<Result<(), String>>(1);
    let (up_tx, up_rx) = crossbeam_channel::bounded::<()>(1);
    let name = source.name();
    let reader = {
        let (prefix, run, stop) = (args.prefix.clone(), run.clone(), stop.clone());
        std::thread::Builder::new()
            .name("camera-live".into())
            .spawn(move || read_live(&prefix, &s, source, &run, &stop, opened_tx, up_tx))
            .context("cannot start the camera's reader thread")?
    };
    // Ready only once the frame publisher is there.
    match opened_rx.recv() {
        Ok(Ok(())) => {}
        Ok(Err(e)) => anyhow::bail!("camera: {e}"),
        Err(_) => {
            return reader
                .join()
                .map_err(|_| anyhow::anyhow!("the camera's reader thread panicked"))?;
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
                        "camera: no frame from the {name} within {} s: the run starts without frames",
                        STREAM_WAIT.as_secs()
                    );
                }
            }
        }
        Ok(Flow::Continue)
    });
    stop.store(true, Ordering::Relaxed);
    // The reader wakes at its source's next frame (or timeout); it is not waited for longer
    // than a moment (the process ends, and the source with it).
    let deadline = std::time::Instant::now() + Duration::from_millis(500);
    while !reader.is_finished() && std::time::Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(10));
    }
    if reader.is_finished() {
        reader
            .join()
            .map_err(|_| anyhow::anyhow!("the camera's reader thread panicked"))??;
    }
    served
}

/// Rate-limits a kind of warning: the first few, then every 100th.
fn worth_saying(n: u64) -> bool {
    n <= 5 || n.is_multiple_of(100)
}

fn read_live(
    prefix: &str,
    s: &uvs_config::Scenario,
    mut source: Box<dyn LiveSource>,
    run: &AtomicU64,
    stop: &AtomicBool,
    opened: crossbeam_channel::Sender<Result<(), String>>,
    first_frame: crossbeam_channel::Sender<()>,
) -> Result<()> {
    let geometry = s.frame_geometry();
    let opened_ports = (|| -> Result<_> {
        let bus = Bus::open(prefix, "camera-live")?;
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
    let name = source.name();
    let mut clock = TickClock::default();
    let mut counts = Counts::default();
    let mut current = NO_RUN;
    let mut last_seq: Option<u64> = None;
    let mut up = false;
    while let Some(event) = source.next(stop) {
        let frame = match event {
            LiveEvent::Frame(frame) => frame,
            LiveEvent::Skipped(why) => {
                counts.skipped_parts += 1;
                if worth_saying(counts.skipped_parts) {
                    tracing::warn!(
                        skipped = counts.skipped_parts,
                        "camera: {name}: skipped {why}"
                    );
                }
                continue;
            }
            LiveEvent::Lost(why) => {
                counts.lost += 1;
                tracing::warn!(
                    lost = counts.lost,
                    "camera: {name} lost ({why}); reconnecting"
                );
                continue;
            }
            LiveEvent::Reconnected { down } => {
                counts.down += down;
                tracing::warn!(
                    down_ms = down.as_secs_f64() * 1e3,
                    "camera: {name} back after {:.0} ms",
                    down.as_secs_f64() * 1e3
                );
                continue;
            }
        };
        if !up {
            up = true;
            let _ = first_frame.try_send(());
            tracing::info!("camera: {name} up");
        }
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
            if let Some(ns) = o.header.received_at(StageId::Odometry) {
                clock.push(o.header.tick, ns);
            }
        }
        let captured = frame.captured_ns;
        let Some(seq) = clock.tick_of(captured).filter(|_| current != NO_RUN) else {
            counts.outside_run += 1;
            continue;
        };
        if last_seq.is_some_and(|l| seq <= l) {
            counts.same_tick += 1;
            continue;
        }
        let mut loan = frames.loan(frame_len)?;
        if let Err(e) = decode_into(&frame, &geometry, loan.payload_mut()) {
            counts.undecodable += 1;
            if worth_saying(counts.undecodable) {
                tracing::warn!(
                    undecodable = counts.undecodable,
                    "camera: {name}: a frame skipped: {e}"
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
        *loan.user_header_mut() = FrameHeader::of(header, current, &geometry);
        frames.send(loan)?;
        last_seq = Some(seq);
        counts.sent += 1;
    }
    tracing::info!(
        frames_sent = counts.sent,
        parts_skipped = counts.skipped_parts,
        undecodable = counts.undecodable,
        second_in_a_tick = counts.same_tick,
        outside_a_run = counts.outside_run,
        lost = counts.lost,
        down_ms = counts.down.as_secs_f64() * 1e3,
        "camera: {name} counts {}",
        source.counts()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn raw(encoding: Encoding, data: &[u8]) -> LiveFrame<'_> {
        LiveFrame {
            data,
            encoding,
            captured_ns: 0,
        }
    }

    #[test]
    fn yuyv_frames_are_converted_to_rgb_and_grey() {
        // Two pixels: white and black, sharing neutral chroma; then limited-range red.
        let g = FrameGeometry::packed(2, 2, PixelFormat::Rgb8);
        let yuyv = Encoding::Yuyv {
            width: 2,
            height: 2,
            stride: 4,
        };
        let data = [235, 128, 16, 128, 81, 90, 81, 240];
        let mut out = vec![0u8; 12];
        decode_into(&raw(yuyv, &data), &g, &mut out).unwrap();
        assert_eq!(&out[..6], &[255, 255, 255, 0, 0, 0]);
        let red = &out[6..9];
        assert!(red[0] >= 250 && red[1] <= 5 && red[2] <= 5, "{red:?}");
        let mono = FrameGeometry::packed(2, 2, PixelFormat::Mono8);
        let mut grey = vec![0u8; 4];
        decode_into(&raw(yuyv, &data), &mono, &mut grey).unwrap();
        assert_eq!(&grey[..2], &[255, 0]);
        // Grey and RGB24 sources into either format.
        let grey_src = Encoding::Grey {
            width: 2,
            height: 2,
            stride: 3,
        };
        decode_into(&raw(grey_src, &[7, 8, 0, 9, 10, 0]), &g, &mut out).unwrap();
        assert_eq!(out, [7, 7, 7, 8, 8, 8, 9, 9, 9, 10, 10, 10]);
        let rgb = Encoding::Rgb24 {
            width: 2,
            height: 2,
            stride: 6,
        };
        decode_into(&raw(rgb, &[200, 100, 50].repeat(4)), &mono, &mut grey).unwrap();
        assert_eq!(grey, [124; 4]);
    }

    #[test]
    fn raw_frames_of_another_size_or_short_are_refused() {
        let g = FrameGeometry::packed(4, 2, PixelFormat::Rgb8);
        let mut out = vec![0u8; 24];
        let wrong = Encoding::Yuyv {
            width: 2,
            height: 2,
            stride: 4,
        };
        assert!(matches!(
            decode_into(&raw(wrong, &[0; 8]), &g, &mut out),
            Err(DecodeError::Size { width: 2, .. })
        ));
        let short = Encoding::Yuyv {
            width: 4,
            height: 2,
            stride: 8,
        };
        assert!(matches!(
            decode_into(&raw(short, &[0; 12]), &g, &mut out),
            Err(DecodeError::Short {
                len: 12,
                needed: 16
            })
        ));
    }

    proptest! {
        /// Any bytes in any raw layout: a frame or an error, never a panic.
        #[test]
        fn raw_frames_of_any_bytes_never_panic(
            data in proptest::collection::vec(any::<u8>(), 0..400),
            w in 1u32..12, h in 1u32..8, pad in 0u32..4, kind in 0u8..3, rgb in any::<bool>()
        ) {
            let bpp = [2, 3, 1][kind as usize];
            let stride = w * bpp + pad;
            let encoding = match kind {
                0 => Encoding::Yuyv { width: w, height: h, stride },
                1 => Encoding::Rgb24 { width: w, height: h, stride },
                _ => Encoding::Grey { width: w, height: h, stride },
            };
            let g = FrameGeometry::packed(w, h, if rgb { PixelFormat::Rgb8 } else { PixelFormat::Mono8 });
            let mut out = vec![0u8; g.byte_len().unwrap()];
            let r = decode_into(&raw(encoding, &data), &g, &mut out);
            prop_assert_eq!(r.is_ok(), data.len() >= ((h - 1) * stride + w * bpp) as usize);
        }
    }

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

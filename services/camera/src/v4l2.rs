//! A local V4L2 camera as a live source (`camera.source = { kind = "v4l2", device, fps,
//! fourcc }`; the `v4l2` feature). The device is asked for `camera.width` × `camera.height` in
//! `fourcc` at `fps`, through memory-mapped buffers; a device that grants another size or
//! format is refused at start, naming what it granted. Each buffer's capture time is its
//! driver timestamp where the driver stamps on CLOCK_MONOTONIC (most UVC webcams), else its
//! dequeue time.
//!
//! Not run on the machine this was built on (it has no video device): the decoding of its
//! formats ([`crate::live::decode_into`]) is tested without one, and opening a device that is
//! not there is refused with its path.

use crate::live::{Encoding, LiveEvent, LiveFrame, LiveSource};
use anyhow::{Context, Result};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;
use uvs_config::{CameraSource, Scenario};
use uvs_msg::monotonic_ns;
use v4l::buffer::{Flags, Type};
use v4l::io::mmap::Stream;
use v4l::io::traits::CaptureStream;
use v4l::video::Capture;
use v4l::{Device, Format, FourCC};

/// Buffers the driver fills in turn.
const BUFFERS: u32 = 4;

/// How long one wait for a buffer lasts before `stop` is looked at again.
const POLL: Duration = Duration::from_millis(200);

/// A V4L2 capture device, streaming.
pub struct V4l2Source {
    /// Declared before the device: the buffers are unmapped before it closes.
    stream: Stream<'static>,
    _device: Device,
    path: PathBuf,
    encoding: Encoding,
    fourcc: String,
    frames: u64,
    timeouts: u64,
    /// The last buffer failed: wait a little before the next attempt.
    failing: bool,
    /// The stream is on (its first buffer was taken).
    started: bool,
}

impl V4l2Source {
    /// Opens and configures the device of the scenario's `camera.source`.
    pub fn open(s: &Scenario) -> Result<Self> {
        let CameraSource::V4l2 {
            device,
            fps,
            fourcc,
        } = &s.camera.source
        else {
            anyhow::bail!("not a V4L2 source");
        };
        let usage = |what: String| {
            uvs_service::UsageError(format!("camera.source.device {}: {what}", device.display()))
        };
        let dev = Device::with_path(device).map_err(|e| usage(format!("cannot open: {e}")))?;
        let code: [u8; 4] = fourcc
            .as_bytes()
            .try_into()
            .map_err(|_| usage(format!("fourcc {fourcc:?} is not four characters")))?;
        let asked = Format::new(s.camera.width, s.camera.height, FourCC::new(&code));
        let got = dev
            .set_format(&asked)
            .map_err(|e| usage(format!("cannot set the format: {e}")))?;
        if got.width != asked.width || got.height != asked.height || got.fourcc != asked.fourcc {
            return Err(usage(format!(
                "asked {}×{} {fourcc}, the device gives {}×{} {} (set camera.width, camera.height and camera.source.fourcc to a mode it has: v4l2-ctl --list-formats-ext)",
                asked.width, asked.height, got.width, got.height, got.fourcc
            ))
            .into());
        }
        let fps_int = fps.round().max(1.0) as u32;
        if let Err(e) = dev.set_params(&v4l::video::capture::Parameters::with_fps(fps_int)) {
            tracing::warn!(
                "camera: {}: cannot ask for {fps_int} fps: {e}",
                device.display()
            );
        }
        let (width, height, stride) = (got.width, got.height, got.stride);
        let encoding = match fourcc.as_str() {
            "YUYV" => Encoding::Yuyv {
                width,
                height,
                stride,
            },
            "RGB3" => Encoding::Rgb24 {
                width,
                height,
                stride,
            },
            "GREY" => Encoding::Grey {
                width,
                height,
                stride,
            },
            _ => Encoding::Jpeg,
        };
        let stream = Stream::with_buffers(&dev, Type::VideoCapture, BUFFERS)
            .with_context(|| format!("{}: cannot map its buffers", device.display()))?;
        Ok(Self {
            stream,
            _device: dev,
            path: device.clone(),
            encoding,
            fourcc: fourcc.clone(),
            frames: 0,
            timeouts: 0,
            failing: false,
            started: false,
        })
    }
}

impl LiveSource for V4l2Source {
    fn next(&mut self, stop: &AtomicBool) -> Option<LiveEvent<'_>> {
        if std::mem::take(&mut self.failing) {
            std::thread::sleep(Duration::from_millis(500));
        }
        // Wait for a filled buffer in slices, looking at `stop` between (the stream is started,
        // and its buffers queued, by its first `next`, which waits as long as it takes).
        let handle = self._device.handle();
        while self.started {
            if stop.load(Ordering::Relaxed) {
                return None;
            }
            match handle.poll(libc::POLLIN, POLL.as_millis() as i32) {
                Ok(0) => self.timeouts += 1,
                Ok(_) => break,
                Err(e) => {
                    self.failing = true;
                    return Some(LiveEvent::Lost(e.to_string()));
                }
            }
        }
        self.started = true;
        match self.stream.next() {
            Ok((buf, meta)) => {
                let arrived = monotonic_ns();
                let monotonic = meta.flags & Flags::TIMESTAMP_MASK == Flags::TIMESTAMP_MONOTONIC;
                let stamped = meta.timestamp.sec as i128 * 1_000_000_000
                    + meta.timestamp.usec as i128 * 1_000;
                let captured_ns = if monotonic && stamped > 0 && stamped <= arrived as i128 {
                    stamped as u64
                } else {
                    arrived
                };
                self.frames += 1;
                let used = (meta.bytesused as usize).min(buf.len());
                let data = if used > 0 { &buf[..used] } else { buf };
                Some(LiveEvent::Frame(LiveFrame {
                    data,
                    encoding: self.encoding,
                    captured_ns,
                }))
            }
            Err(e) => {
                self.failing = true;
                Some(LiveEvent::Lost(e.to_string()))
            }
        }
    }

    fn name(&self) -> String {
        format!("v4l2 device {} ({})", self.path.display(), self.fourcc)
    }

    fn counts(&self) -> String {
        format!("buffers={} waits_over_200ms={}", self.frames, self.timeouts)
    }
}

//! `uvs record`: attaches to a running pipeline under its prefix, taps every data topic (or the
//! ones asked for) and writes each sample it takes, with its header's stamps, into an MCAP file
//! ([`uvs_record`]).
//!
//! It attaches as the probe does and holds a real-time pipeline back no more than the probe: its
//! taps drop their oldest sample when full and have no listeners, so publishers send it no
//! wake-ups; it drains them on its own 2 ms clock. What it misses it counts from the publishers'
//! numbers and writes into the file as gaps. It publishes how far it has every tick
//! (`uvs/recorder_progress`), by which the supervisor of a lock-step run started with `--record`
//! paces the pipeline, so such a recording is complete. Frames are kept whole, every Nth, or as headers only
//! (`--frames`). On Ctrl-C, SIGTERM or `--duration` it takes what is still queued, writes the
//! file's summary and exits.

pub mod mcap;
pub mod view;

use anyhow::{Context, Result};
use serde::Serialize;
use std::path::PathBuf;
use std::time::{Duration, Instant};
use uvs_bus::{Bus, Flow, FrameTap, Stopped, Tap, WaitMode, serve};
use uvs_msg::{
    ClockOffset, CommandMsg, EstimateMsg, EstimatorInput, Features, Odometry, RobotTwist,
    SampleType, StageId, Truth, topic,
};
use uvs_record::{Compression, RecordWriter, Recordable, RecordingSummary, WriteOptions};
use view::{View, ViewImage, ViewOptions};

/// Which frames keep their pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameKeep {
    /// Every frame.
    Every,
    /// Every Nth frame of each frame topic (the first, the N+1st, …); the others as headers.
    Nth(u64),
    /// None: headers only (the frames' stamps, without the images).
    None,
}

impl FrameKeep {
    /// Does the `index`th frame of a topic (from 0) keep its pixels?
    pub fn keeps(self, index: u64) -> bool {
        match self {
            FrameKeep::Every => true,
            FrameKeep::Nth(n) => index.is_multiple_of(n),
            FrameKeep::None => false,
        }
    }
}

impl std::str::FromStr for FrameKeep {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "every" => Ok(FrameKeep::Every),
            "none" => Ok(FrameKeep::None),
            n => match n.parse::<u64>() {
                Ok(0) | Err(_) => Err(format!(
                    "{s:?}: expected every, none or a whole number N ≥ 1 (every Nth frame)"
                )),
                Ok(1) => Ok(FrameKeep::Every),
                Ok(n) => Ok(FrameKeep::Nth(n)),
            },
        }
    }
}

/// The recorder's command line.
#[derive(Debug, Clone, clap::Args)]
pub struct RecordArgs {
    /// The run prefix of the pipeline to record (`uvs run` prints it, or give it --prefix).
    #[arg(long)]
    pub prefix: String,
    /// The MCAP file to write.
    #[arg(long)]
    pub out: PathBuf,
    /// The topics to record, comma-separated (default: every data topic of the pipeline).
    #[arg(long, value_delimiter = ',')]
    pub topics: Vec<String>,
    /// Which frames keep their pixels: every, none (headers only) or N (every Nth). The latency
    /// stage's frames (`uvs/frame_delayed`) keep only their headers while the camera's own are
    /// recorded: their pixels are the same.
    #[arg(long, default_value = "every")]
    pub frames: FrameKeep,
    /// Chunk compression: zstd or none.
    #[arg(long, default_value = "zstd", value_parser = parse_compression)]
    pub compression: Compression,
    /// Write no CRC32s of the chunks and the data section (as rosbag2's `fastwrite`): ~1.5 % of
    /// a core less for an uncompressed 640×480 rgb8 50 Hz camera; damage is then not detected.
    #[arg(long)]
    pub no_crc: bool,
    /// How the view channels show the camera's frames (`view/camera`, for Foxglove): jpeg, raw
    /// or none. The frames' own channels keep their pixels as `--frames` says either way.
    #[arg(long, default_value = "jpeg")]
    pub view_image: ViewImage,
    /// Show every Nth camera frame in `view/camera` and draw the markers over it (5: 10 Hz of a
    /// 50 Hz camera; a JPEG of 640×480 costs ~4 ms of a core; 1: every frame).
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u64).range(1..))]
    pub view_every: u64,
    /// The run's config (and its --set overrides): the true camera, for the true marker
    /// positions and the errors in the view channels, kept in the file too.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// An override of the config, `key=value` (repeatable).
    #[arg(long = "set", requires = "config")]
    pub overrides: Vec<String>,
    /// The recorder is attached before the run starts (`uvs run --record`): what it missed
    /// before the first sample it saw of a topic counts as a gap too (publishers number from 0).
    #[arg(long)]
    pub from_start: bool,
    /// Stop after this many seconds (default: until Ctrl-C or SIGTERM).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Do not print the summary table.
    #[arg(long)]
    pub quiet: bool,
}

fn parse_compression(s: &str) -> Result<Compression, String> {
    match s {
        "zstd" => Ok(Compression::Zstd),
        "none" => Ok(Compression::None),
        _ => Err(format!("{s:?}: expected zstd or none")),
    }
}

/// A bad command line (exit status 2).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct UsageError(pub String);

/// The exit status of a failed recording: 2 for bad input (a bad prefix, a recorder already
/// attached to it, an unknown topic, a bad file), 1 otherwise.
pub fn exit_status(e: &anyhow::Error) -> u8 {
    if e.downcast_ref::<UsageError>().is_some() {
        return 2;
    }
    if let Some(r) = e.downcast_ref::<uvs_record::RecordError>() {
        return if r.is_bad_input() { 2 } else { 1 };
    }
    uvs_service::observer::exit_status(e)
}

/// What was recorded.
#[derive(Debug, Clone, Serialize)]
pub struct RecordReport {
    /// The file.
    pub out: PathBuf,
    /// Its size, bytes.
    pub bytes: u64,
    /// How long the recorder was attached, s.
    pub attached_s: f64,
    /// Per topic: samples, gaps, restarts.
    pub summary: RecordingSummary,
}

impl RecordReport {
    /// The report as a table.
    pub fn table(&self) -> String {
        let mut s = format!(
            "recorded {} ({:.1} MB) for {:.1} s\n{:<26} {:>9} {:>6} {:>9}\n",
            self.out.display(),
            self.bytes as f64 / 1e6,
            self.attached_s,
            "topic",
            "samples",
            "gaps",
            "restarts"
        );
        for (topic, c) in &self.summary.topics {
            s += &format!(
                "{topic:<26} {:>9} {:>6} {:>9}\n",
                c.messages, c.gaps, c.restarts
            );
        }
        s
    }
}

/// One tapped topic of any sample type.
trait AnyTap {
    /// Writes every queued sample; returns the (run, tick) of the newest. `camera_tapped`: the
    /// camera's own frames are being recorded.
    fn drain(
        &mut self,
        out: &mut Writer,
        view: &mut View,
        now_ns: u64,
        camera_tapped: bool,
    ) -> Result<Option<(u64, u64)>>;
    /// The topic.
    fn topic(&self) -> &'static str;
}

type Writer = uvs_record::FileRecordWriter;

/// A sample type the view may show.
trait Shown: Recordable + std::fmt::Debug + uvs_msg::ZeroCopySend + 'static {
    /// Gives a sample of `topic` to the view.
    fn show(&self, _topic: &str, _view: &mut View, _out: &mut Writer, _now_ns: u64) -> Result<()> {
        Ok(())
    }
}

impl Shown for Truth {
    fn show(&self, topic: &str, view: &mut View, out: &mut Writer, now_ns: u64) -> Result<()> {
        match topic {
            topic::TRUTH => view.truth(out, now_ns, self),
            _ => Ok(()),
        }
    }
}

impl Shown for EstimateMsg {
    fn show(&self, topic: &str, view: &mut View, out: &mut Writer, now_ns: u64) -> Result<()> {
        match topic {
            topic::ESTIMATE => view.estimate(out, now_ns, self),
            _ => Ok(()),
        }
    }
}

impl Shown for Features {
    fn show(&self, topic: &str, view: &mut View, out: &mut Writer, now_ns: u64) -> Result<()> {
        match topic {
            topic::FEATURES => view.features(out, now_ns, self),
            topic::OBSERVED => view.direct(out, now_ns, self),
            _ => Ok(()),
        }
    }
}

impl Shown for Odometry {}
impl Shown for CommandMsg {}
impl Shown for RobotTwist {}
impl Shown for EstimatorInput {}
impl Shown for ClockOffset {}

struct Typed<T: Shown> {
    topic: &'static str,
    tap: Tap<T>,
}

impl<T: Shown> AnyTap for Typed<T> {
    fn drain(
        &mut self,
        out: &mut Writer,
        view: &mut View,
        now_ns: u64,
        _: bool,
    ) -> Result<Option<(u64, u64)>> {
        let mut newest = None;
        while let Some(x) = self.tap.receive()? {
            out.write(self.topic, now_ns, &x)?;
            x.show(self.topic, view, out, now_ns)?;
            if let (Some(run), Some(h)) = (x.run(), x.header()) {
                newest = Some((run, h.tick));
            }
        }
        Ok(newest)
    }

    fn topic(&self) -> &'static str {
        self.topic
    }
}

struct Frames {
    topic: &'static str,
    tap: FrameTap,
    keep: FrameKeep,
    seen: u64,
}

impl AnyTap for Frames {
    fn drain(
        &mut self,
        out: &mut Writer,
        view: &mut View,
        now_ns: u64,
        camera_tapped: bool,
    ) -> Result<Option<(u64, u64)>> {
        let mut newest = None;
        // The latency stage's frames are the camera's, later: their pixels are kept only where
        // the camera's are not recorded (a host that gets the frames across a link).
        let mirror = self.topic == topic::FRAME_DELAYED && camera_tapped;
        loop {
            let keep = self.keep.keeps(self.seen) && !mirror;
            let topic = self.topic;
            let wrote = self
                .tap
                .receive_with(|header, pixels| -> Result<(u64, u64)> {
                    out.write_frame(topic, now_ns, header, keep.then_some(pixels))?;
                    // The view shows frames whatever `--frames` keeps (`--frames none` with a
                    // JPEG view: the camera as JPEG only).
                    if topic == topic::FRAME {
                        view.frame(out, now_ns, header, Some(pixels))?;
                    }
                    Ok((header.run, header.header.tick))
                })?;
            match wrote {
                Some(result) => newest = Some(result?),
                None => return Ok(newest),
            }
            self.seen += 1;
        }
    }

    fn topic(&self) -> &'static str {
        self.topic
    }
}

/// Taps a topic; `None` if it is not there (yet).
type Opener = fn(&Bus, &'static str, FrameKeep) -> Result<Option<Box<dyn AnyTap>>>;

fn open<T: Shown>(bus: &Bus, topic: &'static str, _: FrameKeep) -> Result<Option<Box<dyn AnyTap>>> {
    Ok(bus
        .tap::<T>(topic)?
        .map(|tap| Box::new(Typed { topic, tap }) as Box<dyn AnyTap>))
}

fn open_frames(bus: &Bus, topic: &'static str, keep: FrameKeep) -> Result<Option<Box<dyn AnyTap>>> {
    Ok(bus.frame_tap(topic)?.map(|tap| {
        Box::new(Frames {
            topic,
            tap,
            keep,
            seen: 0,
        }) as Box<dyn AnyTap>
    }))
}

fn opener(sample: SampleType) -> Opener {
    match sample {
        SampleType::Truth => open::<Truth>,
        SampleType::Odometry => open::<Odometry>,
        SampleType::Frame => open_frames,
        SampleType::Features => open::<Features>,
        SampleType::Estimate => open::<EstimateMsg>,
        SampleType::Command => open::<CommandMsg>,
        SampleType::RobotTwist => open::<RobotTwist>,
        SampleType::EstimatorInput => open::<EstimatorInput>,
        SampleType::ClockOffset => open::<ClockOffset>,
    }
}

/// The topics asked for, checked against the pipeline's data topics.
fn wanted(topics: &[String]) -> Result<Vec<(&'static str, Opener)>, UsageError> {
    if topics.is_empty() {
        return Ok(topic::DATA
            .iter()
            .map(|&(t, sample)| (t, opener(sample)))
            .collect());
    }
    topics
        .iter()
        .map(|asked| {
            topic::DATA
                .iter()
                .find(|(t, _)| t == asked)
                .map(|&(t, sample)| (t, opener(sample)))
                .ok_or_else(|| {
                    UsageError(format!(
                        "--topics: {asked:?} is not a topic of the pipeline (allowed: {})",
                        topic::DATA
                            .iter()
                            .map(|(t, _)| *t)
                            .collect::<Vec<_>>()
                            .join(", ")
                    ))
                })
        })
        .collect()
}

/// How often the recorder drains its taps until it can listen to the commands.
pub const DRAIN: Duration = Duration::from_millis(2);

/// The longest the recorder waits for a command before it drains its taps anyway.
pub const IDLE: Duration = Duration::from_millis(10);

/// Records the pipeline under `args.prefix` into `args.out` until `args.duration` is over or
/// SIGINT/SIGTERM; returns what it recorded.
pub fn run(args: &RecordArgs) -> Result<RecordReport> {
    let mut pending = wanted(&args.topics)?;
    let scenario = args
        .config
        .as_ref()
        .map(|path| uvs_config::Scenario::load_with_text(path, &args.overrides))
        .transpose()
        .map_err(|e| UsageError(format!("--config: {e}")))?;
    let camera = scenario
        .as_ref()
        .map(|(s, _)| s.camera_model())
        .transpose()
        .map_err(|e| UsageError(format!("--config: {e}")))?;
    let bus = uvs_service::observer::attach(&args.prefix, "recorder", "--record")?;
    let options = WriteOptions {
        compression: args.compression,
        from_start: args.from_start,
        checksums: !args.no_crc,
        ..WriteOptions::default()
    };
    let mut out = RecordWriter::create(&args.out, &options)?;
    out.note("prefix", &args.prefix);
    out.note(
        "frames",
        &match args.frames {
            FrameKeep::Every => "every".to_owned(),
            FrameKeep::Nth(n) => n.to_string(),
            FrameKeep::None => "none".to_owned(),
        },
    );
    if let Some((_, text)) = &scenario {
        out.note(uvs_record::CONFIG_NOTE, text);
    }
    let mut view = View::new(
        ViewOptions {
            image: args.view_image,
            every: args.view_every,
        },
        camera,
    );
    let mut taps: Vec<Box<dyn AnyTap>> = Vec::new();
    let started = Instant::now();
    let mut last_attach = None::<Instant>;
    let mut announcer = uvs_service::observer::Announcer::new(StageId::Recorder);
    let end = args
        .duration
        .map(|s| started + Duration::from_secs_f64(s.max(0.0)));
    // How far it has every sample, for a supervisor that paces a lock-step run by it.
    let progress = bus
        .publisher::<uvs_msg::Recorded>(topic::RECORDER_PROGRESS, &uvs_service::progress_qos())
        .ok();
    // Lock-step, a tick's command is the tick's last sample. The commands are drained first in
    // a pass, so every other sample of the newest command's tick was published before the
    // pass drains its topic: the pass has the whole tick. Once the command topic is there, each
    // command wakes the recorder (a listener: one wake-up a tick instead of a pass every
    // DRAIN), with a pass at least every IDLE for a run whose commands stop.
    let (mut command, mut reported) = (None, None);
    let (mut wake, mut woken) = (None, None);
    loop {
        let inputs: Vec<_> = wake.iter().collect();
        let idle = if wake.is_some() { IDLE } else { DRAIN };
        let stopped = serve::<anyhow::Error>(&inputs, WaitMode::Block, idle, || {
            if last_attach.is_none_or(|t| t.elapsed() >= Duration::from_secs(1)) {
                let mut still = Vec::new();
                for (t, open) in pending.drain(..) {
                    match open(&bus, t, args.frames)? {
                        Some(tap) if t == topic::COMMAND => taps.insert(0, tap),
                        Some(tap) => taps.push(tap),
                        None => still.push((t, open)),
                    }
                }
                pending = still;
                if wake.is_none() && taps.iter().any(|t| t.topic() == topic::COMMAND) {
                    woken = bus.wake_on(topic::COMMAND)?;
                }
                announcer.pass(&bus);
                last_attach = Some(Instant::now());
            }
            let now = uvs_msg::monotonic_ns();
            let camera_tapped = taps.iter().any(|t| t.topic() == topic::FRAME);
            for t in &mut taps {
                let newest = t.drain(&mut out, &mut view, now, camera_tapped)?;
                if t.topic() == topic::COMMAND && newest.is_some() {
                    command = newest;
                }
            }
            view.settle(&mut out, now)?;
            if let (Some(p), Some((run, tick))) = (&progress, command)
                && command != reported
            {
                let _ = p.send(uvs_msg::Recorded {
                    run,
                    upto: tick,
                    window: 0,
                });
                reported = command;
            }
            Ok(match end {
                Some(e) if Instant::now() >= e => Flow::Stop,
                // Back with the commands' listener.
                _ if woken.is_some() => Flow::Stop,
                _ if wake.is_some() => Flow::Continue,
                _ => Flow::WakeIn(DRAIN),
            })
        })?;
        if stopped == Stopped::Signal || woken.is_none() {
            break;
        }
        wake = woken.take();
    }
    // What was queued when the signal came.
    let now = uvs_msg::monotonic_ns();
    let camera_tapped = taps.iter().any(|t| t.topic() == topic::FRAME);
    for t in &mut taps {
        t.drain(&mut out, &mut view, now, camera_tapped)?;
    }
    view.settle(&mut out, now)?;
    view.finish(&mut out, now)?;
    out.note(
        "attached_s",
        &format!("{:.3}", started.elapsed().as_secs_f64()),
    );
    let summary = out.finish()?;
    let bytes = std::fs::metadata(&args.out)
        .with_context(|| format!("cannot stat {}", args.out.display()))?
        .len();
    Ok(RecordReport {
        out: args.out.clone(),
        bytes,
        attached_s: started.elapsed().as_secs_f64(),
        summary,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_are_kept_every_nth_or_none() {
        let keep = |s: &str| s.parse::<FrameKeep>();
        assert_eq!(keep("every"), Ok(FrameKeep::Every));
        assert_eq!(keep("1"), Ok(FrameKeep::Every));
        assert_eq!(keep("none"), Ok(FrameKeep::None));
        let third = keep("3").unwrap();
        assert_eq!(
            (0..7).map(|i| third.keeps(i)).collect::<Vec<_>>(),
            [true, false, false, true, false, false, true]
        );
        assert!(keep("0").is_err());
        assert!(keep("-2").unwrap_err().contains("every, none"));
        assert!(!FrameKeep::None.keeps(0));
    }

    #[test]
    fn unknown_topics_are_refused_naming_the_allowed_ones() {
        assert_eq!(wanted(&[]).unwrap().len(), topic::DATA.len());
        let two = wanted(&["uvs/odometry".into(), "uvs/frame".into()]).unwrap();
        assert_eq!(
            two.iter().map(|(t, _)| *t).collect::<Vec<_>>(),
            ["uvs/odometry", "uvs/frame"]
        );
        let e = wanted(&["uvs/odometer".into()]).unwrap_err().0;
        assert!(
            e.contains("\"uvs/odometer\"") && e.contains("uvs/features"),
            "{e}"
        );
    }
}

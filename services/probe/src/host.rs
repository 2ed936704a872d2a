//! `uvs probe`: attaches to a running pipeline under its prefix, taps every data topic and shows
//! a table refreshed every second (per topic: samples, rate, gaps; per stage: compute; per hop:
//! transport; end to end: capture → command), and on exit writes the same as JSON.
//!
//! It cannot hold the pipeline back: every data topic drops its oldest sample when a queue is
//! full, and its taps have no listeners, so publishers send it no wake-ups; it drains them on
//! its own 2 ms clock. It can detach (Ctrl-C, `--duration`, SIGKILL) and re-attach at will: at
//! start it removes what a killed earlier probe left, and it taps topics that appear later.

use crate::{ProbeStats, Quantiles, TopicRole};
use anyhow::{Context, Result};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};
use uvs_bus::{Bus, Flow, FrameTap, Tap, WaitMode, serve};
use uvs_msg::{
    CommandMsg, EstimateMsg, Features, Odometry, RobotTwist, SampleType, StageId, Stamped, Truth,
    topic,
};

/// The probe's command line.
#[derive(Debug, Clone, clap::Args)]
pub struct ProbeArgs {
    /// The run prefix of the pipeline to attach to (`uvs run` prints it, or give it --prefix).
    #[arg(long)]
    pub prefix: String,
    /// Detach after this many seconds (default: run until Ctrl-C).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Write the figures as JSON here on exit.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Do not print the live table.
    #[arg(long)]
    pub quiet: bool,
}

/// One topic's row.
#[derive(Debug, Clone, Serialize)]
pub struct TopicRow {
    /// The topic.
    pub topic: String,
    /// Samples seen.
    pub samples: u64,
    /// Samples per second.
    pub rate_hz: f64,
    /// Samples lost (publisher numbers skipped).
    pub gaps: u64,
    /// Times the topic's publisher started numbering afresh (a restarted service).
    pub restarts: u64,
}

/// A latency row.
#[derive(Debug, Clone, Serialize)]
pub struct LatencyRow {
    /// `compute`, `transport` or `end_to_end`.
    pub kind: &'static str,
    /// The stage, or `from → to`.
    pub what: String,
    /// The figures.
    #[serde(flatten)]
    pub quantiles: Quantiles,
}

/// What the probe measured.
#[derive(Debug, Clone, Serialize)]
pub struct ProbeReport {
    /// The prefix.
    pub prefix: String,
    /// How long it was attached, s.
    pub attached_s: f64,
    /// Per topic.
    pub topics: Vec<TopicRow>,
    /// Per stage compute, per hop transport, end to end.
    pub latencies: Vec<LatencyRow>,
    /// Across hosts: each other host's clock as this host's bridge measures it (the stamps
    /// from it are read on this host's clock).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub clocks: Vec<ClockRow>,
}

/// Another host's clock relative to this one's.
#[derive(Debug, Clone, Serialize)]
pub struct ClockRow {
    /// The other host.
    pub host: String,
    /// Its clock minus this host's, ms.
    pub offset_ms: f64,
    /// The true offset is within `offset_ms ± bound_ms`, ms.
    pub bound_ms: f64,
}

fn stage_name(code: u32) -> String {
    StageId::from_code(code).map_or_else(|| format!("stage{code}"), |s| s.name().to_owned())
}

impl ProbeReport {
    /// The report of `stats`.
    pub fn new(prefix: &str, attached: Duration, stats: &ProbeStats) -> Self {
        let topics = stats
            .topics
            .iter()
            .map(|(t, s)| TopicRow {
                topic: t.clone(),
                samples: s.count(),
                rate_hz: s.rate_hz(),
                gaps: s.gaps(),
                restarts: s.restarts(),
            })
            .collect();
        let mut latencies: Vec<LatencyRow> = stats
            .compute
            .iter()
            .map(|(stage, l)| LatencyRow {
                kind: "compute",
                what: stage_name(*stage),
                quantiles: l.quantiles(),
            })
            .collect();
        latencies.extend(stats.transport.iter().map(|((from, to), l)| LatencyRow {
            kind: "transport",
            what: format!("{} → {}", stage_name(*from), stage_name(*to)),
            quantiles: l.quantiles(),
        }));
        if stats.end_to_end.count() > 0 {
            latencies.push(LatencyRow {
                kind: "end_to_end",
                what: "capture → command".to_owned(),
                quantiles: stats.end_to_end.quantiles(),
            });
        }
        Self {
            prefix: prefix.to_owned(),
            attached_s: attached.as_secs_f64(),
            topics,
            latencies,
            clocks: Vec::new(),
        }
    }

    /// The report as a table.
    pub fn table(&self) -> String {
        let mut s = format!(
            "probe on {} for {:.1} s\n{:<26} {:>9} {:>9} {:>6}\n",
            self.prefix, self.attached_s, "topic", "samples", "Hz", "gaps"
        );
        for t in &self.topics {
            s += &format!(
                "{:<26} {:>9} {:>9.1} {:>6}\n",
                t.topic, t.samples, t.rate_hz, t.gaps
            );
        }
        s += &format!(
            "{:<10} {:<24} {:>8} {:>9} {:>9} {:>9} {:>9} {:>9}   (µs)\n",
            "", "", "count", "p50", "p90", "p99", "p99.9", "max"
        );
        for l in &self.latencies {
            let q = &l.quantiles;
            s += &format!(
                "{:<10} {:<24} {:>8} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9.1}\n",
                l.kind, l.what, q.count, q.p50_us, q.p90_us, q.p99_us, q.p999_us, q.max_us
            );
        }
        for c in &self.clocks {
            s += &format!(
                "clock of host {}: {:+.3} ms ± {:.3} ms (its stamps read on this host's clock)\n",
                c.host, c.offset_ms, c.bound_ms
            );
        }
        s
    }

    /// The report with the newest clock offsets of the other hosts.
    pub fn with_clocks(mut self, clocks: &BTreeMap<String, uvs_msg::ClockOffset>) -> Self {
        self.clocks = clocks
            .values()
            .map(|c| ClockRow {
                host: c.host(),
                offset_ms: c.offset_ns as f64 / 1e6,
                bound_ms: c.bound_ns as f64 / 1e6,
            })
            .collect();
        self
    }
}

/// One tapped topic of any sample type.
trait AnyTap {
    fn drain(&self, stats: &mut ProbeStats, now_ns: u64) -> Result<()>;
}

struct Typed<T: Stamped + std::fmt::Debug + Copy + uvs_msg::ZeroCopySend + 'static> {
    tap: Tap<T>,
    role: TopicRole,
}

impl<T: Stamped + std::fmt::Debug + Copy + uvs_msg::ZeroCopySend + 'static> AnyTap for Typed<T> {
    fn drain(&self, stats: &mut ProbeStats, now_ns: u64) -> Result<()> {
        while let Some(x) = self.tap.receive()? {
            stats.observe(self.tap.topic(), self.role, x.header(), now_ns);
        }
        Ok(())
    }
}

impl AnyTap for FrameTap {
    fn drain(&self, stats: &mut ProbeStats, now_ns: u64) -> Result<()> {
        while let Some(f) = self.receive()? {
            stats.observe(self.topic(), TopicRole::Hops, &f.header, now_ns);
        }
        Ok(())
    }
}

fn open_frames(bus: &Bus, topic: &'static str, _: TopicRole) -> Result<Option<Box<dyn AnyTap>>> {
    Ok(bus
        .frame_tap(topic)?
        .map(|tap| Box::new(tap) as Box<dyn AnyTap>))
}

/// Taps a topic of one sample type.
type Opener = fn(&Bus, &'static str, TopicRole) -> Result<Option<Box<dyn AnyTap>>>;

/// A topic the probe looks for, and how to tap it.
struct Wanted {
    topic: &'static str,
    role: TopicRole,
    open: Opener,
}

fn open<T: Stamped + std::fmt::Debug + Copy + uvs_msg::ZeroCopySend + 'static>(
    bus: &Bus,
    topic: &'static str,
    role: TopicRole,
) -> Result<Option<Box<dyn AnyTap>>> {
    Ok(bus
        .tap::<T>(topic)?
        .map(|tap| Box::new(Typed { tap, role }) as Box<dyn AnyTap>))
}

fn wanted() -> Vec<Wanted> {
    use TopicRole::{CountOnly, EndToEnd, Hops};
    topic::DATA
        .into_iter()
        .filter_map(|(topic, sample)| {
            let role = match topic {
                topic::TRUTH => CountOnly,
                topic::COMMAND => EndToEnd,
                _ => Hops,
            };
            let open: Opener = match sample {
                SampleType::Truth => open::<Truth>,
                SampleType::Odometry => open::<Odometry>,
                SampleType::Frame => open_frames,
                SampleType::Features => open::<Features>,
                SampleType::Estimate => open::<EstimateMsg>,
                SampleType::Command => open::<CommandMsg>,
                SampleType::RobotTwist => open::<RobotTwist>,
                // The estimator's journal is no hop of the pipeline; the clock offsets are
                // read on their own (see `run`).
                SampleType::EstimatorInput | SampleType::ClockOffset => return None,
            };
            Some(Wanted { topic, role, open })
        })
        .collect()
}

/// The exit status for a failed probe: 2 for bad input (a bad prefix, a probe already attached
/// to it), 1 otherwise (no live run to probe among them).
pub fn exit_status(e: &anyhow::Error) -> u8 {
    uvs_service::observer::exit_status(e)
}

/// How often the probe drains its taps.
pub const DRAIN: Duration = Duration::from_millis(2);

/// Attaches to the pipeline under `args.prefix` until `args.duration` is over or SIGINT/SIGTERM,
/// printing the table every second (unless quiet); returns the report (and writes the JSON).
pub fn run(args: &ProbeArgs) -> Result<ProbeReport> {
    // A probe measures a live run.
    let bus = uvs_service::observer::attach(&args.prefix, "probe", "--probe")?;
    let mut pending = wanted();
    let mut taps: Vec<Box<dyn AnyTap>> = Vec::new();
    let mut stats = ProbeStats::default();
    let started = Instant::now();
    let mut last_attach = None::<Instant>;
    let mut last_print = Instant::now();
    let mut announcer = uvs_service::observer::Announcer::new(StageId::Probe);
    // Across hosts, the bridge's clock offsets (a topic only a bridge publishes).
    let mut clock_tap = None::<Tap<uvs_msg::ClockOffset>>;
    let mut clocks = BTreeMap::new();
    let end = args
        .duration
        .map(|s| started + Duration::from_secs_f64(s.max(0.0)));
    serve::<anyhow::Error>(&[], WaitMode::Block, DRAIN, || {
        if last_attach.is_none_or(|t| t.elapsed() >= Duration::from_secs(1)) {
            let mut still = Vec::new();
            for w in pending.drain(..) {
                match (w.open)(&bus, w.topic, w.role)? {
                    Some(tap) => taps.push(tap),
                    None => still.push(w),
                }
            }
            pending = still;
            if clock_tap.is_none() {
                clock_tap = bus.tap(topic::CLOCK_OFFSET)?;
            }
            announcer.pass(&bus);
            last_attach = Some(Instant::now());
        }
        let now = uvs_msg::monotonic_ns();
        for t in &taps {
            t.drain(&mut stats, now)?;
        }
        if let Some(tap) = &clock_tap {
            while let Some(c) = tap.receive()? {
                clocks.insert(c.host(), c);
            }
        }
        if !args.quiet && last_print.elapsed() >= Duration::from_secs(1) {
            last_print = Instant::now();
            print!(
                "{}",
                ProbeReport::new(&args.prefix, started.elapsed(), &stats)
                    .with_clocks(&clocks)
                    .table()
            );
        }
        Ok(match end {
            Some(e) if Instant::now() >= e => Flow::Stop,
            _ => Flow::WakeIn(DRAIN),
        })
    })?;
    let report = ProbeReport::new(&args.prefix, started.elapsed(), &stats).with_clocks(&clocks);
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_string_pretty(&report)? + "\n")
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(report)
}

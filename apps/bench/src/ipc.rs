//! `uvs bench ipc`: one-way latency of one payload from a sender to a receiver, for uvs-bus, a
//! minimal raw iceoryx2 publisher/subscriber, a Unix domain socket that copies the payload, and
//! a crossbeam channel between two threads; each with the receiver blocking on a wake-up and
//! spinning. Sender and receiver are separate processes (`uvs bench ipc-peer`), but for the
//! channel. The sender writes the whole payload, stamps CLOCK_MONOTONIC into its first 8 bytes
//! and sends; the receiver takes the time on receipt, then touches every byte. Samples are
//! paced so that no queue fills; the first ones are discarded as warm-up. A control payload,
//! 64 B sent right after the sender has written a frame's worth of memory elsewhere, tells
//! what a large payload costs through the sender's caches apart from what it costs to move.

use anyhow::{Context, Result, bail};
use serde::Serialize;
use std::io::{BufRead, BufReader, Read, Write};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;
use uvs_msg::monotonic_ns;

/// The transports compared.
pub const TRANSPORTS: [&str; 4] = ["uvs-bus", "iceoryx2", "unix-socket", "crossbeam"];
/// The bytes of the largest payload, a 1920×1080×3 u8 frame.
pub const FRAME_BYTES: usize = 1920 * 1080 * 3;

/// The bytes of a 640×480 u8 frame.
pub const VGA_BYTES: usize = 640 * 480;

/// One payload the bench sends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Payload {
    /// Bytes of the sample.
    pub bytes: usize,
    /// Bytes of the sender's own memory (not the sample) it writes just before it writes the
    /// sample: a small sample sent from caches full of a frame, the control for a frame.
    pub written_elsewhere: usize,
}

impl Payload {
    /// A sample of `bytes`, sent from the sender's ordinary state.
    pub const fn plain(bytes: usize) -> Self {
        Self {
            bytes,
            written_elsewhere: 0,
        }
    }

    /// The column heading.
    pub fn label(&self) -> String {
        let size = |b: usize| match b {
            FRAME_BYTES => "1920x1080x3".to_owned(),
            VGA_BYTES => "640x480".to_owned(),
            b => format!("{b} B"),
        };
        match self.written_elsewhere {
            0 => size(self.bytes),
            w => format!("{} after {}", size(self.bytes), size(w)),
        }
    }
}

/// The payloads: 64 B, 640×480 u8, 1920×1080×3 u8, and the control: 64 B after the sender has
/// written 1920×1080×3 bytes elsewhere.
pub const PAYLOADS: [Payload; 4] = [
    Payload::plain(64),
    Payload::plain(VGA_BYTES),
    Payload::plain(FRAME_BYTES),
    Payload {
        bytes: 64,
        written_elsewhere: FRAME_BYTES,
    },
];
/// Samples discarded at the start.
pub const WARMUP: usize = 50;

/// One measured combination.
#[derive(Debug, Clone, Serialize)]
pub struct IpcRow {
    /// The transport.
    pub transport: String,
    /// `block` or `spin`.
    pub wait: String,
    /// Payload bytes.
    pub bytes: usize,
    /// Bytes the sender wrote elsewhere before each sample (0 but for the control).
    pub written_elsewhere: usize,
    /// Samples measured (after warm-up).
    pub samples: usize,
    /// One-way latency, µs.
    pub p50_us: f64,
    /// 99th percentile, µs.
    pub p99_us: f64,
}

/// The receiver stops after this long without a sample (iceoryx2 may drop the very first
/// samples, sent while the connection is being set up).
const IDLE_END: Duration = Duration::from_millis(500);

struct Idle(std::time::Instant);

impl Idle {
    fn new() -> Self {
        Self(std::time::Instant::now() + Duration::from_secs(5))
    }
    fn reset(&mut self) {
        self.0 = std::time::Instant::now() + IDLE_END;
    }
    fn over(&self) -> bool {
        std::time::Instant::now() > self.0
    }
}

/// An iceoryx2 error as an anyhow error, naming what failed.
fn err<E: std::fmt::Debug>(what: &'static str) -> impl Fn(E) -> anyhow::Error {
    move |e| anyhow::anyhow!("{what}: {e:?}")
}

/// The raw iceoryx2 side of the benchmark: a node under the run's prefix, the `[u8]` service
/// and its event service, as minimal as iceoryx2 allows (no uvs-bus).
struct RawPorts {
    service: iceoryx2::service::port_factory::publish_subscribe::PortFactory<
        iceoryx2::prelude::ipc::Service,
        [u8],
        (),
    >,
    event: iceoryx2::service::port_factory::event::PortFactory<iceoryx2::prelude::ipc::Service>,
    _node: iceoryx2::node::Node<iceoryx2::prelude::ipc::Service>,
}

impl RawPorts {
    fn open(name: &str) -> Result<Self> {
        use iceoryx2::prelude::*;
        let mut config = iceoryx2::config::Config::default();
        config.global.prefix =
            FileName::new(uvs_bus::run_file_prefix(name).as_bytes()).map_err(err("prefix"))?;
        let node = NodeBuilder::new()
            .config(&config)
            .create::<ipc::Service>()
            .map_err(err("node"))?;
        let service_name = |n: &str| ServiceName::new(n).map_err(err("service name"));
        let service = node
            .service_builder(&service_name("bench/raw")?)
            .publish_subscribe::<[u8]>()
            .open_or_create()
            .map_err(err("service"))?;
        let event = node
            .service_builder(&service_name("bench/raw/event")?)
            .event()
            .open_or_create()
            .map_err(err("event"))?;
        Ok(Self {
            service,
            event,
            _node: node,
        })
    }
}

/// Samples per combination by default, warm-up included.
pub const SAMPLES: usize = 250;

/// The pace between samples: the same for every payload, since a blocked receiver's wake-up
/// latency grows with how long it slept (the core's idle depth): paced at 1 ms, 64 B woke in
/// ~15 µs; at 10 ms, ~30 µs, as long as 6 MB did. 10 ms leaves room for the sender to write and
/// the receiver to touch 6 MB on two cores.
const PACE: Duration = Duration::from_millis(10);

/// The sender's core and the receiver's: each end pinned to its own, so that where the
/// scheduler happens to put them (both on one core, or migrating) does not vary the figures
/// from one measurement to the next.
const SENDER_CPU: usize = 0;
const RECEIVER_CPU: usize = 1;

/// Pins the calling thread to `cpu` (if `on` and the machine has it); returns the set to
/// restore.
fn pin(on: bool, cpu: usize) -> Option<nix::sched::CpuSet> {
    use nix::sched::{CpuSet, sched_getaffinity, sched_setaffinity};
    if !on {
        return None;
    }
    let me = nix::unistd::Pid::from_raw(0);
    let before = sched_getaffinity(me).ok()?;
    if !before.is_set(cpu).unwrap_or(false) {
        return None;
    }
    let mut set = CpuSet::new();
    set.set(cpu).ok()?;
    sched_setaffinity(me, &set).ok()?;
    Some(before)
}

/// Restores what [`pin`] returned.
fn unpin(before: Option<nix::sched::CpuSet>) {
    if let Some(b) = before {
        let _ = nix::sched::sched_setaffinity(nix::unistd::Pid::from_raw(0), &b);
    }
}

fn quantiles(mut v: Vec<u64>) -> (f64, f64) {
    v.sort_unstable();
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let q = |p: f64| v[((p * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1] as f64 / 1e3;
    (q(0.5), q(0.99))
}

fn fill(buf: &mut [u8], k: u64) {
    for (i, b) in buf.iter_mut().enumerate() {
        *b = (i as u64).wrapping_add(k) as u8;
    }
}

fn stamp(buf: &mut [u8]) {
    let n = 8.min(buf.len());
    buf[..n].copy_from_slice(&monotonic_ns().to_le_bytes()[..n]);
}

fn stamp_of(buf: &[u8]) -> u64 {
    let mut b = [0u8; 8];
    b.copy_from_slice(&buf[..8]);
    u64::from_le_bytes(b)
}

/// Reads every byte (what a real consumer would do with the payload).
fn touch(buf: &[u8]) -> u64 {
    buf.iter().map(|&b| u64::from(b)).sum()
}

/// The receiver's side, run in the child process: prints `ready`, receives `count` samples and
/// prints the latencies' p50 and p99 (after warm-up) as JSON.
pub fn peer(
    transport: &str,
    wait: &str,
    bytes: usize,
    count: usize,
    name: &str,
    pinned: bool,
) -> Result<()> {
    let _ = pin(pinned, RECEIVER_CPU);
    let spin = wait == "spin";
    let mut lat = Vec::with_capacity(count);
    let mut checksum = 0u64;
    let mut out = std::io::stdout();
    match transport {
        "uvs-bus" => {
            let bus = uvs_bus::Bus::open(name, "receiver")?;
            let qos = uvs_bus::Qos::default();
            let sub = bus.frame_subscriber("bench/ipc", &qos)?;
            writeln!(out, "ready")?;
            out.flush()?;
            let mut idle = Idle::new();
            let mode = if spin {
                uvs_bus::WaitMode::Spin
            } else {
                uvs_bus::WaitMode::Block
            };
            uvs_bus::serve::<anyhow::Error>(&[sub.listener()], mode, IDLE_END, || {
                while let Some(s) = sub.receive()? {
                    let t = monotonic_ns();
                    lat.push(t.saturating_sub(stamp_of(s.payload())));
                    checksum = checksum.wrapping_add(touch(s.payload()));
                    idle.reset();
                }
                Ok(if lat.len() >= count || idle.over() {
                    uvs_bus::Flow::Stop
                } else {
                    uvs_bus::Flow::Continue
                })
            })?;
        }
        "iceoryx2" => {
            let raw = RawPorts::open(name)?;
            let sub = raw
                .service
                .subscriber_builder()
                .create()
                .map_err(err("subscriber"))?;
            let listener = raw
                .event
                .listener_builder()
                .create()
                .map_err(err("listener"))?;
            writeln!(out, "ready")?;
            out.flush()?;
            let mut idle = Idle::new();
            while lat.len() < count && !idle.over() {
                if !spin {
                    listener.timed_wait(|_| {}, IDLE_END).map_err(err("wait"))?;
                }
                while let Some(s) = sub.receive().map_err(err("receive"))? {
                    let t = monotonic_ns();
                    lat.push(t.saturating_sub(stamp_of(s.payload())));
                    checksum = checksum.wrapping_add(touch(s.payload()));
                    idle.reset();
                }
            }
        }
        "unix-socket" => {
            let listener = std::os::unix::net::UnixListener::bind(name)
                .with_context(|| format!("bind {name}"))?;
            writeln!(out, "ready")?;
            out.flush()?;
            let (mut stream, _) = listener.accept()?;
            stream.set_nonblocking(spin)?;
            let mut buf = vec![0u8; bytes];
            while lat.len() < count {
                let mut filled = 0;
                while filled < bytes {
                    match stream.read(&mut buf[filled..]) {
                        Ok(0) => bail!("sender closed"),
                        Ok(n) => filled += n,
                        Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                            std::hint::spin_loop()
                        }
                        Err(e) => return Err(e.into()),
                    }
                }
                let t = monotonic_ns();
                lat.push(t.saturating_sub(stamp_of(&buf)));
                checksum = checksum.wrapping_add(touch(&buf));
            }
            let _ = std::fs::remove_file(name);
        }
        other => bail!("unknown transport {other}"),
    }
    let kept = lat.split_off(WARMUP.min(lat.len()));
    let n = kept.len();
    let (p50, p99) = quantiles(kept);
    // JSON has no NaN: no sample kept after warm-up is null.
    let result =
        serde_json::json!({"p50_us": p50, "p99_us": p99, "samples": n, "checksum": checksum});
    writeln!(out, "{result}")?;
    Ok(())
}

fn sender(transport: &str, payload: Payload, count: usize, name: &str, pinned: bool) -> Result<()> {
    let before = pin(pinned, SENDER_CPU);
    let result = send_paced(transport, payload, count, name);
    unpin(before);
    result
}

/// The sender's own memory it writes before each sample, for [`Payload::written_elsewhere`].
struct Elsewhere(Vec<u8>);

impl Elsewhere {
    fn new(payload: Payload) -> Self {
        Self(vec![0u8; payload.written_elsewhere])
    }
    fn write(&mut self, k: u64) {
        fill(&mut self.0, k);
        std::hint::black_box(&mut self.0);
    }
}

fn send_paced(transport: &str, payload: Payload, count: usize, name: &str) -> Result<()> {
    let bytes = payload.bytes;
    let mut elsewhere = Elsewhere::new(payload);
    let mut k = 0u64;
    let mut next = std::time::Instant::now();
    let mut pace_wait = || {
        next += PACE;
        let now = std::time::Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        }
    };
    match transport {
        "uvs-bus" => {
            let bus = uvs_bus::Bus::open(name, "sender")?;
            let qos = uvs_bus::Qos::default();
            let publ = bus.frame_publisher("bench/ipc", bytes, &qos)?;
            for _ in 0..count {
                let mut loan = publ.loan(bytes)?;
                elsewhere.write(k);
                fill(loan.payload_mut(), k);
                stamp(loan.payload_mut());
                publ.send(loan)?;
                k += 1;
                pace_wait();
            }
        }
        "iceoryx2" => {
            let raw = RawPorts::open(name)?;
            let publ = raw
                .service
                .publisher_builder()
                .initial_max_slice_len(bytes)
                .create()
                .map_err(err("publisher"))?;
            let notifier = raw
                .event
                .notifier_builder()
                .create()
                .map_err(err("notifier"))?;
            for _ in 0..count {
                let mut loan = publ.loan_slice(bytes).map_err(err("loan"))?;
                elsewhere.write(k);
                fill(loan.payload_mut(), k);
                stamp(loan.payload_mut());
                loan.send().map_err(err("send"))?;
                notifier.notify().map_err(err("notify"))?;
                k += 1;
                pace_wait();
            }
        }
        "unix-socket" => {
            let mut stream = std::os::unix::net::UnixStream::connect(name)
                .with_context(|| format!("connect {name}"))?;
            let mut buf = vec![0u8; bytes];
            for _ in 0..count {
                elsewhere.write(k);
                fill(&mut buf, k);
                stamp(&mut buf);
                stream.write_all(&buf)?;
                k += 1;
                pace_wait();
            }
        }
        other => bail!("unknown transport {other}"),
    }
    Ok(())
}

fn crossbeam(spin: bool, payload: Payload, count: usize, pinned: bool) -> Result<(f64, f64)> {
    let bytes = payload.bytes;
    let mut elsewhere = Elsewhere::new(payload);
    let (tx, rx) = crossbeam_channel::bounded::<Vec<u8>>(4);
    let (back_tx, back_rx) = crossbeam_channel::bounded::<Vec<u8>>(4);
    for _ in 0..4 {
        back_tx.send(vec![0u8; bytes])?;
    }
    let receiver = std::thread::spawn(move || -> (Vec<u64>, u64) {
        let _ = pin(pinned, RECEIVER_CPU);
        let mut lat = Vec::with_capacity(count);
        let mut checksum = 0u64;
        while lat.len() < count {
            let got = if spin {
                match rx.try_recv() {
                    Ok(b) => Some(b),
                    Err(_) => {
                        std::hint::spin_loop();
                        None
                    }
                }
            } else {
                rx.recv().ok()
            };
            if let Some(buf) = got {
                let t = monotonic_ns();
                lat.push(t.saturating_sub(stamp_of(&buf)));
                checksum = checksum.wrapping_add(touch(&buf));
                let _ = back_tx.send(buf);
            }
        }
        (lat, checksum)
    });
    let before = pin(pinned, SENDER_CPU);
    let mut next = std::time::Instant::now();
    for k in 0..count as u64 {
        let mut buf = back_rx.recv()?;
        elsewhere.write(k);
        fill(&mut buf, k);
        stamp(&mut buf);
        tx.send(buf)?;
        next += PACE;
        let now = std::time::Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        }
    }
    unpin(before);
    let (mut lat, _) = receiver
        .join()
        .map_err(|_| anyhow::anyhow!("receiver thread panicked"))?;
    Ok(quantiles(lat.split_off(WARMUP.min(lat.len()))))
}

/// One transport, wait and payload, measured once: `count` samples (the first [`WARMUP`]
/// dropped), paced. With `pinned`, the sender runs on core 0 and the receiver on core 1.
pub fn measure(
    uvs: &Path,
    transport: &str,
    wait: &str,
    payload: Payload,
    count: usize,
    pinned: bool,
) -> Result<IpcRow> {
    let bytes = payload.bytes;
    let mut received = count.saturating_sub(WARMUP);
    let (p50, p99) = if transport == "crossbeam" {
        crossbeam(wait == "spin", payload, count, pinned)?
    } else {
        let name = match transport {
            "unix-socket" => std::env::temp_dir()
                .join(format!("uvs-ipc-{}.sock", std::process::id()))
                .display()
                .to_string(),
            _ => format!("ipc{}", std::process::id()),
        };
        let mut child = Command::new(uvs)
            .args(["bench", "ipc-peer", transport, wait])
            .arg(bytes.to_string())
            .arg(count.to_string())
            .arg(&name)
            .arg(if pinned { "pinned" } else { "free" })
            .stdout(Stdio::piped())
            .stdin(Stdio::null())
            .spawn()
            .context("cannot start the peer")?;
        let stdout = child.stdout.take().context("no stdout")?;
        let mut lines = BufReader::new(stdout).lines();
        match lines.next() {
            Some(Ok(l)) if l == "ready" => {}
            other => bail!("{transport}: peer not ready: {other:?}"),
        }
        sender(transport, payload, count, &name, pinned)?;
        let result = lines.next().context("no result")??;
        let _ = child.wait();
        let _ = uvs_bus::remove_run_files(&name);
        let v: serde_json::Value = serde_json::from_str(&result)?;
        received = v["samples"].as_u64().unwrap_or(0) as usize;
        (
            v["p50_us"].as_f64().unwrap_or(f64::NAN),
            v["p99_us"].as_f64().unwrap_or(f64::NAN),
        )
    };
    Ok(IpcRow {
        transport: transport.to_owned(),
        wait: wait.to_owned(),
        bytes,
        written_elsewhere: payload.written_elsewhere,
        samples: received,
        p50_us: p50,
        p99_us: p99,
    })
}

/// The median of `v` (NaN if empty).
fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => v[n / 2],
        n => 0.5 * (v[n / 2 - 1] + v[n / 2]),
    }
}

/// What `uvs bench ipc` found: per combination the median over the rounds, and the ratios the
/// issue asks about, each taken within a round and then the median over the rounds.
#[derive(Debug, Clone, Serialize)]
pub struct IpcReport {
    /// Sender on core 0 and receiver on core 1 (else where the scheduler puts them).
    pub pinned: bool,
    /// Rounds: every combination was measured once per round, interleaved.
    pub rounds: usize,
    /// Per (transport, wait, payload): median p50 and p99 over the rounds.
    pub rows: Vec<IpcRow>,
    /// Every round's rows.
    pub per_round: Vec<Vec<IpcRow>>,
    /// Ratios (median over the rounds of each round's ratio).
    pub ratios: Vec<IpcRatio>,
}

/// One ratio of two p50s.
#[derive(Debug, Clone, Serialize)]
pub struct IpcRatio {
    /// What is divided by what.
    pub what: String,
    /// Median over the rounds.
    pub median: f64,
    /// Smallest round.
    pub min: f64,
    /// Largest round.
    pub max: f64,
}

/// Measures every transport × wait × payload (or only `only`), `rounds` times, interleaved:
/// round after round, each combination once, so that a slow spell of the machine spreads over
/// all of them instead of biasing one.
pub fn run(
    uvs: &Path,
    only: Option<&str>,
    rounds: usize,
    samples: usize,
    pinned: bool,
) -> Result<IpcReport> {
    if let Some(o) = only
        && !TRANSPORTS.contains(&o)
    {
        bail!("--only {o}: allowed {}", TRANSPORTS.join(", "));
    }
    let mut per_round = Vec::new();
    for _ in 0..rounds.max(1) {
        let mut rows = Vec::new();
        for transport in TRANSPORTS {
            if only.is_some_and(|o| o != transport) {
                continue;
            }
            for wait in ["block", "spin"] {
                for payload in PAYLOADS {
                    rows.push(measure(uvs, transport, wait, payload, samples, pinned)?);
                }
            }
        }
        per_round.push(rows);
    }
    let rows: Vec<IpcRow> = per_round[0]
        .iter()
        .enumerate()
        .map(|(i, first)| IpcRow {
            p50_us: median(per_round.iter().map(|r| r[i].p50_us).collect()),
            p99_us: median(per_round.iter().map(|r| r[i].p99_us).collect()),
            samples: per_round.iter().map(|r| r[i].samples).sum(),
            ..first.clone()
        })
        .collect();
    let p50 = |round: &[IpcRow], t: &str, w: &str, p: Payload| {
        round
            .iter()
            .find(|r| {
                r.transport == t
                    && r.wait == w
                    && r.bytes == p.bytes
                    && r.written_elsewhere == p.written_elsewhere
            })
            .map(|r| r.p50_us)
    };
    let mut ratios = Vec::new();
    let mut ratio = |what: String, f: &dyn Fn(&[IpcRow]) -> Option<f64>| {
        let v: Vec<f64> = per_round.iter().filter_map(|r| f(r)).collect();
        if !v.is_empty() {
            ratios.push(IpcRatio {
                what,
                min: v.iter().copied().fold(f64::INFINITY, f64::min),
                max: v.iter().copied().fold(f64::NEG_INFINITY, f64::max),
                median: median(v),
            });
        }
    };
    let [small, _, big, control] = PAYLOADS;
    for wait in ["block", "spin"] {
        for payload in PAYLOADS {
            ratio(
                format!("uvs-bus / iceoryx2, {wait}, {}", payload.label()),
                &|r| Some(p50(r, "uvs-bus", wait, payload)? / p50(r, "iceoryx2", wait, payload)?),
            );
        }
        ratio(
            format!("unix-socket / uvs-bus, {wait}, {}", big.label()),
            &|r| Some(p50(r, "unix-socket", wait, big)? / p50(r, "uvs-bus", wait, big)?),
        );
        for t in ["uvs-bus", "iceoryx2"] {
            ratio(
                format!("{t} {} / {}, {wait}", big.label(), small.label()),
                &|r| Some(p50(r, t, wait, big)? / p50(r, t, wait, small)?),
            );
            ratio(
                format!("{t} {} / {}, {wait}", big.label(), control.label()),
                &|r| Some(p50(r, t, wait, big)? / p50(r, t, wait, control)?),
            );
        }
    }
    Ok(IpcReport {
        pinned,
        rounds: per_round.len(),
        rows,
        per_round,
        ratios,
    })
}

/// The report as tables: the medians, then the ratios.
pub fn table(report: &IpcReport) -> String {
    let rows = &report.rows;
    let mut s = format!(
        "one-way latency, µs (p50 / p99, median of {} rounds, {})\n{:<12} {:<6}",
        report.rounds,
        if report.pinned {
            "ends pinned to cores 0 and 1"
        } else {
            "ends not pinned"
        },
        "transport",
        "wait",
    );
    for p in PAYLOADS {
        s += &format!(" {:>22}", p.label());
    }
    s += "\n";
    for chunk in rows.chunks(PAYLOADS.len()) {
        let Some(first) = chunk.first() else { continue };
        s += &format!("{:<12} {:<6}", first.transport, first.wait);
        for r in chunk {
            s += &format!("     {:>8.1} / {:>7.1}", r.p50_us, r.p99_us);
        }
        s += "\n";
    }
    s += &format!(
        "{:<56} {:>8} {:>8} {:>8}\n",
        "ratio of p50s (within a round)", "median", "min", "max"
    );
    for r in &report.ratios {
        s += &format!(
            "{:<56} {:>8.2} {:>8.2} {:>8.2}\n",
            r.what, r.median, r.min, r.max
        );
    }
    s
}

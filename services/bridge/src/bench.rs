//! `uvs bench bridge` (binary `uvs-bridge-bench`): what crossing hosts costs. One-way latency
//! of one payload from a sender process to a receiver process over Zenoh (peer mode, TCP, as
//! the bridge uses it) and over a plain TCP socket, each on loopback and across two network
//! namespaces joined by a veth pair; beside uvs-bus (iceoryx2 shared memory) on one host. The
//! payloads are 64 B, a 640×480 rgb8 frame raw and as JPEG, and a 1920×1080 rgb8 frame raw and
//! as JPEG (the rendered scene, encoded at quality 90); JPEG's encode and decode times per frame
//! are measured beside, so a JPEG frame's whole cost is encode + link + decode.
//!
//! The sender stamps CLOCK_MONOTONIC into the payload's first 8 bytes just before it sends;
//! the receiver takes the time once the whole payload is in its memory (both namespaces share
//! the one clock). Samples are paced so that no queue fills (5 ms for small payloads, up to
//! 40 ms for 6 MB ones); the first [`WARMUP`] are discarded.

use anyhow::{Context, Result, bail};
use serde::Serialize;
use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};
use uvs_msg::monotonic_ns;
use zenoh::Wait;

/// Samples discarded at the start of each measurement.
pub const WARMUP: usize = 20;

/// A receiver that got nothing for this long gives up (and reports what it has).
const IDLE_END: Duration = Duration::from_secs(5);

/// The Zenoh key the bench uses.
const KEY: &str = "uvsbench/data";

/// The bench's own addresses inside its namespaces.
const NS_ADDRS: (&str, &str) = ("10.78.0.1/24", "10.78.0.2/24");

/// One payload.
#[derive(Debug, Clone, Serialize)]
pub struct PayloadSpec {
    /// Its name in the table.
    pub label: String,
    /// Its bytes.
    pub bytes: usize,
    /// Pacing between samples.
    #[serde(skip)]
    pub pace: Duration,
}

/// One measured combination.
#[derive(Debug, Clone, Serialize)]
pub struct BridgeRow {
    /// `zenoh`, `tcp` or `uvs-bus`.
    pub transport: String,
    /// `loopback`, `namespaces` or `shared memory`.
    pub place: String,
    /// The payload's label.
    pub payload: String,
    /// Its bytes.
    pub bytes: usize,
    /// Samples measured (after warm-up).
    pub samples: usize,
    /// Median one-way latency, µs.
    pub p50_us: f64,
    /// 99th percentile, µs.
    pub p99_us: f64,
}

/// JPEG's cost per frame.
#[derive(Debug, Clone, Serialize)]
pub struct JpegRow {
    /// The frame.
    pub frame: String,
    /// The JPEG's bytes at quality 90.
    pub jpeg_bytes: usize,
    /// Median encode time, µs.
    pub encode_p50_us: f64,
    /// Median decode time, µs.
    pub decode_p50_us: f64,
}

/// The whole report.
#[derive(Debug, Clone, Serialize)]
pub struct BridgeReport {
    /// The link measurements.
    pub rows: Vec<BridgeRow>,
    /// JPEG per frame.
    pub jpeg: Vec<JpegRow>,
    /// Why the namespaces were not measured, if they were not.
    pub namespaces_skipped: Option<String>,
}

/// A rendered frame of the scenario's scene at `width` × `height` (the camera's focal length
/// scaled with the width), and its JPEG at quality 90.
fn scene_frame(config: &Path, width: u32, height: u32) -> Result<(Vec<u8>, Vec<u8>)> {
    let base = uvs_config::Scenario::load(config, &[])
        .with_context(|| format!("the bench renders the scene of {}", config.display()))?;
    let scale = width as f64 / base.camera.width as f64;
    let set = [
        format!("camera.width={width}"),
        format!("camera.height={height}"),
        format!("camera.fx={}", base.camera.fx * scale),
        format!("camera.fy={}", base.camera.fy * scale),
        format!("camera.cx={}", base.camera.cx * scale),
        format!("camera.cy={}", base.camera.cy * scale),
        "camera.format=\"rgb8\"".to_owned(),
    ];
    let s = uvs_config::Scenario::load(config, &set)?;
    let geometry = s.frame_geometry();
    let mut renderer =
        uvs_sim::render::SceneRenderer::new(s.camera_model()?, geometry, s.render, 1);
    let mut frame = vec![0u8; geometry.byte_len()?];
    renderer.render(&s.robot_start(), &s.target_path().position(0), &mut frame)?;
    let mut jpeg = Vec::new();
    uvs_jpeg::encode(&geometry, &frame, 90, &mut jpeg)?;
    Ok((frame, jpeg))
}

/// The median of `f`'s run time over `n` runs, µs.
fn median_us(n: usize, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    let mut t = Vec::with_capacity(n);
    for _ in 0..n {
        let began = Instant::now();
        f()?;
        t.push(began.elapsed().as_secs_f64() * 1e6);
    }
    t.sort_by(f64::total_cmp);
    Ok(t[n / 2])
}

/// Percentile `q` of sorted `v`, µs from ns.
fn percentile_us(v: &[u64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let i = ((v.len() as f64 - 1.0) * q).round() as usize;
    v[i.min(v.len() - 1)] as f64 / 1e3
}

/// Where a measurement runs: the sender's and the receiver's namespace (none: this one).
#[derive(Debug, Clone)]
struct Place {
    name: &'static str,
    sender_ns: Option<String>,
    receiver_ns: Option<String>,
    /// The receiver's address.
    addr: String,
}

/// The bench's command in namespace `ns` (or here).
fn peer_command(exe: &Path, ns: Option<&str>) -> Command {
    match ns {
        Some(ns) => {
            let mut c = uvs_netns::NetnsPair::command(ns, &exe.to_string_lossy());
            c.arg("peer");
            c
        }
        None => {
            let mut c = Command::new(exe);
            c.arg("peer");
            c
        }
    }
}

/// Runs one measurement: a receiver, then a sender of `count` samples of `payload_file`.
#[allow(clippy::too_many_arguments)]
fn measure(
    exe: &Path,
    transport: &str,
    place: &Place,
    port: u16,
    prefix: &str,
    payload_file: &Path,
    pace: Duration,
    count: usize,
) -> Result<Vec<u64>> {
    let endpoint = format!("{}:{port}", place.addr);
    let mut receiver = peer_command(exe, place.receiver_ns.as_deref())
        .args(["recv", "--transport", transport, "--endpoint", &endpoint])
        .args(["--prefix", prefix, "--count", &count.to_string()])
        .arg("--payload")
        .arg(payload_file)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .context("cannot start the receiver")?;
    let mut lines = BufReader::new(receiver.stdout.take().context("receiver stdout")?).lines();
    match lines.next() {
        Some(Ok(l)) if l == "ready" => {}
        other => {
            let _ = receiver.kill();
            bail!("the {transport} receiver did not start: {other:?}");
        }
    }
    let sent = peer_command(exe, place.sender_ns.as_deref())
        .args(["send", "--transport", transport, "--endpoint", &endpoint])
        .args(["--prefix", prefix, "--count", &count.to_string()])
        .args(["--pace-us", &pace.as_micros().to_string()])
        .arg("--payload")
        .arg(payload_file)
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .status()
        .context("cannot run the sender")?;
    if !sent.success() {
        let _ = receiver.kill();
        bail!("the {transport} sender failed: {sent}");
    }
    let result = lines.next().context("no result from the receiver")??;
    let _ = receiver.wait();
    let mut lat: Vec<u64> = serde_json::from_str(&result).context("the receiver's result")?;
    if lat.len() <= WARMUP {
        bail!("{transport}: only {} samples arrived", lat.len());
    }
    let mut lat = lat.split_off(WARMUP);
    lat.sort_unstable();
    Ok(lat)
}

/// Runs the whole bench (`exe`: this binary, which is also the peer).
pub fn run(exe: &Path, config: &Path, samples: usize, namespaces: bool) -> Result<BridgeReport> {
    let dir = std::env::temp_dir().join(format!("uvs-bridge-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let (vga, vga_jpeg) = scene_frame(config, 640, 480)?;
    let (hd, hd_jpeg) = scene_frame(config, 1920, 1080)?;
    let payloads: Vec<(PayloadSpec, Vec<u8>)> = vec![
        (spec("64 B", 64, 5), vec![0u8; 64]),
        (spec("640x480 raw", vga.len(), 10), vga.clone()),
        (spec("640x480 JPEG", vga_jpeg.len(), 5), vga_jpeg.clone()),
        (spec("1920x1080 raw", hd.len(), 40), hd.clone()),
        (spec("1920x1080 JPEG", hd_jpeg.len(), 10), hd_jpeg.clone()),
    ];
    let mut files = Vec::new();
    for (i, (_, bytes)) in payloads.iter().enumerate() {
        let f = dir.join(format!("payload{i}"));
        std::fs::write(&f, bytes)?;
        files.push(f);
    }
    // JPEG per frame.
    let mut jpeg = Vec::new();
    for (name, frame, coded, (w, h)) in [
        ("640x480 rgb8", &vga, &vga_jpeg, (640, 480)),
        ("1920x1080 rgb8", &hd, &hd_jpeg, (1920, 1080)),
    ] {
        let g = uvs_core::image::FrameGeometry::packed(w, h, uvs_core::image::PixelFormat::Rgb8);
        let mut out = Vec::new();
        let encode = median_us(31, || Ok(uvs_jpeg::encode(&g, frame, 90, &mut out)?))?;
        let mut back = vec![0u8; frame.len()];
        let decode = median_us(31, || Ok(uvs_jpeg::decode_into(coded, &g, &mut back)?))?;
        jpeg.push(JpegRow {
            frame: name.into(),
            jpeg_bytes: coded.len(),
            encode_p50_us: encode,
            decode_p50_us: decode,
        });
    }
    let mut places = vec![Place {
        name: "loopback",
        sender_ns: None,
        receiver_ns: None,
        addr: "127.0.0.1".into(),
    }];
    let mut skipped = None;
    let pair = if namespaces {
        match uvs_netns::NetnsPair::create("bb", ("send", NS_ADDRS.0), ("recv", NS_ADDRS.1)) {
            Ok(p) => Some(p),
            Err(e) => {
                skipped = Some(format!("cannot create network namespaces here: {e}"));
                None
            }
        }
    } else {
        skipped = Some("--no-namespaces".into());
        None
    };
    if let Some(p) = &pair {
        places.push(Place {
            name: "namespaces",
            sender_ns: Some(p.a.clone()),
            receiver_ns: Some(p.b.clone()),
            addr: p.b_addr.clone(),
        });
    }
    let count = samples + WARMUP;
    let mut rows = Vec::new();
    let mut port = 17_500 + (std::process::id() % 1000) as u16 * 2;
    let mut record = |transport: &str, place: &str, spec: &PayloadSpec, lat: &[u64]| {
        rows.push(BridgeRow {
            transport: transport.into(),
            place: place.into(),
            payload: spec.label.clone(),
            bytes: spec.bytes,
            samples: lat.len(),
            p50_us: percentile_us(lat, 0.5),
            p99_us: percentile_us(lat, 0.99),
        });
    };
    for (i, (spec, _)) in payloads.iter().enumerate() {
        let here = Place {
            name: "shared memory",
            sender_ns: None,
            receiver_ns: None,
            addr: String::new(),
        };
        let prefix = format!("bb{}p{i}", std::process::id());
        let lat = measure(
            exe, "uvs-bus", &here, 0, &prefix, &files[i], spec.pace, count,
        );
        // Both peers are gone: what their prefix left (iceoryx2's global management file) goes.
        let _ = uvs_bus::remove_run_files(&prefix);
        let lat = lat?;
        record("uvs-bus", here.name, spec, &lat);
    }
    for place in &places {
        for transport in ["zenoh", "tcp"] {
            for (i, (spec, _)) in payloads.iter().enumerate() {
                port += 1;
                let lat = measure(exe, transport, place, port, "", &files[i], spec.pace, count)
                    .with_context(|| format!("{transport} {} {}", place.name, spec.label))?;
                record(transport, place.name, spec, &lat);
            }
        }
    }
    drop(pair);
    let _ = std::fs::remove_dir_all(&dir);
    Ok(BridgeReport {
        rows,
        jpeg,
        namespaces_skipped: skipped,
    })
}

fn spec(label: &str, bytes: usize, pace_ms: u64) -> PayloadSpec {
    PayloadSpec {
        label: label.into(),
        bytes,
        pace: Duration::from_millis(pace_ms),
    }
}

/// The report as a table: p50 / p99 per transport and place, and each one's p50 over
/// uvs-bus's.
pub fn table(r: &BridgeReport) -> String {
    let mut out = String::new();
    let labels: Vec<&str> = {
        let mut l: Vec<&str> = Vec::new();
        for row in &r.rows {
            if !l.contains(&row.payload.as_str()) {
                l.push(&row.payload);
            }
        }
        l
    };
    out.push_str(&format!("{:<26}", "one-way p50 / p99, µs"));
    for l in &labels {
        out.push_str(&format!("{l:>20}"));
    }
    out.push('\n');
    let mut keys: Vec<(String, String)> = Vec::new();
    for row in &r.rows {
        let k = (row.transport.clone(), row.place.clone());
        if !keys.contains(&k) {
            keys.push(k);
        }
    }
    let find = |t: &str, p: &str, l: &str| {
        r.rows
            .iter()
            .find(|row| row.transport == t && row.place == p && row.payload == l)
    };
    for (t, p) in &keys {
        out.push_str(&format!("{:<26}", format!("{t}, {p}")));
        for l in &labels {
            match find(t, p, l) {
                Some(row) => out.push_str(&format!(
                    "{:>20}",
                    format!("{:.0} / {:.0}", row.p50_us, row.p99_us)
                )),
                None => out.push_str(&format!("{:>20}", "-")),
            }
        }
        out.push('\n');
    }
    out.push_str(&format!("{:<26}", "p50 over uvs-bus's"));
    out.push('\n');
    for (t, p) in keys.iter().filter(|(t, _)| t != "uvs-bus") {
        out.push_str(&format!("{:<26}", format!("  {t}, {p}")));
        for l in &labels {
            let ratio = find(t, p, l)
                .zip(find("uvs-bus", "shared memory", l))
                .map(|(a, b)| a.p50_us / b.p50_us);
            match ratio {
                Some(x) => out.push_str(&format!("{:>20}", format!("{x:.1}x"))),
                None => out.push_str(&format!("{:>20}", "-")),
            }
        }
        out.push('\n');
    }
    out.push_str("\nJPEG q90 per frame     bytes   encode p50 µs   decode p50 µs\n");
    for j in &r.jpeg {
        out.push_str(&format!(
            "{:<18} {:>9} {:>15.0} {:>15.0}\n",
            j.frame, j.jpeg_bytes, j.encode_p50_us, j.decode_p50_us
        ));
    }
    if let Some(why) = &r.namespaces_skipped {
        out.push_str(&format!("\nnamespaces not measured: {why}\n"));
    }
    out
}

/// A peer's Zenoh session: listening on `endpoint` (the receiver) or connecting to it.
fn zenoh_session(endpoint: &str, listen: bool) -> Result<zenoh::Session> {
    let mut c = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, k: &str, v: &str| {
        c.insert_json5(k, v)
            .map_err(|e| anyhow::anyhow!("zenoh config {k} = {v}: {e}"))
    };
    set(&mut c, "mode", "\"peer\"")?;
    let ep = format!("[\"tcp/{endpoint}\"]");
    if listen {
        set(&mut c, "listen/endpoints", &ep)?;
    } else {
        set(&mut c, "listen/endpoints", "[]")?;
        set(&mut c, "connect/endpoints", &ep)?;
    }
    set(&mut c, "scouting/multicast/enabled", "false")?;
    zenoh::open(c)
        .wait()
        .map_err(|e| anyhow::anyhow!("zenoh session: {e}"))
}

fn stamp_of(buf: &[u8]) -> u64 {
    buf.get(..8)
        .and_then(|b| b.try_into().ok())
        .map(u64::from_le_bytes)
        .unwrap_or(0)
}

/// The receiving peer: prints `ready`, takes `count` samples (or gives up after [`IDLE_END`]
/// without one) and prints their latencies, ns, as a JSON array.
pub fn recv(
    transport: &str,
    endpoint: &str,
    prefix: &str,
    bytes: usize,
    count: usize,
) -> Result<()> {
    let mut lat = Vec::with_capacity(count);
    let mut out = std::io::stdout();
    match transport {
        "zenoh" => {
            let session = zenoh_session(endpoint, true)?;
            let (tx, rx) = mpsc::sync_channel::<u64>(count + 16);
            let _sub = session
                .declare_subscriber(KEY)
                .callback(move |sample| {
                    let payload = sample.payload().to_bytes();
                    let t = monotonic_ns();
                    let _ = tx.try_send(t.saturating_sub(stamp_of(&payload)));
                })
                .wait()
                .map_err(|e| anyhow::anyhow!("zenoh subscriber: {e}"))?;
            writeln!(out, "ready")?;
            out.flush()?;
            while lat.len() < count {
                match rx.recv_timeout(IDLE_END) {
                    Ok(l) => lat.push(l),
                    Err(_) => break,
                }
            }
        }
        "tcp" => {
            let listener = std::net::TcpListener::bind(endpoint)
                .with_context(|| format!("bind {endpoint}"))?;
            writeln!(out, "ready")?;
            out.flush()?;
            let (mut stream, _) = listener.accept()?;
            stream.set_nodelay(true)?;
            stream.set_read_timeout(Some(IDLE_END))?;
            let mut buf = vec![0u8; bytes];
            while lat.len() < count {
                if stream.read_exact(&mut buf).is_err() {
                    break;
                }
                let t = monotonic_ns();
                lat.push(t.saturating_sub(stamp_of(&buf)));
            }
        }
        "uvs-bus" => {
            let bus = uvs_bus::Bus::open(prefix, "receiver")?;
            let sub = bus.frame_subscriber(KEY, &uvs_bus::Qos::default())?;
            writeln!(out, "ready")?;
            out.flush()?;
            let mut idle_since = Instant::now();
            uvs_bus::serve::<anyhow::Error>(
                &[sub.listener()],
                uvs_bus::WaitMode::Block,
                Duration::from_millis(200),
                || {
                    while let Some(s) = sub.receive()? {
                        let t = monotonic_ns();
                        lat.push(t.saturating_sub(stamp_of(s.payload())));
                        idle_since = Instant::now();
                    }
                    Ok(if lat.len() >= count || idle_since.elapsed() > IDLE_END {
                        uvs_bus::Flow::Stop
                    } else {
                        uvs_bus::Flow::Continue
                    })
                },
            )?;
        }
        other => bail!("unknown transport {other}"),
    }
    writeln!(out, "{}", serde_json::to_string(&lat)?)?;
    out.flush()?;
    Ok(())
}

/// The sending peer: sends `count` copies of `payload`, each stamped, `pace` apart.
pub fn send(
    transport: &str,
    endpoint: &str,
    prefix: &str,
    payload: &[u8],
    count: usize,
    pace: Duration,
) -> Result<()> {
    let mut buf = payload.to_vec();
    let stamp = |buf: &mut [u8]| {
        let n = buf.len().min(8);
        buf[..n].copy_from_slice(&monotonic_ns().to_le_bytes()[..n]);
    };
    let mut next = Instant::now();
    let mut pace_wait = || {
        next += pace;
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        }
    };
    match transport {
        "zenoh" => {
            let session = zenoh_session(endpoint, false)?;
            let publisher = session
                .declare_publisher(KEY)
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .express(true)
                .wait()
                .map_err(|e| anyhow::anyhow!("zenoh publisher: {e}"))?;
            let began = Instant::now();
            while !publisher
                .matching_status()
                .wait()
                .map_err(|e| anyhow::anyhow!("zenoh matching: {e}"))?
                .matching()
            {
                if began.elapsed() > Duration::from_secs(10) {
                    bail!("no zenoh subscriber at {endpoint} after 10 s");
                }
                std::thread::sleep(Duration::from_millis(10));
            }
            for _ in 0..count {
                // The message is built before the clock starts, as the bridge builds its own.
                let mut msg = buf.clone();
                stamp(&mut msg);
                publisher
                    .put(msg)
                    .wait()
                    .map_err(|e| anyhow::anyhow!("zenoh put: {e}"))?;
                pace_wait();
            }
            // What is still queued leaves before the session closes.
            std::thread::sleep(Duration::from_millis(200));
        }
        "tcp" => {
            let mut stream = std::net::TcpStream::connect(endpoint)
                .with_context(|| format!("connect {endpoint}"))?;
            stream.set_nodelay(true)?;
            for _ in 0..count {
                stamp(&mut buf);
                stream.write_all(&buf)?;
                pace_wait();
            }
        }
        "uvs-bus" => {
            let bus = uvs_bus::Bus::open(prefix, "sender")?;
            let publ = bus.frame_publisher(KEY, payload.len(), &uvs_bus::Qos::default())?;
            for _ in 0..count {
                let mut loan = publ.loan(payload.len())?;
                loan.payload_mut().copy_from_slice(payload);
                stamp(loan.payload_mut());
                publ.send(loan)?;
                pace_wait();
            }
        }
        other => bail!("unknown transport {other}"),
    }
    Ok(())
}

/// The payload file's bytes.
pub fn read_payload(path: &PathBuf) -> Result<Vec<u8>> {
    std::fs::read(path).with_context(|| format!("payload {}", path.display()))
}

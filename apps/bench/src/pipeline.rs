//! `uvs bench pipeline`: a real-time pipeline with no injected delay, run without and with the
//! probe: end to end, hop by hop, against a model made of raw iceoryx2's transport for each
//! hop's payload and the stages' compute.

use anyhow::{Context, Result};
use serde::Serialize;
use std::path::PathBuf;
use std::time::Duration;
use uvs_msg::topic;
use uvs_probe::Quantiles;

/// What `uvs bench pipeline` is asked to do.
#[derive(Debug, Clone)]
pub struct PipelineBench {
    /// The pipeline config.
    pub config: PathBuf,
    /// The user's overrides (applied after the bench's own, so they win).
    pub overrides: Vec<String>,
    /// The robot's and the camera's rate, Hz.
    pub rate_hz: f64,
    /// Length of each run.
    pub duration: Duration,
    /// Runs without and with the probe, alternating, this many of each.
    pub pairs: usize,
    /// This executable (`uvs service NAME`, `uvs bench ipc-peer`).
    pub exe: PathBuf,
}

/// One term of the end-to-end model.
#[derive(Debug, Clone, Serialize)]
pub struct ModelTerm {
    /// `transport a → b` or `compute s`.
    pub what: String,
    /// What the model takes for it (raw iceoryx2 p50 for the hop's payload, or the stage's
    /// compute p50 from the probe), µs.
    pub model_us: f64,
    /// What the probe measured in the pipeline (p50), µs.
    pub measured_us: f64,
}

/// The outcome of `uvs bench pipeline`.
#[derive(Debug, Clone, Serialize)]
pub struct PipelineReport {
    /// The config.
    pub config: String,
    /// Robot and camera rate, Hz.
    pub rate_hz: f64,
    /// Ticks per run.
    pub ticks: u64,
    /// `direct`, or the frame's bytes.
    pub features: String,
    /// Capture → command from the recorder's copy of every command, runs without the probe.
    pub without_probe: Quantiles,
    /// The same, runs with the probe attached.
    pub with_probe: Quantiles,
    /// (with − without) / without, end-to-end p50, %.
    pub probe_effect_p50_pct: f64,
    /// Sequence gaps the probe saw, summed over every topic and every probed run.
    pub gaps: u64,
    /// How far behind its clock each source ran, over every run.
    pub behind: Behind,
    /// Raw iceoryx2 one-way p50 for the small samples' size, µs (measured by this bench).
    pub raw_small_p50_us: f64,
    /// Raw iceoryx2 one-way p50 for one frame, µs (rendered features only).
    pub raw_frame_p50_us: Option<f64>,
    /// The hops and stages from capture to command: model vs measured.
    pub model: Vec<ModelTerm>,
    /// Σ model terms, µs.
    pub model_sum_us: f64,
    /// Capture → command p50 the probe measured, µs.
    pub end_to_end_p50_us: f64,
    /// end_to_end_p50_us / model_sum_us.
    pub ratio_to_model: f64,
    /// The last probed run's full report (probe.json).
    pub probe: serde_json::Value,
}

/// How far behind their clocks the pipeline's sources ran: a source further behind than its
/// bound skips to the present (a gap), so this is what a slow or busy machine shows instead of
/// latency.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Behind {
    /// Ticks the robot's clock skipped (no truth published), every run.
    pub robot_ticks_skipped: u64,
    /// Exposures the camera skipped: the gaps on its topic the probe saw, probed runs.
    pub camera_exposures_skipped: u64,
    /// The oldest frame the estimator took, ticks behind the tick that took it, every run.
    pub frame_lag_max_ticks: i64,
    /// Ticks in which the robot executed no command, every run.
    pub robot_stood_still: u64,
}

impl PipelineReport {
    /// The report as tables.
    pub fn table(&self) -> String {
        let mut s = format!(
            "pipeline {} at {} Hz, {} ticks per run, features {}\n",
            self.config, self.rate_hz, self.ticks, self.features
        );
        s += &format!(
            "capture → command (recorder), µs {:>8} {:>9} {:>9} {:>9} {:>9}\n",
            "count", "p50", "p90", "p99", "max"
        );
        for (name, q) in [
            ("without probe", &self.without_probe),
            ("with probe", &self.with_probe),
        ] {
            s += &format!(
                "  {name:<29} {:>8} {:>9.1} {:>9.1} {:>9.1} {:>9.1}\n",
                q.count, q.p50_us, q.p90_us, q.p99_us, q.max_us
            );
        }
        s += &format!(
            "probe effect on p50: {:+.1} %; gaps seen by the probe (all probed runs): {}\n",
            self.probe_effect_p50_pct, self.gaps
        );
        let b = &self.behind;
        s += &format!(
            "behind their clocks: robot skipped {} ticks, camera {} exposures (probed runs); oldest frame taken {} ticks behind; robot stood still {} ticks\n",
            b.robot_ticks_skipped,
            b.camera_exposures_skipped,
            b.frame_lag_max_ticks,
            b.robot_stood_still
        );
        s += &format!(
            "{:<34} {:>10} {:>10}   (p50, µs)\n",
            "capture → command, hop by hop", "model", "measured"
        );
        for t in &self.model {
            s += &format!(
                "  {:<32} {:>10.1} {:>10.1}\n",
                t.what, t.model_us, t.measured_us
            );
        }
        s += &format!(
            "  {:<32} {:>10.1} {:>10.1}   (ratio {:.2})\n",
            "end to end", self.model_sum_us, self.end_to_end_p50_us, self.ratio_to_model
        );
        s
    }
}

/// The hops from capture to command, in order, as (from, to) stage names.
const PATH: [(&str, &str); 4] = [
    ("camera", "latency"),
    ("latency", "features"),
    ("features", "estimator"),
    ("estimator", "controller"),
];

fn probe_p50(probe: &serde_json::Value, kind: &str, what: &str) -> Option<f64> {
    probe["latencies"]
        .as_array()?
        .iter()
        .find(|r| r["kind"] == kind && r["what"] == what)
        .and_then(|r| r["p50_us"].as_f64())
}

/// Runs the pipeline of `b.config` in real time at `b.rate_hz` with no injected delay, `pairs`
/// times without and with the probe, and measures raw iceoryx2 for its payloads in between.
pub fn run(b: &PipelineBench) -> Result<PipelineReport> {
    use uvs_supervisor::{Launch, ServiceExe, run_pipeline};
    let period_ms = 1000.0 / b.rate_hz;
    let ticks = (b.duration.as_secs_f64() * b.rate_hz).ceil().max(2.0) as u64;
    let mut overrides: Vec<String> = [
        "pipeline.mode=\"realtime\"".to_owned(),
        format!("pipeline.period_ms={period_ms}"),
        format!("pipeline.camera_period_ms={period_ms}"),
        // The camera exposes half a period after the robot's tick: its frame then shows that
        // tick's pose even when either clock wakes a few ms late on a loaded machine.
        format!("pipeline.camera_phase_ms={}", period_ms / 2.0),
        "pipeline.latency.delay_ms=0.0".to_owned(),
        "pipeline.latency.jitter_ms=0.0".to_owned(),
        "pipeline.latency.drop=0.0".to_owned(),
        "run.features=\"image\"".to_owned(),
        format!("run.steps={ticks}"),
        "run.seeds=1".to_owned(),
        "run.methods=[\"paper\"]".to_owned(),
    ]
    .into();
    overrides.extend(b.overrides.iter().cloned());
    let scenario = uvs_config::Scenario::load(&b.config, &overrides)?;
    let methods = scenario.run.methods.clone();
    let image = scenario.run.features == uvs_config::FeatureSource::Image;
    let frame_bytes = scenario.frame_geometry().byte_len()?;
    let small = std::mem::size_of::<uvs_msg::Features>();
    let raw = |bytes| -> Result<f64> {
        let payload = crate::ipc::Payload::plain(bytes);
        let samples = crate::ipc::SAMPLES;
        Ok(crate::ipc::measure(&b.exe, "iceoryx2", "block", payload, samples, false)?.p50_us)
    };
    let mut without = uvs_probe::Latency::new();
    let mut with = uvs_probe::Latency::new();
    let mut probe = serde_json::Value::Null;
    let mut gaps = 0;
    let mut behind = Behind::default();
    let dir = std::env::temp_dir().join(format!("uvs-bench-pipeline-{}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    for i in 0..b.pairs.max(1) {
        for probed in [false, true] {
            let json = dir.join("probe.json");
            let launch = Launch {
                config: b.config.clone(),
                overrides: overrides.clone(),
                prefix: format!("bpipe{}x{i}{}", std::process::id(), probed as u8),
                services: ServiceExe::SelfExe(b.exe.clone()),
                ready_timeout: Duration::from_secs(10),
                probe: probed.then(|| json.clone()),
                record: None,
                faults: Vec::new(),
                replay: None,
                host: None,
            };
            let records = run_pipeline(&scenario, &methods, &launch)?.into_complete()?;
            let hist = if probed { &mut with } else { &mut without };
            for ns in records.iter().flat_map(|r| &r.end_to_end_ns) {
                hist.record(*ns);
            }
            for r in &records {
                behind.robot_ticks_skipped += r.gaps.truth;
                behind.robot_stood_still += r.gaps.stood_still;
                let lag = r.frames.iter().map(|f| f.lag_ticks).max().unwrap_or(0);
                behind.frame_lag_max_ticks = behind.frame_lag_max_ticks.max(lag);
            }
            if probed {
                let text = std::fs::read_to_string(&json)
                    .with_context(|| format!("the probe wrote no {}", json.display()))?;
                probe = serde_json::from_str(&text)?;
                let topics = probe["topics"].as_array().cloned().unwrap_or_default();
                gaps += topics
                    .iter()
                    .filter_map(|r| r["gaps"].as_u64())
                    .sum::<u64>();
                behind.camera_exposures_skipped += topics
                    .iter()
                    .filter(|r| r["topic"] == topic::FRAME || r["topic"] == topic::OBSERVED)
                    .filter_map(|r| r["gaps"].as_u64())
                    .sum::<u64>();
            }
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    let raw_small = raw(small)?;
    let raw_frame = if image { Some(raw(frame_bytes)?) } else { None };
    let mut model = Vec::new();
    for (i, (from, to)) in PATH.iter().enumerate() {
        let carries_frame = image && i < 2;
        model.push(ModelTerm {
            what: format!("compute {from}"),
            model_us: probe_p50(&probe, "compute", from).unwrap_or(f64::NAN),
            measured_us: probe_p50(&probe, "compute", from).unwrap_or(f64::NAN),
        });
        model.push(ModelTerm {
            what: format!("transport {from} → {to}"),
            model_us: if carries_frame {
                raw_frame.unwrap_or(f64::NAN)
            } else {
                raw_small
            },
            measured_us: probe_p50(&probe, "transport", &format!("{from} → {to}"))
                .unwrap_or(f64::NAN),
        });
    }
    let last = PATH[PATH.len() - 1].1;
    let controller = probe_p50(&probe, "compute", last).unwrap_or(f64::NAN);
    model.push(ModelTerm {
        what: format!("compute {last}"),
        model_us: controller,
        measured_us: controller,
    });
    let model_sum_us: f64 = model.iter().map(|t| t.model_us).sum();
    let end_to_end_p50_us =
        probe_p50(&probe, "end_to_end", "capture → command").unwrap_or(f64::NAN);
    let (without, with) = (without.quantiles(), with.quantiles());
    Ok(PipelineReport {
        config: b.config.display().to_string(),
        rate_hz: b.rate_hz,
        ticks,
        features: if image {
            format!("image, {frame_bytes} B frames")
        } else {
            "direct".to_owned()
        },
        probe_effect_p50_pct: (with.p50_us - without.p50_us) / without.p50_us * 100.0,
        without_probe: without,
        with_probe: with,
        gaps,
        behind,
        raw_small_p50_us: raw_small,
        raw_frame_p50_us: raw_frame,
        model,
        model_sum_us,
        end_to_end_p50_us,
        ratio_to_model: end_to_end_p50_us / model_sum_us,
        probe,
    })
}

//! What the in-process science tests share: the paper's config, a batch of every method over
//! its 20 seeds, and the figures they assert on.
#![allow(dead_code)]

use uvs_config::Scenario;
use uvs_core::delay::Method;
use uvs_inprocess::run_batch;
use uvs_report::{MethodSummary, method_summaries};

/// The repository's paper config.
pub const PAPER: &str = include_str!("../../../../configs/paper-ring.toml");

/// Every method's figures on the paper's config with `overrides`, over its 20 seeds.
pub fn summaries(overrides: &[&str]) -> Vec<(String, MethodSummary)> {
    summaries_of(&Method::ALL, overrides)
}

/// The figures of `methods` on the paper's config with `overrides`, over its 20 seeds.
pub fn summaries_of(methods: &[Method], overrides: &[&str]) -> Vec<(String, MethodSummary)> {
    let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    let scenario = Scenario::from_toml(PAPER, &o).expect("valid scenario");
    assert_eq!(scenario.run.seeds, 20);
    assert_eq!(scenario.noise.pixel_sigma_px, 0.5);
    let records = run_batch(&scenario, methods, false, 2, &|| {}).expect("runs");
    method_summaries(methods, &records)
}

/// The figures of method `m`.
pub fn get(s: &[(String, MethodSummary)], m: Method) -> &MethodSummary {
    &s.iter().find(|(n, _)| n == m.name()).expect("method ran").1
}

/// Steady RMS error, with a run whose median is undefined (diverged) counted as infinite.
pub fn steady(m: &MethodSummary) -> f64 {
    m.steady_rms_mm.unwrap_or(f64::INFINITY)
}

/// The median relative Jacobian error (infinite when undefined).
pub fn jerr(m: &MethodSummary) -> f64 {
    m.jacobian_rel_err_median.unwrap_or(f64::INFINITY)
}

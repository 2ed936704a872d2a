//! Placeholder until the estimator benchmarks land.
fn main() {}

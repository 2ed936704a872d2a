//! Physical units: a scenario may state a quantity per tick, as the paper does, or in seconds,
//! mm/s and ms, so that the same file means the same physical motion at any sample period.
//!
//! Each quantity that depends on the period has two spellings, its *twins* ([`TWINS`]), e.g.
//! `target.path.step_mm` (mm per tick) and `target.path.speed_mm_s`. A file (or a `--set`)
//! states one of them; the one stated last wins, whichever it is: a config that sets a twin
//! drops the other from the base it extends ([`crate::overlay::lay_over`]), and so does a
//! `--set`. Before the scenario is read, [`resolve`] turns every physical spelling into its
//! per-tick twin with the tick `pipeline.period_ms` (default 20 ms; in lock-step it is what a
//! tick means) and the frame period `pipeline.camera_period_ms` (by default the tick). The
//! stages only ever see ticks, so a per-tick file reads exactly as it did before, byte for
//! byte; and `--set pipeline.period_ms=1` on a file in physical units gives the same scenario
//! at 1 kHz.

use crate::ConfigError;
use uvs_core::polyfit::MAX_WINDOW;

/// How a physical value becomes its per-tick twin, with the tick T and the frame period F (s).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Conversion {
    /// A duration, s → the nearest whole number of ticks.
    Ticks,
    /// A duration, ms → the nearest whole number of ticks.
    TicksFromMs,
    /// A duration, ms → the ticks that cover it (rounded up).
    TicksCoveringMs,
    /// The end of a window, s (exclusive) → its last tick (inclusive).
    LastTick,
    /// A window of frames, s → the frames it holds, n (at least 1), as `window` points of
    /// `spacing` frames each: spacing = ⌈n / MAX_WINDOW⌉, window = round(n / spacing).
    FrameWindow,
    /// A rate (mm/s, deg/s) → per tick: v · T.
    PerTick,
    /// A time constant τ, s → the gain per tick 1 − e^(−T/τ): the error a first-order loop
    /// leaves after one tick, whatever the period.
    Gain,
    /// A quantity in units of s^−n (a prior σ of an acceleration, n = 2; a white-noise
    /// spectral density, n = 3 or 5) → per tick: x · Tⁿ ([`Conversion::PerTick`] is n = 1).
    Power(i32),
    /// A memory τ, s → the forgetting factor per frame e^(−F/τ).
    Memory,
}

/// One quantity's two spellings, in the table `table` (dotted).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Twin {
    /// The table both keys live in, e.g. `controller`.
    pub table: &'static str,
    /// The per-tick key, e.g. `gain`.
    pub ticks: &'static str,
    /// The physical key, e.g. `time_constant_s`.
    pub physical: &'static str,
    /// How the physical value becomes the per-tick one.
    pub conversion: Conversion,
}

const fn twin(
    table: &'static str,
    ticks: &'static str,
    physical: &'static str,
    conversion: Conversion,
) -> Twin {
    Twin {
        table,
        ticks,
        physical,
        conversion,
    }
}

/// Every quantity that has a physical spelling.
pub const TWINS: &[Twin] = &[
    twin("run", "steps", "duration_s", Conversion::Ticks),
    twin("run", "delay_ticks", "delay_ms", Conversion::TicksFromMs),
    twin("target.path", "step_mm", "speed_mm_s", Conversion::PerTick),
    twin(
        "robot.plant",
        "max_speed_mm",
        "max_speed_mm_s",
        Conversion::PerTick,
    ),
    twin(
        "robot.plant",
        "max_turn_deg",
        "max_turn_deg_s",
        Conversion::PerTick,
    ),
    twin(
        "robot.plant",
        "accel_mm",
        "accel_mm_s2",
        Conversion::Power(2),
    ),
    twin(
        "robot.plant",
        "turn_accel_deg",
        "turn_accel_deg_s2",
        Conversion::Power(2),
    ),
    twin("robot.plant", "lag", "time_constant_s", Conversion::Gain),
    twin(
        "robot.plant",
        "steer_gain",
        "steer_time_constant_s",
        Conversion::Gain,
    ),
    twin(
        "robot.plant",
        "delay_ticks",
        "delay_ms",
        Conversion::TicksFromMs,
    ),
    twin("estimator.init", "move_ticks", "move_s", Conversion::Ticks),
    twin("estimator.init", "max_ticks", "max_s", Conversion::Ticks),
    twin("controller", "gain", "time_constant_s", Conversion::Gain),
    twin(
        "controller",
        "max_step_mm",
        "max_speed_mm_s",
        Conversion::PerTick,
    ),
    twin(
        "controller",
        "max_accel_mm",
        "max_accel_mm_s2",
        Conversion::Power(2),
    ),
    twin(
        "compensation",
        "max_delay_ticks",
        "max_delay_ms",
        Conversion::TicksCoveringMs,
    ),
    twin(
        "compensation.target",
        "window",
        "window_s",
        Conversion::FrameWindow,
    ),
    twin("metrics", "steady_from", "steady_from_s", Conversion::Ticks),
    twin("metrics", "steady_to", "steady_to_s", Conversion::LastTick),
    // The `tracking` method's motion models: spectral densities, priors and score memory.
    twin(MOTION, "cv_accel", "cv_accel_mm2_s3", Conversion::Power(3)),
    twin(MOTION, "ca_jerk", "ca_jerk_mm2_s5", Conversion::Power(5)),
    twin(MOTION, "ct_accel", "ct_accel_mm2_s3", Conversion::Power(3)),
    twin(MOTION, "ct_turn", "ct_turn_rad2_s3", Conversion::Power(3)),
    twin(
        MOTION,
        "speed_prior",
        "speed_prior_mm_s",
        Conversion::PerTick,
    ),
    twin(
        MOTION,
        "accel_prior",
        "accel_prior_mm_s2",
        Conversion::Power(2),
    ),
    twin(
        MOTION,
        "turn_prior",
        "turn_prior_rad_s",
        Conversion::PerTick,
    ),
    twin(
        MOTION,
        "score_forgetting",
        "score_memory_s",
        Conversion::Memory,
    ),
];

/// The table of the `tracking` method's motion models.
const MOTION: &str = "compensation.tracking.motion";

/// The twin of the key `key` in the table `table` (dotted), if it has one.
pub fn twin_of(table: &str, key: &str) -> Option<&'static str> {
    TWINS
        .iter()
        .filter(|t| t.table == table)
        .find_map(|t| match key {
            k if k == t.ticks => Some(t.physical),
            k if k == t.physical => Some(t.ticks),
            _ => None,
        })
}

/// Turns every physical spelling in `root` into its per-tick twin (see the module's
/// documentation), and gives `pipeline.camera_period_ms` the tick when it is not stated.
pub fn resolve(root: &mut toml::Table) -> Result<(), ConfigError> {
    let ms = |key: &str| -> Result<Option<f64>, ConfigError> {
        match root.get("pipeline").and_then(|p| p.get(key)) {
            None => Ok(None),
            Some(v) => number(v)
                .filter(|x| x.is_finite() && *x > 0.0)
                .map(Some)
                .ok_or_else(|| crate::error::range(&format!("pipeline.{key}"), v, "ms > 0")),
        }
    };
    let tick_ms = ms("period_ms")?;
    let frame_ms = ms("camera_period_ms")?;
    if let (Some(tick_ms), None) = (tick_ms, frame_ms) {
        let pipeline = root
            .get_mut("pipeline")
            .and_then(toml::Value::as_table_mut)
            .expect("period_ms was read from it");
        pipeline.insert("camera_period_ms".into(), toml::Value::Float(tick_ms));
    }
    let tick_ms = tick_ms.unwrap_or(crate::PipelineSection::default().period_ms);
    let frame_ms = frame_ms.unwrap_or(tick_ms);
    for t in TWINS {
        let Some(table) = table_mut(root, t.table) else {
            continue;
        };
        let Some(value) = table.remove(t.physical) else {
            continue;
        };
        let key = format!("{}.{}", t.table, t.physical);
        let x = number(&value)
            .filter(|x| x.is_finite() && *x >= 0.0)
            .ok_or_else(|| crate::error::range(&key, &value, "a number ≥ 0"))?;
        let (tick, frame) = (tick_ms / 1000.0, frame_ms / 1000.0);
        let whole = |n: f64| toml::Value::Integer(n as i64);
        let converted = match t.conversion {
            Conversion::Ticks => whole((x / tick).round()),
            Conversion::TicksFromMs => whole((x / tick_ms).round()),
            Conversion::TicksCoveringMs => whole((x / tick_ms - 1e-9).ceil()),
            Conversion::LastTick => whole(((x / tick).round() - 1.0).max(0.0)),
            Conversion::FrameWindow => {
                let frames = (x / frame).round().max(1.0);
                let spacing = (frames / MAX_WINDOW as f64).ceil();
                table.insert("spacing".into(), whole(spacing));
                whole((frames / spacing).round())
            }
            Conversion::PerTick => toml::Value::Float(x * tick),
            Conversion::Gain if x > 0.0 => toml::Value::Float(-(-tick / x).exp_m1()),
            Conversion::Gain => return Err(crate::error::range(&key, x, "s > 0")),
            Conversion::Power(n) => toml::Value::Float(x * tick.powi(n)),
            Conversion::Memory if x > 0.0 => toml::Value::Float((-frame / x).exp()),
            Conversion::Memory => return Err(crate::error::range(&key, x, "s > 0")),
        };
        table.insert(t.ticks.to_owned(), converted);
    }
    Ok(())
}

/// A TOML integer or float as f64.
fn number(v: &toml::Value) -> Option<f64> {
    match v {
        toml::Value::Integer(i) => Some(*i as f64),
        toml::Value::Float(x) => Some(*x),
        _ => None,
    }
}

/// The table at dotted path `path` under `root`, if there is one.
fn table_mut<'a>(root: &'a mut toml::Table, path: &str) -> Option<&'a mut toml::Table> {
    path.split('.')
        .try_fold(root, |t, part| t.get_mut(part)?.as_table_mut())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn resolved(text: &str) -> toml::Table {
        let mut t: toml::Table = text.parse().unwrap();
        resolve(&mut t).unwrap();
        t
    }

    #[test]
    fn physical_keys_become_their_per_tick_twins_at_the_period() {
        let text = "[run]\nduration_s = 2.0\ndelay_ms = 40.0\n\
                    [target.path]\nkind = \"ring\"\nspeed_mm_s = 750.0\n\
                    [controller]\ntime_constant_s = 0.05\nmax_speed_mm_s = 4000.0\n\
                    [compensation]\nmax_delay_ms = 330.0\n[compensation.target]\nwindow_s = 0.2\n\
                    [metrics]\nsteady_from_s = 0.4\nsteady_to_s = 2.0\n";
        for (period, steps, delay, step, window, spacing) in [
            (20.0, 100, 2, 15.0, 10, 1),
            (10.0, 200, 4, 7.5, 10, 2),
            (1.0, 2000, 40, 0.75, 15, 13),
        ] {
            let t = resolved(&format!("{text}[pipeline]\nperiod_ms = {period:?}\n"));
            assert_eq!(t["run"]["steps"].as_integer(), Some(steps));
            assert_eq!(t["run"]["delay_ticks"].as_integer(), Some(delay));
            assert!(t["run"].get("duration_s").is_none());
            let got = t["target"]["path"]["step_mm"].as_float().unwrap();
            assert!((got - step).abs() < 1e-12, "{got} vs {step}");
            let gain = t["controller"]["gain"].as_float().unwrap();
            let want = 1.0 - (-period / 1000.0 / 0.05f64).exp();
            assert!((gain - want).abs() < 1e-15, "{gain} vs {want}");
            let max = t["controller"]["max_step_mm"].as_float().unwrap();
            assert!((max - 4.0 * period).abs() < 1e-9);
            assert_eq!(
                t["compensation"]["max_delay_ticks"].as_integer(),
                Some((330.0 / period).ceil() as i64)
            );
            let target = &t["compensation"]["target"];
            assert_eq!(target["window"].as_integer(), Some(window));
            assert_eq!(target["spacing"].as_integer(), Some(spacing));
            assert_eq!(t["metrics"]["steady_from"].as_integer(), Some(steps / 5));
            assert_eq!(t["metrics"]["steady_to"].as_integer(), Some(steps - 1));
            assert_eq!(t["pipeline"]["camera_period_ms"].as_float(), Some(period));
        }
    }

    /// The motion models' physical spellings at 20 ms give the per-tick defaults
    /// ([`uvs_core::track::MotionNoise`]), and a density of s⁻³ scales by T³.
    #[test]
    fn the_motion_models_noise_in_seconds_is_the_default_at_20_ms() {
        let text = "[compensation.tracking.motion]\n\
                    cv_accel_mm2_s3 = 62500.0\nca_jerk_mm2_s5 = 3.125e7\n\
                    ct_accel_mm2_s3 = 125.0\nct_turn_rad2_s3 = 0.0125\n\
                    speed_prior_mm_s = 1500.0\naccel_prior_mm_s2 = 5000.0\n\
                    turn_prior_rad_s = 10.0\nscore_memory_s = 0.1898244316205981\n";
        let d = uvs_core::track::MotionNoise::default();
        let t = resolved(&format!("{text}[pipeline]\nperiod_ms = 20.0\n"));
        let m = &t["compensation"]["tracking"]["motion"];
        for (key, want) in [
            ("cv_accel", d.cv_accel),
            ("ca_jerk", d.ca_jerk),
            ("ct_accel", d.ct_accel),
            ("ct_turn", d.ct_turn),
            ("speed_prior", d.speed_prior),
            ("accel_prior", d.accel_prior),
            ("turn_prior", d.turn_prior),
            ("score_forgetting", d.score_forgetting),
        ] {
            let got = m[key].as_float().unwrap();
            assert!((got - want).abs() <= 1e-12 * want, "{key}: {got} vs {want}");
        }
        let t = resolved(&format!("{text}[pipeline]\nperiod_ms = 1.0\n"));
        let m = &t["compensation"]["tracking"]["motion"];
        let cv = m["cv_accel"].as_float().unwrap();
        assert!((cv - 0.5 / 8000.0).abs() < 1e-15, "{cv}");
        let forgetting = m["score_forgetting"].as_float().unwrap();
        assert!(
            (forgetting - 0.9f64.powf(1.0 / 20.0)).abs() < 1e-12,
            "{forgetting}"
        );
    }

    #[test]
    fn a_camera_period_stated_counts_frames_and_a_per_tick_file_is_left_alone() {
        let t = resolved(
            "[pipeline]\nperiod_ms = 1.0\ncamera_period_ms = 20.0\n\
             [compensation.target]\nwindow_s = 0.2\n",
        );
        assert_eq!(t["compensation"]["target"]["window"].as_integer(), Some(10));
        assert_eq!(t["pipeline"]["camera_period_ms"].as_float(), Some(20.0));
        let text = "[run]\nsteps = 100\n[controller]\ngain = 0.5\n";
        assert_eq!(resolved(text), text.parse::<toml::Table>().unwrap());
    }

    #[test]
    fn a_bad_physical_value_is_refused_naming_its_key() {
        for (text, key) in [
            (
                "[controller]\ntime_constant_s = 0.0\n",
                "controller.time_constant_s",
            ),
            ("[run]\nduration_s = \"long\"\n", "run.duration_s"),
            ("[run]\ndelay_ms = -1.0\n", "run.delay_ms"),
            ("[pipeline]\nperiod_ms = 0.0\n", "pipeline.period_ms"),
            (
                "[compensation.tracking.motion]\nscore_memory_s = 0.0\n",
                "compensation.tracking.motion.score_memory_s",
            ),
        ] {
            let mut t: toml::Table = text.parse().unwrap();
            let e = resolve(&mut t).unwrap_err().to_string();
            assert!(e.contains(key), "{text}: {e}");
        }
    }

    #[test]
    fn the_spelling_stated_last_wins_over_a_base_and_under_a_set() {
        let mut base: toml::Table = "[controller]\ngain = 0.5\nsigma_floor = 0.02\n\
                                     [target.path]\nkind = \"ring\"\nstep_mm = 15.0\n"
            .parse()
            .unwrap();
        let over: toml::Table = "[controller]\ntime_constant_s = 0.1\n\
                                 [target]\npath = { kind = \"ring\", speed_mm_s = 500.0 }\n"
            .parse()
            .unwrap();
        crate::overlay::lay_over(&mut base, over);
        assert!(base["controller"].get("gain").is_none());
        assert_eq!(base["controller"]["sigma_floor"].as_float(), Some(0.02));
        assert!(base["target"]["path"].get("step_mm").is_none());
        crate::apply_override(&mut base, "controller.gain=0.25").unwrap();
        crate::apply_override(&mut base, "pipeline.period_ms=10").unwrap();
        resolve(&mut base).unwrap();
        assert_eq!(base["controller"]["gain"].as_float(), Some(0.25));
        assert!(base["controller"].get("time_constant_s").is_none());
        assert_eq!(base["target"]["path"]["step_mm"].as_float(), Some(5.0));
    }

    #[test]
    fn twins_name_each_other() {
        assert_eq!(twin_of("controller", "gain"), Some("time_constant_s"));
        assert_eq!(twin_of("controller", "time_constant_s"), Some("gain"));
        assert_eq!(twin_of("target.path", "step_mm"), Some("speed_mm_s"));
        assert_eq!(twin_of("estimator.init", "step_mm"), None);
        assert_eq!(twin_of("controller", "sigma_floor"), None);
    }

    mod properties {
        use super::*;
        use proptest::prelude::*;

        proptest! {
            /// Whatever the period, the ticks mean the physical quantity: a duration within half
            /// a tick, a step of exactly speed × T, a gain that leaves e^(−T/τ) of the error,
            /// a window of points that spans the stated time within one point.
            #[test]
            fn ticks_follow_the_period(
                period in 0.1f64..100.0,
                duration in 0.5f64..60.0,
                speed in 0.0f64..5000.0,
                tau in 0.001f64..10.0,
                window in 0.01f64..2.0,
            ) {
                let text = format!(
                    "[pipeline]\nperiod_ms = {period:?}\n[run]\nduration_s = {duration:?}\n\
                     [target.path]\nspeed_mm_s = {speed:?}\n\
                     [controller]\ntime_constant_s = {tau:?}\n\
                     [compensation.target]\nwindow_s = {window:?}\n"
                );
                let t = resolved(&text);
                let tick = period / 1000.0;
                let steps = t["run"]["steps"].as_integer().unwrap() as f64;
                prop_assert!((steps * tick - duration).abs() <= tick / 2.0 + 1e-9);
                let step = t["target"]["path"]["step_mm"].as_float().unwrap();
                prop_assert!((step - speed * tick).abs() <= 1e-9 * (1.0 + speed));
                let gain = t["controller"]["gain"].as_float().unwrap();
                prop_assert!(gain > 0.0 && gain < 1.0);
                prop_assert!(((1.0 - gain).ln() + tick / tau).abs() <= 1e-9 * (1.0 + tick / tau));
                let target = &t["compensation"]["target"];
                let (points, spacing) = (
                    target["window"].as_integer().unwrap(),
                    target["spacing"].as_integer().unwrap(),
                );
                prop_assert!((1..=MAX_WINDOW as i64).contains(&points) && spacing >= 1);
                let frames = (window / tick).round().max(1.0);
                let spanned = (points * spacing) as f64;
                prop_assert!((spanned - frames).abs() <= spacing as f64 / 2.0 + 1e-9);
            }
        }
    }
}

//! The scenario configuration of uvs.
//!
//! A scenario is one TOML file (see `configs/paper-ring.toml`, every key commented there), which
//! may extend another (`extends = "paper-ring.toml"`) and state only what differs. It is read in
//! three steps, each with one-line errors that name the key and what is allowed:
//!
//! 1. parse the TOML, lay it over the base it extends ([`overlay`]), and apply `--set key=value`
//!    overrides (dotted keys, TOML values), and turn quantities stated in physical units
//!    (seconds, mm/s, ms) into ticks of `pipeline.period_ms` ([`units`]);
//! 2. deserialize with unknown keys rejected ([`serde_path_to_error`] names the full key);
//! 3. [`Scenario::validate`] checks every range.
//!
//! The builders (`Scenario::camera`, `Scenario::compensator`, …) turn a validated scenario into
//! the stages, so the in-process simulator and the service binaries build them the same way.

use std::path::Path;

mod build;
mod error;
pub mod overlay;
mod sections;
pub mod units;
mod validate;

pub use build::{Measures, STAGE_SERVICES};
pub use error::ConfigError;
pub use overlay::{EXTENDS, apply_override};
pub use sections::*;

/// The supervisor's name in `pipeline.hosts`.
pub const SUPERVISOR: &str = "supervisor";

/// Is `name` a usable host name (1 to 32 ASCII letters, digits, `-`, `_`)?
pub fn valid_host_name(name: &str) -> bool {
    (1..=32).contains(&name.len())
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
}

/// The socket address of a Zenoh TCP endpoint `tcp/ADDRESS:PORT` (an IPv6 address in
/// brackets), if it is one.
pub fn parse_endpoint(endpoint: &str) -> Option<std::net::SocketAddr> {
    endpoint.strip_prefix("tcp/")?.parse().ok()
}

impl Scenario {
    /// Reads a scenario file and the bases it extends, applies the overrides, deserializes and
    /// validates.
    pub fn load(path: &Path, overrides: &[String]) -> Result<Self, ConfigError> {
        Self::from_table(overlay::read_layered(path)?, overrides)
    }

    /// [`Scenario::load`], and the scenario as one self-contained TOML text: its bases laid
    /// under it and the overrides applied, before units are turned into ticks, so that
    /// [`Scenario::from_toml`] reads it back to the same scenario (what a recording keeps).
    pub fn load_with_text(
        path: &Path,
        overrides: &[String],
    ) -> Result<(Self, String), ConfigError> {
        let mut table = overlay::read_layered(path)?;
        for o in overrides {
            apply_override(&mut table, o)?;
        }
        let text = toml::to_string(&table).map_err(|e| ConfigError::Key {
            key: "(the whole config)".into(),
            reason: e.to_string(),
        })?;
        Ok((Self::from_table(table, &[])?, text))
    }

    /// Parses, overrides, deserializes and validates scenario text. Text that `extends` a base
    /// has no folder to find it in: load it from its file with [`Scenario::load`].
    pub fn from_toml(text: &str, overrides: &[String]) -> Result<Self, ConfigError> {
        let mut table = overlay::parse_table(text)?;
        if let Some(base) = overlay::take_extends(&mut table)? {
            return Err(ConfigError::Extends {
                path: "text".into(),
                base,
                reason: "a config given as text has no folder to find its base in; load it from its file".into(),
            });
        }
        Self::from_table(table, overrides)
    }

    fn from_table(mut table: toml::Table, overrides: &[String]) -> Result<Self, ConfigError> {
        for o in overrides {
            apply_override(&mut table, o)?;
        }
        units::resolve(&mut table)?;
        let scenario: Scenario = serde_path_to_error::deserialize(toml::Value::Table(table))
            .map_err(|e| ConfigError::Key {
                key: e.path().to_string(),
                reason: e
                    .inner()
                    .to_string()
                    .lines()
                    .next()
                    .unwrap_or_default()
                    .to_owned(),
            })?;
        scenario.validate()?;
        Ok(scenario)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use uvs_core::delay::Method;

    const PAPER: &str = include_str!("../../../configs/paper-ring.toml");

    fn err(overrides: &[&str]) -> String {
        let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
        Scenario::from_toml(PAPER, &o).unwrap_err().to_string()
    }

    #[test]
    fn a_loaded_config_as_text_reads_back_to_the_same_scenario() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
        for name in [
            "paper-ring.toml",
            "paper-ring-realtime.toml",
            "two-hosts.toml",
        ] {
            let overrides = vec!["run.steps=7".to_owned()];
            let (s, text) = Scenario::load_with_text(&root.join(name), &overrides).unwrap();
            assert_eq!(s.run.steps, 7, "{name}");
            let back = Scenario::from_toml(&text, &[]).unwrap();
            assert_eq!(back.to_toml_value(), s.to_toml_value(), "{name}");
        }
    }

    #[test]
    fn the_paper_config_loads() {
        let s = Scenario::from_toml(PAPER, &[]).unwrap();
        assert_eq!(s.run.delay_ticks, 2);
        assert_eq!(s.compensation.fit.degree, 2);
        assert_eq!(s.compensation.fit.window, 6);
        assert!(s.compensator(Method::Paper).is_ok());
    }

    #[test]
    fn overrides_set_dotted_keys() {
        let s = Scenario::from_toml(
            PAPER,
            &[
                "controller.gain=0.5".into(),
                "camera.k1 = -0.2".into(),
                "estimator.kind=kalman".into(),
            ],
        )
        .unwrap();
        assert_eq!(s.controller.gain, 0.5);
        assert_eq!(s.camera.k1, -0.2);
        assert_eq!(s.estimator_spec().unwrap().name(), "kalman");
        assert!(err(&["nonsense"]).starts_with("--set nonsense"));
    }

    #[test]
    fn bad_values_name_the_key_and_the_allowed_range() {
        let e = err(&["controller.gian=0.5"]);
        assert!(
            e.contains("controller") && e.contains("gian") && e.contains("gain"),
            "{e}"
        );
        let e = err(&["compensation.fit.degree=6"]);
        assert!(
            e.contains("compensation.fit.degree = 6") && e.contains("< compensation.fit.window"),
            "{e}"
        );
        let e = err(&["estimator.rls.lambda=1.5"]);
        assert!(
            e.contains("estimator.rls.lambda = 1.5") && e.contains("0 < lambda ≤ 1"),
            "{e}"
        );
        let e = err(&["estimator.rls.lambda=0"]);
        assert!(e.contains("estimator.rls.lambda"), "{e}");
        let e = err(&["run.delay_ticks=-1"]);
        assert!(
            e.contains("run.delay_ticks = -1") && e.contains("0 ≤ delay_ticks"),
            "{e}"
        );
        let e = err(&["estimator.kind=magic"]);
        assert!(
            e.contains("estimator.kind") && e.contains("broyden, rls, kalman"),
            "{e}"
        );
        let e = err(&["run.methods=[\"fastest\"]"]);
        assert!(
            e.contains("run.methods") && e.contains("traditional"),
            "{e}"
        );
        let e = err(&["camera.fx=-3"]);
        assert!(e.contains("camera.fx"), "{e}");
        for bad in [
            "controller.gian=0.5",
            "compensation.fit.degree=6",
            "run.delay_ticks=-1",
            "camera.look_at=[0.0,0.0,5000.0]",
            "target.path.kind=\"spiral\"",
        ] {
            let e = err(&[bad]);
            assert_eq!(e.lines().count(), 1, "{bad}: {e}");
        }
    }

    #[test]
    fn the_pipeline_section_is_optional_and_checked() {
        let s = Scenario::from_toml(PAPER, &[]).unwrap();
        assert_eq!(s.pipeline, PipelineSection::default());
        assert!(!s.realtime());
        assert_eq!(s.frames_in_flight(), 2, "lock-step holds h frames");
        let rt = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../configs/paper-ring-realtime.toml"
        );
        let s = Scenario::load(Path::new(rt), &[]).unwrap();
        assert!(s.realtime());
        assert_eq!(s.pipeline.latency.delay_ms, 40.0);
        // 40 ms at a 20 ms camera period: 2 frames wait, plus the one arriving.
        assert_eq!(s.frames_in_flight(), 3);
        // (40 + 0 + 20) / 20 + 1 ticks at most between a frame's tick and its use.
        assert_eq!(s.realtime_delay_ticks(), 4);
        for (o, want) in [
            ("pipeline.mode=\"fast\"", "pipeline.mode"),
            ("pipeline.period_ms=0", "pipeline.period_ms = 0"),
            (
                "pipeline.camera_phase_ms=20",
                "pipeline.camera_phase_ms = 20",
            ),
            ("pipeline.latency.drop=1", "pipeline.latency.drop = 1"),
            (
                "pipeline.latency.jitter_ms=50",
                "jitter_ms = 50 is out of range: allowed 0 ≤ ms ≤ delay_ms = 40",
            ),
            ("pipeline.wait=\"poll\"", "pipeline.wait"),
            ("pipeline.cpus=[1, 4096]", "pipeline.cpus = 4096"),
            ("pipeline.cpus=[-1]", "pipeline.cpus"),
            (
                "pipeline.frame_queue_ms=0.5",
                "pipeline.frame_queue_ms = 0.5 is out of range: allowed 1 ≤ ms ≤ 1000",
            ),
            (
                "pipeline.frame_queue_ms=2000",
                "pipeline.frame_queue_ms = 2000",
            ),
            ("pipeline.latency.delays_ms=3", "pipeline.latency"),
        ] {
            let e = err(&[o]);
            assert!(e.contains(want), "{o}: {e}");
        }
        let e = err(&["pipeline.links={odometry={delay_ms=5.0}}"]);
        assert!(
            e.contains("pipeline.links") && e.contains("realtime"),
            "{e}"
        );
        let links = |o: &str| Scenario::load(Path::new(rt), &[o.to_owned()]);
        let s = links("pipeline.links={odometry={delay_ms=5.0},command={delay_ms=45.0}}").unwrap();
        assert_eq!(s.pipeline.links[&Link::Odometry].delay_ms, 5.0);
        assert_eq!(
            s.samples_in_flight(),
            4,
            "45 ms of 20 ms commands: 3 held + 1"
        );
        let s = links("pipeline.fifo_priority={odometry=40,latency-odometry=35}");
        assert!(
            s.is_err(),
            "latency-odometry is not a service without the link"
        );
        let s = Scenario::load(
            Path::new(rt),
            &[
                "pipeline.links={odometry={delay_ms=5.0}}".to_owned(),
                "pipeline.fifo_priority={odometry=40,latency-odometry=35}".to_owned(),
            ],
        )
        .unwrap();
        assert_eq!(s.pipeline.fifo_priority["latency-odometry"], 35);
        for (o, want) in [
            (
                "pipeline.fifo_priority={odometry=0}",
                "pipeline.fifo_priority.odometry = 0 is out of range: allowed 1 ≤ SCHED_FIFO priority ≤ 99",
            ),
            (
                "pipeline.fifo_priority={camera=100}",
                "pipeline.fifo_priority.camera = 100",
            ),
            (
                "pipeline.fifo_priority={camera=300}",
                "pipeline.fifo_priority",
            ),
            (
                "pipeline.fifo_priority={robot=40}",
                "pipeline.fifo_priority.robot",
            ),
            ("pipeline.wait=\"spin\"", "pipeline.fifo_priority = {}"),
            ("pipeline.links={wheel={delay_ms=1.0}}", "pipeline.links"),
            (
                "pipeline.links={command={delay_ms=1.0,drop=2.0}}",
                "pipeline.links.command.drop = 2",
            ),
        ] {
            let e = links(o).unwrap_err().to_string();
            assert!(e.contains(want), "{o}: {e}");
        }
        // A delay that changes mid-run: its tick on the robot's clock, its longest delay sizes
        // the line and the odometry kept.
        let s = links("pipeline.latency.changes=[{ at_s = 1.0, delay_ms = 80.0 }, { at_s = 1.51, delay_ms = 20.0 }]")
            .unwrap();
        assert_eq!(
            s.latency_changes(&s.pipeline.latency),
            vec![(50, 80.0), (76, 20.0)]
        );
        assert_eq!(s.frames_in_flight(), 5, "80 ms of 20 ms frames: 4 held + 1");
        assert_eq!(s.realtime_delay_ticks(), 6, "(80 + 20) / 20 + 1");
        for (o, want) in [
            (
                "pipeline.latency.changes=[{ at_s = 1.0, delay_ms = 80.0 }, { at_s = 0.5, delay_ms = 20.0 }]",
                "pipeline.latency.changes[1].at_s = 0.5 is out of range: allowed > 1: changes in time order",
            ),
            (
                "pipeline.latency={ delay_ms = 40.0, jitter_ms = 10.0, changes = [{ at_s = 1.0, delay_ms = 5.0 }] }",
                "pipeline.latency.changes[0].delay_ms = 5 is out of range: allowed jitter_ms = 10 ≤ ms",
            ),
            ("pipeline.latency.changes=[{ at_s = 1.0 }]", "delay_ms"),
        ] {
            let e = links(o).unwrap_err().to_string();
            assert!(e.contains(want), "{o}: {e}");
        }
        let e = Scenario::load(Path::new(rt), &["pipeline.latency.delay_ms=400".to_owned()])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("compensation.max_delay_ticks = 16") && e.contains("≥ 22"),
            "{e}"
        );
    }

    #[test]
    fn a_missing_file_is_a_read_error() {
        let e = Scenario::load(Path::new("/nonexistent/x.toml"), &[]).unwrap_err();
        assert!(matches!(e, ConfigError::Read { .. }));
        assert!(e.to_string().contains("/nonexistent/x.toml"));
    }

    #[test]
    fn syntax_errors_are_one_line() {
        let e = Scenario::from_toml("[run\nsteps = 3", &[])
            .unwrap_err()
            .to_string();
        assert_eq!(e.lines().count(), 1, "{e}");
    }
}

#[cfg(test)]
mod properties {
    use super::*;
    use proptest::prelude::*;

    /// A TOML key: one of the scenario's own (sections and keys) or made up.
    fn toml_key() -> impl Strategy<Value = String> {
        prop_oneof![
            prop::sample::select(vec![
                "run",
                "camera",
                "robot",
                "target",
                "noise",
                "render",
                "features",
                "estimator",
                "compensation",
                "controller",
                "metrics",
                "pipeline",
                "steps",
                "seeds",
                "width",
                "height",
                "plant",
                "kind",
                "path",
                "pixel_sigma_px",
                "latency",
                "delay_ms",
                "restart",
                "links",
                "fit",
                "window",
                "degree",
                "gain",
                "lambda",
                "start",
            ])
            .prop_map(str::to_owned),
            "[a-z_]{1,8}",
        ]
    }

    /// Any TOML value, nested up to three tables or arrays deep.
    fn toml_value() -> impl Strategy<Value = toml::Value> {
        let leaf = prop_oneof![
            any::<i64>().prop_map(toml::Value::Integer),
            any::<f64>().prop_map(toml::Value::Float),
            any::<bool>().prop_map(toml::Value::Boolean),
            "\\PC{0,12}".prop_map(toml::Value::String),
        ];
        leaf.prop_recursive(3, 24, 4, |inner| {
            prop_oneof![
                prop::collection::vec(inner.clone(), 0..4).prop_map(toml::Value::Array),
                prop::collection::btree_map(toml_key(), inner, 0..4)
                    .prop_map(|m| toml::Value::Table(m.into_iter().collect())),
            ]
        })
    }

    /// A TOML document of tables at the top level.
    fn toml_doc() -> impl Strategy<Value = toml::Table> {
        prop::collection::btree_map(
            toml_key().prop_filter("not a section the paper config already has", |k| {
                !PAPER.contains(&format!("[{k}]"))
            }),
            prop::collection::btree_map(toml_key(), toml_value(), 0..4)
                .prop_map(|m| toml::Value::Table(m.into_iter().collect())),
            0..3,
        )
        .prop_map(|m| m.into_iter().collect())
    }

    const PAPER: &str = include_str!("../../../configs/paper-ring.toml");

    proptest! {
        /// Any text is either a scenario or one line of error; never a panic.
        #[test]
        fn any_text_gives_a_scenario_or_one_error_line(text in "\\PC{0,200}") {
            if let Err(e) = Scenario::from_toml(&text, &[]) {
                prop_assert_eq!(e.to_string().lines().count(), 1);
            }
        }

        /// Any override of any key either validates or names a problem in one line.
        #[test]
        fn any_override_gives_a_scenario_or_one_error_line(
            key in "(run|camera|robot|estimator|compensation|controller|metrics)(\\.[a-z_0-9]{1,12}){0,2}",
            value in "[-+0-9.e\"a-z\\[\\],{}= ]{0,24}",
        ) {
            match Scenario::from_toml(PAPER, &[format!("{key}={value}")]) {
                Ok(s) => prop_assert!(s.validate().is_ok()),
                Err(e) => prop_assert_eq!(e.to_string().lines().count(), 1),
            }
        }

        /// Any bytes in a config file (not even UTF-8) are one line of error; never a panic.
        #[test]
        fn any_bytes_in_a_file_give_a_scenario_or_one_error_line(
            bytes in prop::collection::vec(any::<u8>(), 0..400),
        ) {
            let dir = std::env::temp_dir().join(format!("uvs-config-bytes-{}", std::process::id()));
            std::fs::create_dir_all(&dir).expect("dir");
            let path = dir.join("random.toml");
            std::fs::write(&path, &bytes).expect("write");
            if let Err(e) = Scenario::load(&path, &[]) {
                prop_assert_eq!(e.to_string().lines().count(), 1);
            }
        }

        /// Any well-formed TOML laid over the paper config (random tables, keys from the real
        /// sections and made up, values of every TOML type, nested) is a valid scenario or one
        /// line of error naming what is wrong; never a panic, never an invalid scenario.
        #[test]
        fn any_toml_over_the_paper_config_gives_a_valid_scenario_or_one_error_line(
            doc in toml_doc(),
        ) {
            let text = format!("{PAPER}\n{}", toml::to_string(&doc).expect("toml"));
            match Scenario::from_toml(&text, &[]) {
                Ok(s) => prop_assert!(s.validate().is_ok()),
                Err(e) => prop_assert_eq!(e.to_string().lines().count(), 1),
            }
        }

        /// Any override of the pipeline's and the robot's keys (restarts, timeouts, queues)
        /// validates or names a problem in one line.
        #[test]
        fn any_pipeline_override_gives_a_scenario_or_one_error_line(
            key in prop::sample::select(vec![
                "pipeline.restart", "pipeline.service_restart", "pipeline.max_restarts",
                "pipeline.restart_backoff_ms", "pipeline.stall_ms", "pipeline.estimate_max_age_ms",
                "pipeline.restart_ramp_ticks", "pipeline.frame_queue_ms", "pipeline.period_ms",
                "pipeline.mode", "pipeline.links", "robot.command_timeout_ms", "robot.hold_ms",
                "noise.pixel_sigma_px",
                "camera.width", "render.noise_sigma",
            ]),
            value in prop_oneof![
                Just("\"never\"".to_owned()), Just("\"on-failure\"".to_owned()),
                Just("\"always\"".to_owned()), Just("{ camera = \"always\" }".to_owned()),
                Just("{ nope = \"always\" }".to_owned()), Just("nan".to_owned()),
                Just("inf".to_owned()), Just("-inf".to_owned()), Just("1e308".to_owned()),
                any::<i64>().prop_map(|v| v.to_string()),
                any::<f64>().prop_map(|v| format!("{v:?}")),
                "[a-z\"{}=, 0-9.-]{0,16}",
            ],
        ) {
            match Scenario::from_toml(PAPER, &[format!("{key}={value}")]) {
                Ok(s) => prop_assert!(s.validate().is_ok()),
                Err(e) => prop_assert_eq!(e.to_string().lines().count(), 1),
            }
        }

        /// Numeric overrides of ranged keys are accepted exactly when in range.
        #[test]
        fn lambda_is_accepted_exactly_in_its_range(lambda in -2.0f64..3.0) {
            let r = Scenario::from_toml(PAPER, &[format!("estimator.rls.lambda={lambda:?}")]);
            prop_assert_eq!(r.is_ok(), lambda > 0.0 && lambda <= 1.0);
        }
    }
}

//! What a pipeline is launched from: its services (the six stages and a latency stage per link),
//! the executables they run as, the run's prefix, config and overrides, and the user's errors.

use anyhow::{Context, Result};
use std::path::{Path, PathBuf};
use std::time::Duration;
use uvs_config::{Link, STAGE_SERVICES, Scenario};
use uvs_msg::StageId;

/// A pipeline failure that is the user's to fix (exit status 2).
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// Bad input: a prefix in use, an invalid prefix, a fault on no service.
    #[error("{0}")]
    Usage(String),
}

/// The services of a pipeline, in start order.
pub const SERVICES: [(&str, StageId); 6] = [
    (STAGE_SERVICES[0], StageId::Odometry),
    (STAGE_SERVICES[1], StageId::Camera),
    (STAGE_SERVICES[2], StageId::Latency),
    (STAGE_SERVICES[3], StageId::Features),
    (STAGE_SERVICES[4], StageId::Estimator),
    (STAGE_SERVICES[5], StageId::Controller),
];

/// One service process of a pipeline.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceSpec {
    /// Its name: the stage's, or `latency-LINK` for a latency stage on a link.
    pub name: String,
    /// Its stage.
    pub stage: StageId,
    /// 0, or the link's code for a latency stage on a link.
    pub instance: u32,
    /// The link it delays (a further latency stage).
    pub link: Option<Link>,
    /// Its own binary beside `uvs`, run instead of `uvs service NAME`: `uvs-robot-ros2` for
    /// the odometry of a ROS 2 robot (so that `uvs` never builds a DDS stack).
    pub binary: Option<&'static str>,
}

/// The ROS 2 robot bridge's binary: the odometry service of `robot.plant.kind = "ros2"`.
pub const ROBOT_BRIDGE_BINARY: &str = "uvs-robot-ros2";

/// The services `scenario` runs, in start order ([`Scenario::service_names`]): the six stages,
/// then a latency stage for each of `pipeline.links`.
pub fn services(scenario: &Scenario) -> Vec<ServiceSpec> {
    let links = scenario
        .pipeline
        .links
        .keys()
        .map(|&link| (Some(link), StageId::Latency));
    let stages = SERVICES.iter().map(|&(_, stage)| (None, stage));
    scenario
        .service_names()
        .into_iter()
        .zip(stages.chain(links))
        .map(|(name, (link, stage))| ServiceSpec {
            name,
            stage,
            instance: link.map_or(0, Link::code),
            link,
            binary: (stage == StageId::Odometry && !scenario.robot.plant.is_simulated())
                .then_some(ROBOT_BRIDGE_BINARY),
        })
        .collect()
}

/// The services of `scenario` that run on `host` (all of them on one host, `None`), and on a
/// pipeline that spans hosts the host's bridge (`uvs-bridge`), first.
pub fn local_services(scenario: &Scenario, host: Option<&str>) -> Vec<ServiceSpec> {
    let Some(host) = host else {
        return services(scenario);
    };
    let bridge = ServiceSpec {
        name: BRIDGE.to_owned(),
        stage: StageId::Bridge,
        instance: 0,
        link: None,
        binary: None,
    };
    std::iter::once(bridge)
        .chain(
            services(scenario)
                .into_iter()
                .filter(|s| scenario.host_of(&s.name) == Some(host)),
        )
        .collect()
}

/// The bridge's service name.
pub const BRIDGE: &str = "bridge";

/// Which executables the services run as.
#[derive(Debug, Clone)]
pub enum ServiceExe {
    /// `uvs service NAME` of this very executable: always the same build as the supervisor.
    SelfExe(PathBuf),
    /// The standalone binaries `uvs-NAME` in this directory.
    Binaries(PathBuf),
}

/// How to launch a pipeline.
#[derive(Debug, Clone)]
pub struct Launch {
    /// The config file the services read.
    pub config: PathBuf,
    /// The overrides given to `uvs run`, passed on to every service.
    pub overrides: Vec<String>,
    /// The run prefix.
    pub prefix: String,
    /// How to start the services.
    pub services: ServiceExe,
    /// How long a service may take to become ready.
    pub ready_timeout: Duration,
    /// Start the latency probe with the run, writing its figures here as JSON.
    pub probe: Option<PathBuf>,
    /// Record the run into this MCAP file (`uvs record` beside it).
    pub record: Option<PathBuf>,
    /// Faults to inject in the first run.
    pub faults: Vec<FaultSpec>,
    /// Replay a recording: the odometry and the camera are `uvs-replay`'s stand-ins, which
    /// publish what the recording holds in their place (`uvs replay`).
    pub replay: Option<Replay>,
    /// This host's name in `[hosts]`, for a pipeline that spans hosts (`None`: one host). The
    /// supervisor then starts only the services placed on this host, and the bridge.
    pub host: Option<String>,
}

/// A recording replayed in place of the odometry and the camera.
#[derive(Debug, Clone, PartialEq)]
pub struct Replay {
    /// The MCAP file.
    pub file: PathBuf,
    /// How many times as fast as recorded a real-time replay publishes (lock-step: paced by the
    /// pipeline).
    pub rate: f64,
}

/// The stand-ins' binary of a replay (`uvs-replay serve odometry|camera`).
pub const REPLAY_BINARY: &str = "uvs-replay";

/// The running `uvs` executable and its directory (where cargo puts the service binaries too).
pub fn current_exe() -> Result<(PathBuf, PathBuf)> {
    let exe = std::env::current_exe().context("cannot find the uvs executable")?;
    let dir = exe.parent().map(Path::to_path_buf).unwrap_or_default();
    Ok((exe, dir))
}

/// What a fault injection does to its service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultKind {
    /// SIGKILL.
    Kill,
    /// SIGTERM (the service exits with status 143).
    Term,
    /// SIGSTOP, then SIGCONT after this long.
    Stop(Duration),
}

impl std::fmt::Display for FaultKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            FaultKind::Kill => f.write_str("kill"),
            FaultKind::Term => f.write_str("term"),
            FaultKind::Stop(d) => write!(f, "stop={}", d.as_millis()),
        }
    }
}

/// `uvs run --fault SERVICE@TICK[:kill|:stop=MS|:term]`: a signal sent to a service when the
/// first run of the batch reaches a tick.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FaultSpec {
    /// The service's name (as in [`Scenario::service_names`]).
    pub service: String,
    /// The tick at which it is sent.
    pub tick: u64,
    /// What is sent.
    pub kind: FaultKind,
}

impl std::str::FromStr for FaultSpec {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let form = "SERVICE@TICK[:kill|:stop=MS|:term]";
        let (service, rest) = s
            .split_once('@')
            .ok_or_else(|| format!("--fault {s:?}: expected {form}"))?;
        let (tick, kind) = match rest.split_once(':') {
            Some((t, k)) => (t, Some(k)),
            None => (rest, None),
        };
        let tick = tick
            .parse::<u64>()
            .map_err(|_| format!("--fault {s:?}: tick {tick:?} is not a whole number ≥ 0"))?;
        let kind = match kind {
            None | Some("kill") => FaultKind::Kill,
            Some("term") => FaultKind::Term,
            Some(k) => match k.strip_prefix("stop=").map(str::parse::<u64>) {
                Some(Ok(ms)) if (1..=600_000).contains(&ms) => {
                    FaultKind::Stop(Duration::from_millis(ms))
                }
                _ => {
                    return Err(format!(
                        "--fault {s:?}: {k:?} is none of kill, term, stop=MS (1 ≤ MS ≤ 600000)"
                    ));
                }
            },
        };
        if service.is_empty() {
            return Err(format!("--fault {s:?}: expected {form}"));
        }
        Ok(FaultSpec {
            service: service.to_owned(),
            tick,
            kind,
        })
    }
}

impl FaultSpec {
    /// Checks the service against the scenario's and the tick against its run length.
    pub fn check(&self, scenario: &Scenario) -> Result<(), PipelineError> {
        let names = scenario.service_names();
        if !names.contains(&self.service) {
            return Err(PipelineError::Usage(format!(
                "--fault {}@{}: no service {:?} in this pipeline: {}",
                self.service,
                self.tick,
                self.service,
                names.join(", ")
            )));
        }
        if self.tick >= scenario.run.steps {
            return Err(PipelineError::Usage(format!(
                "--fault {}@{}: tick ≥ run.steps = {}",
                self.service, self.tick, scenario.run.steps
            )));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn faults_parse_with_every_kind_and_refuse_the_rest() {
        let f = |s: &str| s.parse::<FaultSpec>();
        assert_eq!(
            f("estimator@150"),
            Ok(FaultSpec {
                service: "estimator".into(),
                tick: 150,
                kind: FaultKind::Kill
            })
        );
        assert_eq!(f("camera@3:term").map(|f| f.kind), Ok(FaultKind::Term));
        assert_eq!(
            f("latency-command@0:stop=2000").map(|f| f.kind),
            Ok(FaultKind::Stop(Duration::from_millis(2000)))
        );
        for bad in [
            "estimator",
            "@5",
            "estimator@",
            "estimator@-1",
            "estimator@5:nuke",
            "estimator@5:stop=0",
            "estimator@5:stop=x",
            "estimator@5:stop=600001",
        ] {
            let e = f(bad).expect_err(bad);
            assert!(e.starts_with("--fault") && !e.contains('\n'), "{e}");
        }
    }

    proptest! {
        /// Any string: parsed or refused with one line, never a panic; a parsed fault names
        /// the service before its `@`.
        #[test]
        fn any_fault_argument_parses_or_is_one_line(s in "\\PC{0,40}") {
            match s.parse::<FaultSpec>() {
                Ok(f) => {
                    let service = s.split_once('@').map(|(a, _)| a);
                    prop_assert_eq!(service, Some(f.service.as_str()));
                }
                Err(e) => prop_assert!(!e.contains('\n')),
            }
        }

        /// Every well-formed fault parses to what it says.
        #[test]
        fn well_formed_faults_parse(
            service in "[a-z][a-z-]{0,15}",
            tick in 0u64..1_000_000,
            kind in 0usize..3,
            ms in 1u64..=600_000,
        ) {
            let (suffix, want) = match kind {
                0 => (String::new(), FaultKind::Kill),
                1 => (":term".to_owned(), FaultKind::Term),
                _ => (format!(":stop={ms}"), FaultKind::Stop(Duration::from_millis(ms))),
            };
            let f: FaultSpec = format!("{service}@{tick}{suffix}").parse().expect("parses");
            prop_assert_eq!(f, FaultSpec { service, tick, kind: want });
        }
    }
}

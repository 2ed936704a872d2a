//! Which service publishes each topic of a pipeline and which services read it: what a bridge
//! between hosts must carry (a topic crosses when its publisher and a reader run on different
//! hosts). The services open these very topics (`input_topic`, `link_topics`); the test below
//! holds the table to them.

use crate::{input_topic, link_topics};
use uvs_config::{FeatureSource, Link, SUPERVISOR, Scenario};
use uvs_msg::topic;

/// The sample type a topic carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Carries {
    /// `uvs_msg::Control`.
    Control,
    /// `uvs_msg::Ready`.
    Ready,
    /// `uvs_msg::Recorded`.
    Recorded,
    /// `uvs_msg::Truth`.
    Truth,
    /// `uvs_msg::Features`.
    Features,
    /// `uvs_msg::Odometry`.
    Odometry,
    /// `uvs_msg::EstimateMsg`.
    Estimate,
    /// `uvs_msg::CommandMsg`.
    Command,
    /// `uvs_msg::EstimatorInput`.
    EstimatorInput,
    /// Frames: `[u8]` with a `uvs_msg::FrameHeader`.
    Frame,
}

impl Carries {
    /// True for the run's control (`Control`, `Ready`, `Recorded`), false for its data.
    pub fn is_control(self) -> bool {
        matches!(self, Carries::Control | Carries::Ready | Carries::Recorded)
    }
}

/// One topic of a pipeline: what it carries, who publishes it, who reads it (by service name;
/// the supervisor is `supervisor`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Route {
    /// The topic.
    pub topic: &'static str,
    /// Its sample type.
    pub carries: Carries,
    /// The services that publish on it.
    pub publishers: Vec<String>,
    /// The services that read it.
    pub readers: Vec<String>,
}

impl Route {
    fn new(topic: &'static str, carries: Carries, publishers: &[&str], readers: &[&str]) -> Self {
        let own = |v: &[&str]| v.iter().map(|s| (*s).to_owned()).collect();
        Self {
            topic,
            carries,
            publishers: own(publishers),
            readers: own(readers),
        }
    }

    /// Does this topic leave host `host` (published there, read elsewhere)?
    pub fn leaves(&self, scenario: &Scenario, host: &str) -> bool {
        let on = |s: &String| scenario.host_of(s) == Some(host);
        self.publishers.iter().any(on) && self.readers.iter().any(|r| !on(r))
    }

    /// Does this topic come to host `host` (published elsewhere, read there)?
    pub fn arrives(&self, scenario: &Scenario, host: &str) -> bool {
        let on = |s: &String| scenario.host_of(s) == Some(host);
        self.readers.iter().any(on) && self.publishers.iter().any(|p| !on(p))
    }
}

/// Every topic of the pipeline `scenario` describes (the probe, an observer, reads them all and
/// is left out).
pub fn routes(scenario: &Scenario) -> Vec<Route> {
    let names = scenario.service_names();
    let services: Vec<&str> = names.iter().map(String::as_str).collect();
    let realtime = scenario.realtime();
    let mut r = vec![
        Route::new(topic::CONTROL, Carries::Control, &[SUPERVISOR], &services),
        Route::new(topic::READY, Carries::Ready, &services, &[SUPERVISOR]),
        Route::new(
            topic::TRUTH,
            Carries::Truth,
            &["odometry"],
            &["camera", "estimator", SUPERVISOR],
        ),
    ];
    if !realtime {
        r.push(Route::new(
            topic::RECORDED,
            Carries::Recorded,
            &[SUPERVISOR],
            &["odometry"],
        ));
    }
    match scenario.run.features {
        FeatureSource::Image => {
            r.push(Route::new(
                topic::FRAME,
                Carries::Frame,
                &["camera"],
                &["latency"],
            ));
            r.push(Route::new(
                topic::FRAME_DELAYED,
                Carries::Frame,
                &["latency"],
                &["features"],
            ));
        }
        FeatureSource::Direct => {
            r.push(Route::new(
                topic::OBSERVED,
                Carries::Features,
                &["camera"],
                &["latency"],
            ));
            r.push(Route::new(
                topic::OBSERVED_DELAYED,
                Carries::Features,
                &["latency"],
                &["features"],
            ));
        }
    }
    for link in Link::ALL {
        let (carries, producer, consumer) = match link {
            Link::Features => (Carries::Features, "features", "estimator"),
            Link::Odometry => (Carries::Odometry, "odometry", "estimator"),
            Link::Estimate => (Carries::Estimate, "estimator", "controller"),
            Link::Command => (Carries::Command, "controller", "odometry"),
        };
        // The recorder reads the direct topic of each link (the odometry in real time only).
        let recorded = link != Link::Odometry || realtime;
        let (direct, delayed) = link_topics(link);
        let stage = format!("latency-{}", link.name());
        let mut readers = vec![if input_topic(scenario, link) == delayed {
            stage.as_str()
        } else {
            consumer
        }];
        if recorded {
            readers.push(SUPERVISOR);
        }
        r.push(Route::new(direct, carries, &[producer], &readers));
        if input_topic(scenario, link) == delayed {
            r.push(Route::new(delayed, carries, &[&stage], &[consumer]));
        }
    }
    if realtime {
        r.push(Route::new(
            topic::ESTIMATOR_INPUT,
            Carries::EstimatorInput,
            &["estimator"],
            &[SUPERVISOR],
        ));
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scenario(extra: &[&str]) -> Scenario {
        let config = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../configs/paper-ring-realtime.toml"
        );
        let set: Vec<String> = extra.iter().map(|s| s.to_string()).collect();
        Scenario::load(std::path::Path::new(config), &set).expect("valid")
    }

    #[test]
    fn a_camera_on_its_own_host_sends_its_frames_and_its_readiness_and_gets_the_robot_and_the_run()
    {
        let s = scenario(&[
            "run.features=\"image\"",
            "pipeline.hosts={ supervisor = \"main\", camera = \"cam\" }",
            "hosts={ main = { endpoint = \"tcp/10.0.0.1:7447\" }, cam = { endpoint = \"tcp/10.0.0.2:7447\" } }",
        ]);
        let routes = routes(&s);
        let names = |f: &dyn Fn(&Route) -> bool| -> Vec<&str> {
            routes.iter().filter(|r| f(r)).map(|r| r.topic).collect()
        };
        assert_eq!(
            names(&|r| r.leaves(&s, "cam")),
            [topic::READY, topic::FRAME]
        );
        assert_eq!(
            names(&|r| r.arrives(&s, "cam")),
            [topic::CONTROL, topic::TRUTH]
        );
        assert_eq!(
            names(&|r| r.leaves(&s, "main")),
            names(&|r| r.arrives(&s, "cam"))
        );
        assert_eq!(
            names(&|r| r.arrives(&s, "main")),
            names(&|r| r.leaves(&s, "cam"))
        );
    }

    #[test]
    fn on_one_host_nothing_crosses() {
        let s = scenario(&[]);
        assert!(routes(&s).iter().all(|r| !r.leaves(&s, "main")));
        assert_eq!(s.host_of("camera"), None);
    }

    #[test]
    fn a_latency_stage_on_a_link_reads_its_direct_topic_and_feeds_the_consumer() {
        let s = scenario(&["pipeline.links={ command = { delay_ms = 3.0 } }"]);
        let routes = routes(&s);
        let direct = routes
            .iter()
            .find(|r| r.topic == topic::COMMAND)
            .expect("command");
        assert_eq!(direct.readers, ["latency-command", SUPERVISOR]);
        let delayed = routes
            .iter()
            .find(|r| r.topic == topic::COMMAND_DELAYED)
            .expect("delayed");
        assert_eq!(
            (delayed.publishers.as_slice(), delayed.readers.as_slice()),
            (
                &["latency-command".to_owned()][..],
                &["odometry".to_owned()][..]
            )
        );
    }
}

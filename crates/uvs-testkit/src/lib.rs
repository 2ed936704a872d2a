//! Test harness for one service: [`Harness::start`] launches the service's real binary under a
//! prefix of its own, plays the supervisor's part of the run protocol (ready, start, go) and
//! gives the test a bus node to feed inputs and read outputs; dropping it stops the service and
//! checks that the prefix left nothing in /dev/shm or /tmp/iceoryx2.

pub mod heap;

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use uvs_bus::{Bus, Publisher, Subscriber};
use uvs_config::Scenario;
use uvs_core::delay::Method;
use uvs_msg::{CONTROL_GO, CONTROL_START, Control, Ready, topic};

/// The repository's paper config.
pub const PAPER_CONFIG: &str =
    concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/paper-ring.toml");

/// The supervisor's side of the run protocol, for a test: ready, start, go, exit.
pub struct RunControl {
    control: Publisher<Control>,
    ready: Subscriber<Ready>,
}

impl RunControl {
    /// The protocol's ports on the test's node.
    pub fn open(bus: &Bus) -> Self {
        let qos = uvs_service::control_qos();
        Self {
            control: bus
                .publisher::<Control>(topic::CONTROL, &qos)
                .expect("control"),
            ready: bus.subscriber::<Ready>(topic::READY, &qos).expect("ready"),
        }
    }

    /// Waits (at most 10 s) until a service says it is ready for `run` (`u64::MAX`: started).
    pub fn wait_ready(&self, run: u64) {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            while let Some(r) = self.ready.receive().expect("receive ready") {
                if r.run == run {
                    return;
                }
            }
            assert!(Instant::now() < deadline, "service not ready for run {run}");
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    /// Starts run `run` with `method` and `seed`, waits until the service is ready for it, and
    /// says go.
    pub fn begin(&self, run: u64, method: Method, seed: u64) {
        let m = Method::ALL
            .iter()
            .position(|&x| x == method)
            .expect("method") as u32;
        let c = |command| Control {
            command,
            method: m,
            run,
            seed,
        };
        self.control.send(c(CONTROL_START)).expect("start");
        self.wait_ready(run);
        self.control.send(c(CONTROL_GO)).expect("go");
    }

    /// Says the batch is over.
    pub fn exit(&self) {
        let _ = self.control.send(Control::exit(0));
    }
}

/// One service under test.
pub struct Harness {
    /// The scenario the service was started with.
    pub scenario: Scenario,
    /// The prefix.
    pub prefix: String,
    child: Option<Child>,
    run: RunControl,
    /// The test's own node under the service's prefix (the last field: it drops after the
    /// ports, and, the run's last node, closes the run).
    pub bus: Bus,
}

/// A prefix unique to this process and `tag`.
pub fn unique_prefix(tag: &str) -> String {
    format!("{tag}{}", std::process::id())
}

impl Harness {
    /// Starts `binary` with the paper config plus `overrides`, and waits until it is ready.
    /// Create the test's subscribers with [`Harness::bus`] before calling [`Harness::begin`].
    pub fn start(binary: &str, tag: &str, overrides: &[&str]) -> Self {
        Self::start_with_args(binary, tag, overrides, &[])
    }

    /// [`Harness::start`] with further command-line arguments for the service.
    pub fn start_with_args(binary: &str, tag: &str, overrides: &[&str], args: &[&str]) -> Self {
        let prefix = unique_prefix(tag);
        let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
        let scenario = Scenario::load(Path::new(PAPER_CONFIG), &overrides).expect("valid scenario");
        let bus = Bus::open(&prefix, "test").expect("test node");
        let run = RunControl::open(&bus);
        let mut cmd = Command::new(binary);
        cmd.args(["--config", PAPER_CONFIG, "--prefix", &prefix])
            .stdin(Stdio::null());
        for o in &overrides {
            cmd.args(["--set", o]);
        }
        cmd.args(args);
        let child = cmd.spawn().expect("service starts");
        let h = Self {
            bus,
            scenario,
            prefix,
            child: Some(child),
            run,
        };
        h.run.wait_ready(u64::MAX);
        h
    }

    /// Starts run `run` with `method` and `seed`, waits until the service is ready for it, and
    /// says go.
    pub fn begin(&self, run: u64, method: Method, seed: u64) {
        self.run.begin(run, method, seed);
    }

    /// Receives from `sub` until `f` returns `Some`, for at most 10 s.
    pub fn recv<T: std::fmt::Debug + Copy + uvs_msg::ZeroCopySend + 'static>(
        &self,
        sub: &Subscriber<T>,
    ) -> T {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            if let Some(v) = sub.receive().expect("receive") {
                return v;
            }
            assert!(Instant::now() < deadline, "no sample within 10 s");
            std::thread::sleep(Duration::from_micros(200));
        }
    }

    /// The service's pid.
    pub fn pid(&self) -> u32 {
        self.child.as_ref().map_or(0, Child::id)
    }

    /// Asks the service to exit and waits for its status.
    pub fn stop(mut self) -> std::process::ExitStatus {
        self.run.exit();
        self.wait_child()
    }

    fn wait_child(&mut self) -> std::process::ExitStatus {
        let mut child = self.child.take().expect("running");
        let deadline = Instant::now() + Duration::from_secs(5);
        loop {
            if let Some(s) = child.try_wait().expect("wait") {
                return s;
            }
            if Instant::now() > deadline {
                let _ = child.kill();
                return child.wait().expect("wait");
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

impl Drop for Harness {
    fn drop(&mut self) {
        if self.child.is_some() {
            self.run.exit();
            self.wait_child();
        }
    }
}

/// Stops the service (it must exit cleanly), closes the test's node (drop the test's own ports
/// first), and asserts that the prefix left nothing at all in /dev/shm or /tmp/iceoryx2: the
/// service removed its own, and the test's node, the run's last, its management segment.
pub fn finish(h: Harness) {
    let prefix = h.prefix.clone();
    let status = h.stop();
    assert!(status.success(), "service exited with {status}");
    let left = uvs_bus::run_files(&prefix);
    if !left.is_empty() {
        let _ = uvs_bus::remove_run_files(&prefix);
    }
    assert!(left.is_empty(), "left behind: {left:?}");
}

//! The robot's side of the bridge on DDS (`ros2-client`, pure Rust, on RustDDS): one ROS 2
//! node, a `geometry_msgs/msg/Twist` publisher on the link's `cmd_vel`, and
//! `nav_msgs/msg/Odometry` subscriptions on its `odom` (and `truth`), each read by a thread of
//! its own that blocks on the next message and keeps the newest with its arrival time.

use ros2_client::{
    Context, ContextOptions, MessageTypeName, Name, Node, NodeName, NodeOptions, Publisher,
    QosProfile, Subscription,
};
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;
use uvs_ros::link::{Reliability, RobotLink};
use uvs_ros::msg::{Odometry, RosMessage, Twist};

/// Why the robot's DDS side could not be opened, or a command not sent.
#[derive(Debug, thiserror::Error)]
pub enum DdsError {
    /// A topic name of the link that ROS 2 does not accept.
    #[error("robot.plant.{key}: {name:?} is not a ROS 2 topic name ({reason})")]
    BadName {
        /// The key (`cmd_vel`, `odom`, `truth`).
        key: &'static str,
        /// Its value.
        name: String,
        /// What ROS 2 said.
        reason: String,
    },
    /// RustDDS refused to create the participant, node, topic or endpoint.
    #[error("DDS: cannot create the {what}: {reason}")]
    Create {
        /// What (participant, node, topic /cmd_vel, ...).
        what: String,
        /// RustDDS's reason.
        reason: String,
    },
    /// A Twist could not be written.
    #[error("DDS: cannot send the Twist on {topic}: {reason}")]
    Send {
        /// The topic.
        topic: String,
        /// RustDDS's reason.
        reason: String,
    },
}

/// A message as it arrived: the message, when (CLOCK_MONOTONIC ns), and how many arrived on
/// its topic so far.
#[derive(Debug, Clone)]
pub struct Arrived<M> {
    /// The message.
    pub msg: M,
    /// When the reader took it, CLOCK_MONOTONIC ns.
    pub recv_ns: u64,
    /// The messages taken on the topic so far, this one included.
    pub count: u64,
}

/// The newest message of a topic, written by its reader thread.
#[derive(Debug)]
struct Newest<M> {
    slot: Mutex<Option<Arrived<M>>>,
    arrived: Condvar,
}

impl<M: Clone> Newest<M> {
    fn new() -> Arc<Self> {
        Arc::new(Self {
            slot: Mutex::new(None),
            arrived: Condvar::new(),
        })
    }

    fn put(&self, msg: M, recv_ns: u64) {
        let mut slot = self.slot.lock().unwrap_or_else(|e| e.into_inner());
        let count = slot.as_ref().map_or(0, |a| a.count) + 1;
        *slot = Some(Arrived {
            msg,
            recv_ns,
            count,
        });
        self.arrived.notify_all();
    }

    fn get(&self) -> Option<Arrived<M>> {
        self.slot.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }

    /// Waits up to `timeout` for a message after the `count`th; the newest then, if one came.
    fn wait_after(&self, count: u64, timeout: Duration) -> Option<Arrived<M>> {
        let slot = self.slot.lock().unwrap_or_else(|e| e.into_inner());
        let (slot, _) = self
            .arrived
            .wait_timeout_while(slot, timeout, |s| {
                s.as_ref().is_none_or(|a| a.count <= count)
            })
            .unwrap_or_else(|e| e.into_inner());
        slot.clone().filter(|a| a.count > count)
    }
}

/// The commands' publisher and the node it belongs to (which knows who it is matched with).
struct Endpoints {
    cmd_vel: Publisher<Twist>,
    node: Node,
}

/// The robot on DDS (see the module docs).
pub struct DdsRobot {
    /// Present until dropped: then the publisher goes, the node, and its spinner ends, all
    /// before the participant (RustDDS logs an error for an endpoint it can no longer remove).
    endpoints: Option<Endpoints>,
    spinner: Option<std::thread::JoinHandle<()>>,
    cmd_vel_name: String,
    odometry: Arc<Newest<Odometry>>,
    truth: Option<Arc<Newest<Odometry>>>,
    /// Dropped last: the participant outlives every endpoint.
    _context: Context,
}

impl Drop for DdsRobot {
    fn drop(&mut self) {
        drop(self.endpoints.take());
        // The spinner ends once its node is gone; it is not waited for longer than that takes.
        if let Some(spinner) = self.spinner.take() {
            let until = std::time::Instant::now() + Duration::from_millis(500);
            while !spinner.is_finished() && std::time::Instant::now() < until {
                std::thread::sleep(Duration::from_millis(2));
            }
            if spinner.is_finished() {
                let _ = spinner.join();
            }
        }
    }
}

impl std::fmt::Debug for DdsRobot {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DdsRobot")
            .field("cmd_vel", &self.cmd_vel_name)
            .finish_non_exhaustive()
    }
}

/// `full` (e.g. `/robot1/cmd_vel`) as a ROS 2 name.
fn ros_name(key: &'static str, full: &str) -> Result<Name, DdsError> {
    Name::parse(full).map_err(|e| DdsError::BadName {
        key,
        name: full.to_owned(),
        reason: format!("{e:?}"),
    })
}

fn create<T, E: std::fmt::Debug>(what: impl Into<String>, r: Result<T, E>) -> Result<T, DdsError> {
    r.map_err(|e| DdsError::Create {
        what: what.into(),
        reason: format!("{e:?}"),
    })
}

/// The link's QoS: its reliability, keep-last of its depth, volatile. A reliable `publish`
/// never waits for acknowledgements (a dead robot must not stall the bridge's clock): with
/// keep-last, the oldest unacknowledged Twist gives way.
pub fn qos(link: &RobotLink) -> QosProfile {
    use ros2_client::qos::{Durability, History, Reliability as Dds, WhenFull};
    let reliability = match link.reliability {
        Reliability::Reliable => Dds::Reliable {
            when_full: WhenFull::Fail,
        },
        Reliability::BestEffort => Dds::BestEffort,
    };
    QosProfile::publisher_default()
        .reliability(reliability)
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: link.depth })
}

impl DdsRobot {
    /// Joins the link's domain as node `/uvs_robot_bridge`, with the link's topics and QoS;
    /// its readers start at once.
    pub fn open(link: &RobotLink) -> Result<Self, DdsError> {
        let cmd_vel = ros_name("cmd_vel", &link.cmd_vel)?;
        let odom = ros_name("odom", &link.odom)?;
        let truth = link
            .truth
            .as_deref()
            .map(|t| ros_name("truth", t))
            .transpose()?;
        let context = create(
            format!("participant on domain {}", link.domain_id),
            Context::with_options(ContextOptions::new().domain_id(link.domain_id)),
        )?;
        let node_name = create("node name", NodeName::new("/", "uvs_robot_bridge"))?;
        let options = NodeOptions::new()
            .enable_rosout(false)
            .start_parameter_services(false);
        let mut node = create("node", context.new_node(node_name, options))?;
        // The node's spinner keeps its view of who listens (matched subscriptions): the bridge
        // waits for the robot's cmd_vel reader before the first Twist, which would be lost.
        let spinner = create("node's spinner", node.spinner())?;
        let spun = std::thread::Builder::new()
            .name("dds spinner".into())
            .spawn(move || {
                if let Err(e) = futures::executor::block_on(spinner.spin()) {
                    tracing::error!("the DDS node's spinner: {e:?}");
                }
            });
        let spinner = create("node's spinner thread", spun)?;
        let qos = qos(link);
        let twist_type = MessageTypeName::new(Twist::PACKAGE, Twist::NAME);
        let odom_type = MessageTypeName::new(Odometry::PACKAGE, Odometry::NAME);
        let topic = create(
            format!("topic {}", link.cmd_vel),
            node.create_topic(&cmd_vel, twist_type, &qos),
        )?;
        let publisher = create(
            format!("publisher on {}", link.cmd_vel),
            node.create_publisher::<Twist>(&topic, None),
        )?;
        let mut subscribe = |name: &Name, full: &str| -> Result<Arc<Newest<Odometry>>, DdsError> {
            let topic = create(
                format!("topic {full}"),
                node.create_topic(name, odom_type.clone(), &qos),
            )?;
            let sub = create(
                format!("subscription on {full}"),
                node.create_subscription::<Odometry>(&topic, None),
            )?;
            let newest = Newest::new();
            read_forever(full.to_owned(), sub, Arc::clone(&newest));
            Ok(newest)
        };
        let odometry = subscribe(&odom, &link.odom)?;
        let truth = match (&truth, &link.truth) {
            (Some(name), Some(full)) => Some(subscribe(name, full)?),
            _ => None,
        };
        Ok(Self {
            endpoints: Some(Endpoints {
                cmd_vel: publisher,
                node,
            }),
            spinner: Some(spinner),
            cmd_vel_name: link.cmd_vel.clone(),
            odometry,
            truth,
            _context: context,
        })
    }

    fn endpoints(&self) -> &Endpoints {
        self.endpoints.as_ref().expect("present until dropped")
    }

    /// Sends `twist` on the link's `cmd_vel`.
    pub fn send(&self, twist: Twist) -> Result<(), DdsError> {
        self.endpoints()
            .cmd_vel
            .publish(twist)
            .map_err(|e| DdsError::Send {
                topic: self.cmd_vel_name.clone(),
                reason: format!("{e:?}"),
            })
    }

    /// The robot's newest odometry (`None` before its first).
    pub fn odometry(&self) -> Option<Arrived<Odometry>> {
        self.odometry.get()
    }

    /// The robot's newest exact pose (`None` without a truth topic, or before its first).
    pub fn truth(&self) -> Option<Arrived<Odometry>> {
        self.truth.as_ref().and_then(|t| t.get())
    }

    /// Waits up to `timeout` for the robot: its first odometry (and first exact pose, with a
    /// truth topic) and its reader of the commands; `false` if any did not come.
    pub fn wait_for_robot(&self, timeout: Duration) -> bool {
        let start = std::time::Instant::now();
        let left = || timeout.saturating_sub(start.elapsed());
        let heard = self.odometry.wait_after(0, timeout).is_some()
            && self
                .truth
                .as_ref()
                .is_none_or(|t| t.wait_after(0, left()).is_some());
        while heard && !self.listens() {
            if left().is_zero() {
                return false;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        heard
    }

    /// Does a subscription (the robot's) match the commands' publisher?
    pub fn listens(&self) -> bool {
        let e = self.endpoints();
        e.cmd_vel.get_subscription_count(&e.node) > 0
    }

    /// Waits up to `timeout` for an odometry after the `count`th the robot sent
    /// ([`Arrived::count`]): the newest then, or `None`.
    pub fn wait_odometry_after(&self, count: u64, timeout: Duration) -> Option<Arrived<Odometry>> {
        self.odometry.wait_after(count, timeout)
    }
}

/// Starts the thread that takes `sub`'s messages as they arrive into `newest`, for the
/// process's lifetime.
fn read_forever(topic: String, sub: Subscription<Odometry>, newest: Arc<Newest<Odometry>>) {
    let name = format!("dds {topic}");
    let spawned = std::thread::Builder::new()
        .name(name.clone())
        .spawn(move || {
            let mut bad = 0u64;
            loop {
                match futures::executor::block_on(sub.async_take()) {
                    Ok((msg, _)) => newest.put(msg, uvs_msg::monotonic_ns()),
                    Err(e) => {
                        // A sample that does not decode (another type on the topic): said once
                        // a thousand, never fatal.
                        if bad.is_multiple_of(1000) {
                            tracing::warn!(%topic, "DDS: a message that does not decode: {e:?}");
                        }
                        bad += 1;
                    }
                }
            }
        });
    if let Err(e) = spawned {
        tracing::error!("cannot start the thread {name:?}: {e}");
    }
}

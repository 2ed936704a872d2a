//! `uvs-robot-ros2`: the ROS 2 robot bridge of a uvs pipeline (the odometry stage of a real
//! robot); a thin main over [`uvs_robot_ros2::host::run`].

use clap::Parser;
use std::process::ExitCode;
use uvs_service::ServiceArgs;

#[derive(Parser)]
#[command(
    name = "uvs-robot-ros2",
    about = "Drives a ROS 2 robot (Twist out, Odometry in) as the odometry stage of a uvs pipeline"
)]
struct Cli {
    #[command(flatten)]
    service: ServiceArgs,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    uvs_service::exit("uvs-robot-ros2", uvs_robot_ros2::host::run(&cli.service))
}

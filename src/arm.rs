//! The arm's ROS 2 interface: topic names, frames and units shared by the simulator's
//! recorder and publisher, the node and replay. Conventions: REP 103 (metres, base frame z up),
//! REP 145 (IMU data in each IMU's own frame), pressures in pascals.

/// Frame of the arm's base (layer 1's bottom plate), z up.
pub const BASE_FRAME: &str = "base";
/// Frame of the hand tip (the estimated end effector).
pub const TIP_FRAME: &str = "tip";
/// Commanded cylinder pressures (`tensegrity_denkf_msgs/PressureCommand`).
pub const PRESSURE_COMMAND_TOPIC: &str = "/arm/pressure/command";
/// Measured (valve) pressures (`tensegrity_denkf_msgs/PressureCommand`).
pub const PRESSURE_CURRENT_TOPIC: &str = "/arm/pressure/current";
/// Motion-capture pose of the tip (`geometry_msgs/PoseStamped`), the ground truth.
pub const MOCAP_TOPIC: &str = "/mocap/tip_pose";
/// Simulator only: the exact tip pose (`geometry_msgs/PoseStamped`).
pub const SIM_TIP_TRUE_TOPIC: &str = "/sim/tip_pose_true";
/// Simulator only: the external push on the arm (`geometry_msgs/WrenchStamped`), zero when none.
pub const SIM_PUSH_TOPIC: &str = "/sim/push_wrench";
/// Number of pneumatic cylinders on this arm.
pub const N_CYLINDERS: usize = 40;
/// Pascals per megapascal.
pub const PA_PER_MPA: f64 = 1e6;
/// Start of simulated time on the ROS clock (2026-01-01T00:00:00Z), so bags carry plausible stamps.
pub const SIM_EPOCH_NS: i64 = 1_767_225_600_000_000_000;

/// Topic of the IMU at mount `label` (1..=20), e.g. `/arm/imu/mount_05`.
pub fn imu_topic(label: u8) -> String {
    format!("/arm/imu/mount_{label:02}")
}

/// Frame of the IMU at mount `label`, e.g. `imu_mount_05`.
pub fn imu_frame(label: u8) -> String {
    format!("imu_mount_{label:02}")
}

/// The mount label of an IMU topic named by [`imu_topic`].
pub fn label_of_imu_topic(topic: &str) -> Option<u8> {
    topic
        .strip_prefix("/arm/imu/mount_")?
        .parse()
        .ok()
        .filter(|l| (1..=20).contains(l))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn imu_topic_round_trip() {
        for label in 1..=20 {
            assert_eq!(label_of_imu_topic(&imu_topic(label)), Some(label));
        }
        assert_eq!(label_of_imu_topic("/arm/imu/mount_21"), None);
        assert_eq!(label_of_imu_topic("/other"), None);
    }
}

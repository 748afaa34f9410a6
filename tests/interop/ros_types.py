"""ROS 2 message types as rmw_cyclonedds registers them, for the Cyclone DDS peers of the tests:
final structs (plain CDR, not XCDR2) named <pkg>::msg::dds_::<Type>_, fields in .msg order.

Services: rmw_cyclonedds sends a request on rq/<service>Request typed
<pkg>::srv::dds_::<Srv>_Request_ and the reply on rr/<service>Reply typed ..._Response_; each
sample starts with a 16-byte header, a uint64 client id and an int64 sequence number, which the
server echoes in its reply (the client matches replies on both). The classes below spell that
header as the first two members, so their CDR is exactly what rmw_cyclonedds puts on the wire.
"""
import dataclasses

from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import array, float64, int32, int64, sequence, uint8, uint32, uint64


@dataclasses.dataclass
class Time(IdlStruct, typename='builtin_interfaces::msg::dds_::Time_'):
    sec: int32
    nanosec: uint32


@dataclasses.dataclass
class Header(IdlStruct, typename='std_msgs::msg::dds_::Header_'):
    stamp: Time
    frame_id: str


@dataclasses.dataclass
class Point(IdlStruct, typename='geometry_msgs::msg::dds_::Point_'):
    x: float64
    y: float64
    z: float64


@dataclasses.dataclass
class Vector3(IdlStruct, typename='geometry_msgs::msg::dds_::Vector3_'):
    x: float64
    y: float64
    z: float64


@dataclasses.dataclass
class Quaternion(IdlStruct, typename='geometry_msgs::msg::dds_::Quaternion_'):
    x: float64
    y: float64
    z: float64
    w: float64


@dataclasses.dataclass
class Pose(IdlStruct, typename='geometry_msgs::msg::dds_::Pose_'):
    position: Point
    orientation: Quaternion


@dataclasses.dataclass
class PoseStamped(IdlStruct, typename='geometry_msgs::msg::dds_::PoseStamped_'):
    header: Header
    pose: Pose


@dataclasses.dataclass
class PoseWithCovariance(IdlStruct, typename='geometry_msgs::msg::dds_::PoseWithCovariance_'):
    pose: Pose
    covariance: array[float64, 36]


@dataclasses.dataclass
class PoseWithCovarianceStamped(IdlStruct, typename='geometry_msgs::msg::dds_::PoseWithCovarianceStamped_'):
    header: Header
    pose: PoseWithCovariance


@dataclasses.dataclass
class Transform(IdlStruct, typename='geometry_msgs::msg::dds_::Transform_'):
    translation: Vector3
    rotation: Quaternion


@dataclasses.dataclass
class TransformStamped(IdlStruct, typename='geometry_msgs::msg::dds_::TransformStamped_'):
    header: Header
    child_frame_id: str
    transform: Transform


@dataclasses.dataclass
class TFMessage(IdlStruct, typename='tf2_msgs::msg::dds_::TFMessage_'):
    transforms: sequence[TransformStamped]


@dataclasses.dataclass
class Wrench(IdlStruct, typename='geometry_msgs::msg::dds_::Wrench_'):
    force: Vector3
    torque: Vector3


@dataclasses.dataclass
class WrenchStamped(IdlStruct, typename='geometry_msgs::msg::dds_::WrenchStamped_'):
    header: Header
    wrench: Wrench


@dataclasses.dataclass
class Imu(IdlStruct, typename='sensor_msgs::msg::dds_::Imu_'):
    header: Header
    orientation: Quaternion
    orientation_covariance: array[float64, 9]
    angular_velocity: Vector3
    angular_velocity_covariance: array[float64, 9]
    linear_acceleration: Vector3
    linear_acceleration_covariance: array[float64, 9]


@dataclasses.dataclass
class PressureCommand(IdlStruct, typename='tensegrity_denkf_msgs::msg::dds_::PressureCommand_'):
    header: Header
    pressures: sequence[float64]


@dataclasses.dataclass
class EnsembleState(IdlStruct, typename='tensegrity_denkf_msgs::msg::dds_::EnsembleState_'):
    header: Header
    ensemble_size: uint32
    state_dim: uint32
    rate_hz: float64
    used_observation: bool
    mean: sequence[float64]
    covariance: sequence[float64]
    members: sequence[float64]


@dataclasses.dataclass
class VirtualForce(IdlStruct, typename='tensegrity_denkf_msgs::msg::dds_::VirtualForce_'):
    header: Header
    delta: float64
    p: float64
    position_scale: float64
    residual: sequence[float64]
    contact_threshold: float64
    contact: bool


@dataclasses.dataclass
class KeyValue(IdlStruct, typename='diagnostic_msgs::msg::dds_::KeyValue_'):
    key: str
    value: str


@dataclasses.dataclass
class DiagnosticStatus(IdlStruct, typename='diagnostic_msgs::msg::dds_::DiagnosticStatus_'):
    level: uint8
    name: str
    message: str
    hardware_id: str
    values: sequence[KeyValue]


@dataclasses.dataclass
class DiagnosticArray(IdlStruct, typename='diagnostic_msgs::msg::dds_::DiagnosticArray_'):
    header: Header
    status: sequence[DiagnosticStatus]


@dataclasses.dataclass
class Empty(IdlStruct, typename='std_msgs::msg::dds_::Empty_'):
    structure_needs_at_least_one_member: uint8 = 0


@dataclasses.dataclass
class TriggerRequest(IdlStruct, typename='std_srvs::srv::dds_::Trigger_Request_'):
    client_id: uint64
    sequence: int64
    structure_needs_at_least_one_member: uint8 = 0


@dataclasses.dataclass
class TriggerResponse(IdlStruct, typename='std_srvs::srv::dds_::Trigger_Response_'):
    client_id: uint64
    sequence: int64
    success: bool
    message: str


@dataclasses.dataclass
class SetPoseRequest(IdlStruct, typename='tensegrity_denkf_msgs::srv::dds_::SetPose_Request_'):
    client_id: uint64
    sequence: int64
    pose: PoseWithCovarianceStamped


@dataclasses.dataclass
class SetPoseResponse(IdlStruct, typename='tensegrity_denkf_msgs::srv::dds_::SetPose_Response_'):
    client_id: uint64
    sequence: int64
    success: bool
    message: str

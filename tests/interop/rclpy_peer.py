"""ROS 2's own Python client beside the node: rclpy on rmw_fastrtps_cpp (ROS 2's default
middleware), from the PyPI wheels of requirements-ros.txt, with tensegrity_denkf_msgs built by
colcon (`scripts/setup.sh --ros`). Run with .venv-ros/bin/python after
`source .ros/msgs/install/setup.bash`.

  session JSON --seconds S   one rclpy process as a robot driver and its tools: publishes five
                             sensor_msgs/Imu (best effort, as drivers do) and the
                             PressureCommand (reliable) at 30 Hz; echoes ~/pose, ~/ensemble,
                             ~/virtual_force, /diagnostics and /tf; subscribes ~/ensemble with
                             a QoS the node's publisher cannot serve (transient local), counts the
                             incompatible-QoS events; calls ~/reset and ~/set_pose (a good and
                             a refused call); lists, describes, reads and sets parameters.
  imu-return JSON --seconds S  the driver of `session` whose third IMU's publisher goes away for
                             S/3 and comes back with another QoS (reliable); the node's
                             /diagnostics and poses per phase.
  clock JSON --seconds S     a use_sim_time listener: /clock and ~/pose, each pose's stamp
                             against rclpy's simulated clock at its arrival.

Writes a JSON report; exits non-zero only when rclpy itself fails (the Rust test judges).
"""
import argparse
import json
import math
import time

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)
from rclpy.event_handler import SubscriptionEventCallbacks

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped
from rcl_interfaces.srv import DescribeParameters, GetParameters, ListParameters, SetParameters
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu
from std_srvs.srv import Trigger
from tensegrity_denkf_msgs.msg import EnsembleState, PressureCommand, VirtualForce
from tensegrity_denkf_msgs.srv import SetPose
# tests/interop/tf2_msgs (ROS 2's tf2_msgs has no wheel): TFMessage as ROS 2 defines it.
from tf2_msgs.msg import TFMessage

IMU_TOPICS = ['/arm/imu/mount_01', '/arm/imu/mount_05', '/arm/imu/mount_09',
              '/arm/imu/mount_14', '/arm/imu/mount_18']
PRESSURE_TOPIC = '/arm/pressure/command'
RATE_HZ = 30.0
RELIABLE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


def stamp_s(header):
    return header.stamp.sec + 1e-9 * header.stamp.nanosec


class Echo:
    """Counts and checks what arrives on one topic."""

    def __init__(self):
        self.count = 0
        self.errors = []
        self.first = None

    def error(self, text):
        if len(self.errors) < 5:
            self.errors.append(text)


def spin_for(executor, seconds, until=None):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.02)
        if until is not None and until():
            return True
    return until is None


def call(executor, client, request, timeout):
    """A service call from rclpy: (reply or None, seconds to the reply)."""
    if not client.wait_for_service(timeout_sec=timeout):
        return None, None
    t0 = time.monotonic()
    future = client.call_async(request)
    spin_for(executor, timeout, until=future.done)
    return (future.result() if future.done() else None), time.monotonic() - t0


class Driver:
    """A robot driver: five sensor_msgs/Imu (best effort, as drivers publish them) and the
    PressureCommand (reliable) at 30 Hz, with one IMU's publisher removable and re-creatable
    with another QoS."""

    def __init__(self, node):
        self.node = node
        self.imus = [node.create_publisher(Imu, t, qos_profile_sensor_data) for t in IMU_TOPICS]
        self.pressure = node.create_publisher(PressureCommand, PRESSURE_TOPIC, RELIABLE)
        self.sent = {'imu': 0, 'pressure': 0}
        node.create_timer(1.0 / RATE_HZ, self.drive)

    def drop_imu(self, k):
        """IMU k's publisher destroyed (its driver gone)."""
        self.node.destroy_publisher(self.imus[k])
        self.imus[k] = None

    def restore_imu(self, k, qos):
        """IMU k back, on a new publisher with `qos`."""
        self.imus[k] = self.node.create_publisher(Imu, IMU_TOPICS[k], qos)

    def drive(self):
        now = self.node.get_clock().now().to_msg()
        t = now.sec + 1e-9 * now.nanosec
        for k, pub in enumerate(self.imus):
            if pub is None:
                continue
            m = Imu()
            m.header.stamp = now
            m.header.frame_id = f'imu_{k}'
            tilt = 0.05 * (k + 1) * math.sin(0.5 * t + k)
            m.linear_acceleration.x = 9.81 * math.sin(tilt)
            m.linear_acceleration.z = 9.81 * math.cos(tilt)
            m.angular_velocity.y = 0.025 * (k + 1) * math.cos(0.5 * t + k)
            m.orientation_covariance[0] = -1.0
            pub.publish(m)
            self.sent['imu'] += 1
        c = PressureCommand()
        c.header.stamp = now
        c.header.frame_id = 'base'
        c.pressures = [60.0 + 20.0 * math.sin(0.3 * t + 0.2 * i) for i in range(40)]
        self.pressure.publish(c)
        self.sent['pressure'] += 1


def robot_and_tools():
    """rclpy up: the robot driver's node, the tools' node and one executor spinning both."""
    rclpy.init()
    robot = Node('rclpy_robot')
    tools = Node('rclpy_tools')
    executor = SingleThreadedExecutor()
    executor.add_node(robot)
    executor.add_node(tools)
    return robot, tools, executor


def diagnostics_level(status):
    return (int.from_bytes(status.level, 'little') if isinstance(status.level, bytes)
            else int(status.level))


def imu_return(args):
    """Three phases of S/3: all five IMUs; the third IMU's publisher gone; that IMU back on a
    new publisher with another QoS (reliable, depth 10, where drivers use best effort). Per
    phase: poses, and the node's /diagnostics (levels, messages, and its silent flag and rate
    for that IMU)."""
    robot, tools, executor = robot_and_tools()
    driver = Driver(robot)
    k, topic = 2, IMU_TOPICS[2]
    phases = {name: {'poses': 0, 'levels': [], 'messages': [], 'silent': [], 'rate_hz': []}
              for name in ('before', 'gone', 'back')}
    phase = ['before']

    def on_pose(_):
        phases[phase[0]]['poses'] += 1

    def on_diagnostics(m):
        for status in m.status:
            if 'denkf' not in status.name:
                continue
            p = phases[phase[0]]
            p['levels'].append(diagnostics_level(status))
            if status.message not in p['messages']:
                p['messages'].append(status.message)
            values = {v.key: v.value for v in status.values}
            p['silent'].append(values.get(f'input.{topic}.silent'))
            p['rate_hz'].append(values.get(f'input.{topic}.rate_hz'))

    tools.create_subscription(PoseWithCovarianceStamped, '/denkf/pose', on_pose, RELIABLE)
    tools.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, RELIABLE)
    third = args.seconds / 3
    spin_for(executor, third)
    phase[0] = 'gone'
    driver.drop_imu(k)
    spin_for(executor, third)
    phase[0] = 'back'
    driver.restore_imu(k, RELIABLE)
    spin_for(executor, third)
    report = {'topic': topic, 'phases': phases, 'sent': driver.sent}
    with open(args.json, 'w') as f:
        json.dump(report, f, indent=1)
    print('done', flush=True)
    executor.shutdown()
    rclpy.shutdown()


def session(args):
    robot, tools, executor = robot_and_tools()
    report = {'errors': []}

    # The robot driver: five IMUs and the pressure command at 30 Hz.
    driver = Driver(robot)
    sent = driver.sent

    # The tools: echo every output.
    echoes = {name: Echo() for name in ('pose', 'ensemble', 'virtual_force', 'diagnostics', 'tf')}

    def on_pose(m):
        e = echoes['pose']
        e.count += 1
        p = m.pose.pose.position
        if not all(math.isfinite(v) for v in (p.x, p.y, p.z)):
            e.error('non-finite position')
        if m.header.frame_id != 'base':
            e.error(f'frame {m.header.frame_id!r}')
        if len(m.pose.covariance) != 36:
            e.error(f'{len(m.pose.covariance)} covariance entries')
        e.first = e.first or [p.x, p.y, p.z]
        e.last = [p.x, p.y, p.z]

    def on_ensemble(m):
        e = echoes['ensemble']
        e.count += 1
        e.ensemble_size = m.ensemble_size
        if len(m.members) != m.ensemble_size * m.state_dim:
            e.error(f'{len(m.members)} members values for {m.ensemble_size} x {m.state_dim}')

    def on_virtual_force(m):
        e = echoes['virtual_force']
        e.count += 1
        if not (math.isfinite(m.delta) and math.isfinite(m.contact_score)):
            e.error('non-finite delta or contact_score')
        e.p = m.p

    def on_tf(m):
        e = echoes['tf']
        e.count += 1
        e.transforms = len(m.transforms)
        for t in m.transforms:
            e.frames = [t.header.frame_id, t.child_frame_id]
            r = t.transform.rotation
            norm = math.sqrt(r.x ** 2 + r.y ** 2 + r.z ** 2 + r.w ** 2)
            if abs(norm - 1.0) > 1e-6:
                e.error(f'rotation of norm {norm}')

    def on_diagnostics(m):
        e = echoes['diagnostics']
        for status in m.status:
            if 'denkf' in status.name:
                e.count += 1
                e.level = diagnostics_level(status)
                e.message = status.message

    tools.create_subscription(PoseWithCovarianceStamped, '/denkf/pose', on_pose, RELIABLE)
    tools.create_subscription(EnsembleState, '/denkf/ensemble', on_ensemble, RELIABLE)
    tools.create_subscription(VirtualForce, '/denkf/virtual_force', on_virtual_force, RELIABLE)
    tools.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, RELIABLE)
    # As tf2_ros' TransformListener subscribes (reliable, volatile, keep last 100).
    tools.create_subscription(TFMessage, '/tf', on_tf, QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE))

    # A subscriber asking for what the node's volatile publisher cannot give.
    incompatible = {'events': 0, 'policy': None, 'messages': 0}

    def on_incompatible(event):
        incompatible['events'] += 1
        incompatible['policy'] = str(event.last_policy_kind)

    def on_stale(_):
        incompatible['messages'] += 1

    durable = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    tools.create_subscription(EnsembleState, '/denkf/ensemble', on_stale, durable,
                              event_callbacks=SubscriptionEventCallbacks(
                                  incompatible_qos=on_incompatible))

    # Let the node estimate for a while.
    spin_for(executor, args.seconds / 2)
    poses_before_calls = echoes['pose'].count

    calls = {}
    reset = tools.create_client(Trigger, '/denkf/reset')
    reply, took = call(executor, reset, Trigger.Request(), 10.0)
    calls['reset'] = None if reply is None else {'success': reply.success, 'message': reply.message,
                                                 'seconds': took}
    set_pose = tools.create_client(SetPose, '/denkf/set_pose')
    request = SetPose.Request()
    request.pose.header.frame_id = 'base'
    request.pose.pose.pose.position.x = 0.01
    request.pose.pose.pose.position.y = -0.02
    request.pose.pose.pose.position.z = -0.35
    request.pose.pose.pose.orientation.w = 1.0
    for i in (0, 7, 14):
        request.pose.pose.covariance[i] = 1e-6
    for i in (21, 28, 35):
        request.pose.pose.covariance[i] = 1e-4
    reply, took = call(executor, set_pose, request, 10.0)
    calls['set_pose'] = None if reply is None else {'success': reply.success,
                                                    'message': reply.message, 'seconds': took}
    request.pose.header.frame_id = 'not_a_frame'
    reply, took = call(executor, set_pose, request, 10.0)
    calls['set_pose_bad_frame'] = None if reply is None else {'success': reply.success,
                                                              'message': reply.message}
    report['calls'] = calls

    # Parameters, as `ros2 param list / describe / get / set` do it.
    params = {}
    client = tools.create_client(ListParameters, '/denkf/list_parameters')
    reply, _ = call(executor, client, ListParameters.Request(), 10.0)
    params['names'] = None if reply is None else list(reply.result.names)
    client = tools.create_client(DescribeParameters, '/denkf/describe_parameters')
    reply, _ = call(executor, client, DescribeParameters.Request(names=['schedule.rate_hz', 'inputs.imu_topics']), 10.0)
    params['descriptors'] = None if reply is None else [
        {'name': d.name, 'type': int(d.type), 'read_only': bool(d.read_only),
         'description': d.description} for d in reply.descriptors]
    client = tools.create_client(GetParameters, '/denkf/get_parameters')
    reply, _ = call(executor, client, GetParameters.Request(names=['schedule.rate_hz', 'inputs.imu_topics']), 10.0)
    params['values'] = None if reply is None else [parameter_value_to_python(v)
                                                   for v in reply.values]
    client = tools.create_client(SetParameters, '/denkf/set_parameters')
    reply, _ = call(executor, client, SetParameters.Request(
        parameters=[Parameter('schedule.rate_hz', Parameter.Type.DOUBLE, 10.0).to_parameter_msg()]), 10.0)
    params['set'] = None if reply is None else [
        {'successful': r.successful, 'reason': r.reason} for r in reply.results]
    reply, _ = call(executor, tools.create_client(GetParameters, '/denkf/get_parameters'),
                    GetParameters.Request(names=['schedule.rate_hz']), 10.0)
    params['rate_hz_after_set'] = None if reply is None else reply.values[0].double_value
    report['parameters'] = params

    spin_for(executor, args.seconds / 2)
    report['sent'] = sent
    report['poses_before_calls'] = poses_before_calls
    report['echo'] = {name: {k: v for k, v in vars(e).items()} for name, e in echoes.items()}
    report['incompatible_qos'] = incompatible
    with open(args.json, 'w') as f:
        json.dump(report, f, indent=1, default=str)
    print('done', flush=True)
    executor.shutdown()
    rclpy.shutdown()


def clock(args):
    rclpy.init()
    node = Node('rclpy_sim_time', parameter_overrides=[
        Parameter('use_sim_time', Parameter.Type.BOOL, True)])
    ticks, lags = [], []

    def on_clock(m):
        ticks.append(m.clock.sec + 1e-9 * m.clock.nanosec)

    def on_pose(m):
        now = node.get_clock().now().nanoseconds * 1e-9
        lags.append(now - stamp_s(m.header))

    clock_qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
    node.create_subscription(Clock, '/clock', on_clock, clock_qos)
    node.create_subscription(PoseWithCovarianceStamped, '/denkf/pose', on_pose, RELIABLE)
    print('ready', flush=True)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spin_for(executor, args.seconds)
    wall = time.time()
    report = {
        'clock_ticks': len(ticks),
        'clock_first_s': ticks[0] if ticks else None,
        'clock_last_s': ticks[-1] if ticks else None,
        'poses': len(lags),
        'pose_lag_s': {'min': min(lags), 'max': max(lags),
                       'median': sorted(lags)[len(lags) // 2]} if lags else None,
        'sim_now_s': node.get_clock().now().nanoseconds * 1e-9,
        'wall_now_s': wall,
    }
    with open(args.json, 'w') as f:
        json.dump(report, f, indent=1)
    executor.shutdown()
    rclpy.shutdown()


def main():
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawTextHelpFormatter)
    sub = parser.add_subparsers(dest='command', required=True)
    for name in ('session', 'clock', 'imu-return'):
        p = sub.add_parser(name)
        p.add_argument('json')
        p.add_argument('--seconds', type=float, default=12.0)
    args = parser.parse_args()
    {'session': session, 'clock': clock, 'imu-return': imu_return}[args.command](args)


if __name__ == '__main__':
    main()

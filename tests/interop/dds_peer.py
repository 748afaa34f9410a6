#!/usr/bin/env python3
"""A Cyclone DDS peer standing in for an rclpy tool (rmw_cyclonedds is Cyclone underneath).

  dds_peer.py listen OUT.json --domain D --imus 1,5,9 [--ground-truth] [--timeout S] [--idle S]
      Subscribes to the simulated arm's topics as a ROS 2 node would: DDS topics rt/<name>, type
      names <pkg>::msg::dds_::<Type>_, final (XCDR1) types, QoS matching what `denkf sim` offers
      (best effort for the sensor-data topics, reliable for the pressure command and ground truth).
      Prints "ready" once its readers exist, then takes samples until none arrived for --idle
      seconds after the first, or --timeout seconds in all. Checks every sample's values (finite,
      frames, 40 pressures, IMU specific force within 0.3 m/s^2 of g in the first second, tip z
      within the arm's reach 0.5..1.2 m) and writes
      OUT.json: {"topics": {topic: {"count", "first_wall_s", "messages": [plain values]}},
      "errors": [...], "started_wall_s"}. Exits 1 if any check failed or nothing arrived.
"""
import argparse
import dataclasses
import json
import math
import sys
import time

from cyclonedds.domain import DomainParticipant
from cyclonedds.qos import Policy, Qos
from cyclonedds.sub import DataReader
from cyclonedds.internal import InvalidSample
from cyclonedds.topic import Topic
from cyclonedds.util import duration
from ros_types import (
    Imu,
    PoseStamped,
    PressureCommand,
    WrenchStamped,
)


SIM_EPOCH_NS = 1_767_225_600_000_000_000
G = 9.80665
N_CYLINDERS = 40


def stamp_ns(header):
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def finite(values):
    return all(math.isfinite(v) for v in values)


def check_header(topic, msg, frame, errors):
    if msg.header.frame_id != frame:
        errors.append(f'{topic}: frame_id {msg.header.frame_id!r}, expected {frame!r}')
    t = stamp_ns(msg.header)
    if not SIM_EPOCH_NS <= t < SIM_EPOCH_NS + 3600 * 10**9:
        errors.append(f'{topic}: stamp {t} outside the simulated hour from 2026-01-01')


def check_imu(topic, msg, label, errors, sim_s):
    check_header(topic, msg, f'imu_mount_{label:02d}', errors)
    a = msg.linear_acceleration
    w = msg.angular_velocity
    values = [a.x, a.y, a.z, w.x, w.y, w.z]
    if not finite(values):
        errors.append(f'{topic}: non-finite IMU values {values}')
        return
    norm = math.sqrt(a.x**2 + a.y**2 + a.z**2)
    # The arm starts at rest: specific force g, plus bias and noise (seen: within 0.04 m/s^2).
    if sim_s < 1.0 and abs(norm - G) > 0.3:
        errors.append(f'{topic}: |specific force| {norm:.3f} m/s^2 at t={sim_s:.3f} s, expected ~{G}')
    if not 0.0 < norm < 5 * G:
        errors.append(f'{topic}: |specific force| {norm:.3f} m/s^2')
    if msg.orientation_covariance[0] != -1.0:
        errors.append(f'{topic}: orientation_covariance[0] = {msg.orientation_covariance[0]}, expected -1')


def check_pressures(topic, msg, errors, _sim_s):
    check_header(topic, msg, 'base', errors)
    p = list(msg.pressures)
    if len(p) != N_CYLINDERS:
        errors.append(f'{topic}: {len(p)} pressures, expected {N_CYLINDERS}')
    if not finite(p) or any(v < -1e5 or v > 2e6 for v in p):
        errors.append(f'{topic}: pressures outside -0.1..2 MPa: {p[:4]}...')


def check_pose(topic, msg, errors, _sim_s):
    check_header(topic, msg, 'base', errors)
    pos, q = msg.pose.position, msg.pose.orientation
    if not finite([pos.x, pos.y, pos.z, q.x, q.y, q.z, q.w]):
        errors.append(f'{topic}: non-finite pose')
        return
    if not 0.5 <= pos.z <= 1.2:
        errors.append(f'{topic}: tip z = {pos.z:.3f} m, outside the arm\'s reach 0.5..1.2 m')
    qn = math.sqrt(q.x**2 + q.y**2 + q.z**2 + q.w**2)
    if abs(qn - 1.0) > 1e-6:
        errors.append(f'{topic}: quaternion norm {qn}')


def check_wrench(topic, msg, errors, _sim_s):
    check_header(topic, msg, 'base', errors)
    f, t = msg.wrench.force, msg.wrench.torque
    if not finite([f.x, f.y, f.z, t.x, t.y, t.z]):
        errors.append(f'{topic}: non-finite wrench')


def plain(value):
    """Dataclasses, arrays and sequences as JSON-able dicts and lists."""
    if dataclasses.is_dataclass(value):
        return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if hasattr(value, 'tolist'):
        return value.tolist()
    return value


def listen(args):
    best_effort = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(64))
    reliable = Qos(Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)), Policy.History.KeepLast(64))
    topics = []  # (ros topic, type, qos, check)
    for label in args.imus:
        topics.append((f'/arm/imu/mount_{label:02d}', Imu, best_effort,
                       lambda t, m, e, s, label=label: check_imu(t, m, label, e, s)))
    topics.append(('/arm/pressure/command', PressureCommand, reliable, check_pressures))
    topics.append(('/arm/pressure/current', PressureCommand, best_effort, check_pressures))
    topics.append(('/mocap/tip_pose', PoseStamped, best_effort, check_pose))
    if args.ground_truth:
        topics.append(('/sim/tip_pose_true', PoseStamped, reliable, check_pose))
        topics.append(('/sim/push_wrench', WrenchStamped, reliable, check_wrench))

    participant = DomainParticipant(args.domain)
    readers = []
    for name, ty, qos, check in topics:
        topic = Topic(participant, 'rt' + name, ty)
        readers.append((name, DataReader(participant, topic, qos=qos), check))

    started = time.time()
    results = {name: {'count': 0, 'first_wall_s': None, 'messages': []} for name, _, _ in readers}
    errors = []
    print('ready', flush=True)
    last_sample = None
    while True:
        now = time.time()
        if now - started > args.timeout:
            break
        if last_sample is not None and now - last_sample > args.idle:
            break
        got = False
        for name, reader, check in readers:
            for msg in reader.take(N=256):
                got = True
                if isinstance(msg, InvalidSample):
                    continue  # the writer went away (unregister/dispose), not data
                entry = results[name]
                entry['count'] += 1
                if entry['first_wall_s'] is None:
                    entry['first_wall_s'] = now
                sim_s = (stamp_ns(msg.header) - SIM_EPOCH_NS) * 1e-9
                check(name, msg, errors, sim_s)
                entry['messages'].append(plain(msg))
        if got:
            last_sample = time.time()
        else:
            time.sleep(0.002)

    if all(r['count'] == 0 for r in results.values()):
        errors.append(f'nothing arrived in {args.timeout} s')
    with open(args.out, 'w') as f:
        json.dump({'started_wall_s': started, 'topics': results, 'errors': errors[:50]}, f,
                  allow_nan=False)
    for name, r in results.items():
        print(f'{name:<28} {r["count"]:>6}', flush=True)
    for e in errors[:20]:
        print('error:', e, file=sys.stderr)
    return 1 if errors else 0


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    sub = parser.add_subparsers(dest='command', required=True)
    p = sub.add_parser('listen')
    p.add_argument('out')
    p.add_argument('--domain', type=int, required=True)
    p.add_argument('--imus', type=lambda s: [int(v) for v in s.split(',') if v], required=True)
    p.add_argument('--ground-truth', action='store_true')
    p.add_argument('--timeout', type=float, default=30.0)
    p.add_argument('--idle', type=float, default=1.5)
    args = parser.parse_args()
    sys.exit(listen(args))


if __name__ == '__main__':
    main()

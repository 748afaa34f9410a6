#!/usr/bin/env python3
"""A Cyclone DDS peer reading `denkf run`'s outputs, standing in for an rclpy tool.

  node_peer.py listen OUT.json --domain D [--node /denkf] [--timeout S] [--idle S] [--trim S]
                     [--clock]
      Subscribes (reliable, as rclpy's default QoS) to <node>/pose, <node>/ensemble,
      <node>/virtual_force, /tf and /diagnostics: DDS topics rt/<name>, type names
      <pkg>::msg::dds_::<Type>_, final (XCDR1) types. Prints "ready" once its readers exist, then
      takes samples until none arrived on the pose topic for --idle seconds after the first, or
      --timeout seconds in all. Checks each sample: finite values, frame `base`, unit
      quaternion, 6x6 pose covariance and SxS ensemble covariance symmetric and positive
      semi-definite (numpy eigvalsh >= -1e-9), ensemble sizes consistent. Writes OUT.json:
      {"topics": {topic: {"count", "rate_arrival_hz", "rate_stamp_hz", "steady_count"}},
       "used_observation": n, "ensemble_count": n, "min_eig_pose", "min_eig_ensemble",
       "max_asym_pose", "max_asym_ensemble", "diagnostics": {"count", "last": {key: value},
       "level", "name"}, "series": [{"t": arrival s, "status": {name: [level, message]}}]},
       "errors": [...]}.
      The rates are over the steady part: samples arrived more than --trim seconds after the
      topic's first and before its last. Exits 1 if a check failed or no pose arrived.
      --clock also reads /clock (rosgraph_msgs/Clock, reliable) as a node on sim time would and
      adds {"clock": {"count", "first_ns", "last_ns", "backwards", "speed"}} (speed: bag time
      over wall time between the first and last tick); a clock that goes back, or a pose
      stamped outside the clock's span, is an error.

  node_peer.py services OUT.json --domain D [--node /denkf] [--timeout S]
      Calls the node's ~/set_pose and ~/reset services the way an rmw_cyclonedds client does
      (rq/<node>/<srv>Request and rr/<node>/<srv>Reply, std_srvs::srv::dds_::Trigger_Request_
      etc., the 16-byte client id + sequence number header, replies matched on both), and
      publishes on the ~/set_pose topic, while reading <node>/pose, <node>/ensemble and
      <node>/virtual_force. Prints "ready", waits for 30 poses, then: set_pose (service) to
      P1, set_pose (topic) to P2, set_pose in frame `map` (must be refused), reset, then the
      parameter services as `ros2 param` calls them (list, get, get types, describe, set and
      set atomically, get again: "parameters" in OUT.json). After each
      accepted call it finds the first estimate stamped after the call that is an
      initialisation (used_observation with a zero residual: the ensemble was drawn, not
      stepped) among the next three, and reports its pose. Writes OUT.json: {"calls": {name:
      {"reply": {"success", "message"}, "estimates_before_init", "position", "distance_m",
      "cov_diag"}}, "poses": n, "errors": [...]}. Exits 1 on an error.

  node_peer.py play BAG --domain D [--duration S] [--speed F]
      Plays BAG's IMU (/arm/imu/*) and pressure-command topics onto DDS as `ros2 bag play`
      would, with Cyclone DDS: each message's CDR bytes from the bag (read with the mcap
      package) deserialised into the type built from the .msg files and written when its log
      time comes (divided by --speed), the IMUs best effort, the command reliable. Stops after
      --duration seconds of bag time. Prints "sent N".

  node_peer.py bad --domain D [--duration S]
      Publishes bad inputs for --duration seconds at 20 Hz, as a faulty driver would:
      /arm/imu/mount_01 (best effort) alternating NaN values and zero stamps, and
      /arm/pressure/command (reliable) with 3 pressures instead of 40. Prints "sent N".

  node_peer.py mismatched --domain D [--duration S]
      Publishes for --duration seconds at 20 Hz what the node cannot take: /arm/imu/mount_01
      with another type (geometry_msgs/Vector3) and /arm/pressure/command best effort where
      the node's reader is reliable (incompatible QoS). DDS matches neither. Prints "sent N".
"""
import argparse
import json
import math
import os
import sys
import time

import numpy as np
from cyclonedds.domain import DomainParticipant
from cyclonedds.internal import InvalidSample
from cyclonedds.qos import Policy, Qos
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration
from ros_types import (
    Clock,
    DescribeParametersRequest,
    DescribeParametersResponse,
    GetParametersRequest,
    GetParametersResponse,
    GetParameterTypesRequest,
    GetParameterTypesResponse,
    ListParametersRequest,
    ListParametersResponse,
    Parameter,
    ParameterValue,
    SetParametersAtomicallyRequest,
    SetParametersAtomicallyResponse,
    SetParametersRequest,
    SetParametersResponse,
    DiagnosticArray,
    Point,
    Pose,
    PoseWithCovariance,
    SetPoseRequest,
    SetPoseResponse,
    TriggerRequest,
    TriggerResponse,
    EnsembleState,
    Header,
    Imu,
    PoseWithCovarianceStamped,
    PressureCommand,
    Quaternion,
    TFMessage,
    Time,
    Vector3,
    VirtualForce,
)


def stamp_ns(header):
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def finite(values):
    return all(math.isfinite(v) for v in values)


class Checks:
    def __init__(self):
        self.errors = []
        self.min_eig = {'pose': math.inf, 'ensemble': math.inf}
        self.max_asym = {'pose': 0.0, 'ensemble': 0.0}
        self.used_observation = 0
        self.ensemble_count = 0
        self.diag_last = None
        self.diag_series = []

    def error(self, text):
        if len(self.errors) < 200:
            self.errors.append(text)

    def matrix(self, kind, values, n, where):
        c = np.asarray(values, dtype=float)
        if c.size != n * n:
            self.error(f'{where}: {c.size} covariance values, expected {n}x{n}')
            return
        if not np.all(np.isfinite(c)):
            self.error(f'{where}: non-finite covariance')
            return
        c = c.reshape(n, n)
        asym = float(np.max(np.abs(c - c.T))) if n else 0.0
        scale = max(1.0, float(np.max(np.abs(c)))) if n else 1.0
        self.max_asym[kind] = max(self.max_asym[kind], asym)
        if asym > 1e-12 * scale:
            self.error(f'{where}: covariance not symmetric (max |C - C^T| = {asym:.3g})')
        eig = float(np.min(np.linalg.eigvalsh(c))) if n else 0.0
        self.min_eig[kind] = min(self.min_eig[kind], eig)
        if eig < -1e-9:
            self.error(f'{where}: covariance not PSD (min eigenvalue {eig:.3g})')

    def header(self, where, msg, frame='base'):
        if msg.header.frame_id != frame:
            self.error(f'{where}: frame_id {msg.header.frame_id!r}, expected {frame!r}')

    def pose(self, msg):
        where = f'pose at {stamp_ns(msg.header)}'
        self.header(where, msg)
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        if not finite([p.x, p.y, p.z, q.x, q.y, q.z, q.w]):
            self.error(f'{where}: non-finite pose')
            return
        qn = math.sqrt(q.x**2 + q.y**2 + q.z**2 + q.w**2)
        if abs(qn - 1.0) > 1e-6:
            self.error(f'{where}: quaternion norm {qn}')
        self.matrix('pose', list(msg.pose.covariance), 6, where)

    def ensemble(self, msg):
        where = f'ensemble at {stamp_ns(msg.header)}'
        self.header(where, msg)
        self.ensemble_count += 1
        if msg.used_observation:
            self.used_observation += 1
        s, e = msg.state_dim, msg.ensemble_size
        if len(msg.mean) != s or len(msg.members) != s * e:
            self.error(f'{where}: {len(msg.mean)} mean / {len(msg.members)} member values for S={s}, E={e}')
        if not finite(list(msg.mean)) or not finite(list(msg.members)):
            self.error(f'{where}: non-finite mean or members')
        self.matrix('ensemble', list(msg.covariance), s, where)

    def virtual_force(self, msg):
        where = f'virtual_force at {stamp_ns(msg.header)}'
        self.header(where, msg)
        if not finite([msg.delta, msg.p, msg.position_scale]) and not math.isinf(msg.p):
            self.error(f'{where}: non-finite delta')
        if not msg.delta >= 0.0:
            self.error(f'{where}: delta {msg.delta} < 0')

    def tf(self, msg):
        for t in msg.transforms:
            self.header('tf', t)
            if t.child_frame_id != 'tip':
                self.error(f'tf: child_frame_id {t.child_frame_id!r}, expected tip')

    def diagnostics(self, msg):
        if not msg.status:
            self.error('diagnostics: no status')
            return
        self.diag_series.append({'t': time.time(),
                                 'status': {st.name: [int(st.level), st.message]
                                            for st in msg.status}})
        s = msg.status[0]
        self.diag_last = {'level': int(s.level), 'name': s.name, 'message': s.message,
                          'values': {kv.key: kv.value for kv in s.values}}


def steady_rate(times, trim):
    """(samples per second in the window from `trim` s after the first sample to `trim` s before
    the last, count in it): a fixed window, so a late or bunched sample moves it by one count."""
    if len(times) < 2:
        return 0.0, 0
    lo, hi = times[0] + trim, times[-1] - trim
    mid = [t for t in times if lo <= t < hi]
    if hi <= lo:
        return 0.0, len(mid)
    return len(mid) / (hi - lo), len(mid)


def listen(args):
    reliable = Qos(Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)),
                   Policy.History.KeepLast(64))
    checks = Checks()
    node = args.node.rstrip('/')
    topics = [
        (f'{node}/pose', PoseWithCovarianceStamped, checks.pose, True),
        (f'{node}/ensemble', EnsembleState, checks.ensemble, True),
        (f'{node}/virtual_force', VirtualForce, checks.virtual_force, True),
        ('/tf', TFMessage, checks.tf, False),
        ('/diagnostics', DiagnosticArray, checks.diagnostics, True),
    ]
    participant = DomainParticipant(args.domain)
    readers = []
    for name, ty, check, stamped in topics:
        topic = Topic(participant, 'rt' + name, ty)
        readers.append((name, DataReader(participant, topic, qos=reliable), check, stamped))
    clock_reader = None
    clock_ticks = []  # (arrival wall s, clock ns)
    if args.clock:
        clock_reader = DataReader(participant, Topic(participant, 'rt/clock', Clock), qos=reliable)

    started = time.time()
    arrivals = {name: [] for name, *_ in readers}
    stamps = {name: [] for name, *_ in readers}
    print('ready', flush=True)
    pose_topic = f'{node}/pose'
    while True:
        now = time.time()
        if now - started > args.timeout:
            break
        last = arrivals[pose_topic][-1] if arrivals[pose_topic] else None
        if last is not None and now - last > args.idle:
            break
        got = False
        if clock_reader is not None:
            for msg in clock_reader.take(N=256):
                if not isinstance(msg, InvalidSample):
                    got = True
                    clock_ticks.append((time.time(), msg.clock.sec * 1_000_000_000 + msg.clock.nanosec))
        for name, reader, check, stamped in readers:
            for msg in reader.take(N=256):
                if isinstance(msg, InvalidSample):
                    continue
                got = True
                arrivals[name].append(time.time())
                if stamped:
                    stamps[name].append(stamp_ns(msg.header) * 1e-9)
                try:
                    check(msg)
                except Exception as e:  # a check's own failure is a finding, not a crash
                    checks.error(f'{name}: check failed: {e!r}')
        if not got:
            time.sleep(0.002)

    report = {'topics': {}, 'errors': checks.errors, 'used_observation': checks.used_observation,
              'ensemble_count': checks.ensemble_count}
    for name in arrivals:
        rate_a, steady = steady_rate(arrivals[name], args.trim)
        rate_s, _ = steady_rate(sorted(stamps[name]), args.trim) if stamps[name] else (0.0, 0)
        report['topics'][name] = {'count': len(arrivals[name]), 'rate_arrival_hz': rate_a,
                                  'rate_stamp_hz': rate_s, 'steady_count': steady}
    # Delivery delay: peer arrival minus the header stamp (the scheduled tick time, on the same
    # machine's clock): tick compute + publish + DDS delivery + this peer's polling (2 ms).
    pose_stamps = stamps[pose_topic]
    if pose_stamps:
        delay = np.array(arrivals[pose_topic]) - np.array(pose_stamps)
        report['pose_delay_ms'] = {'p50': float(np.percentile(delay, 50) * 1e3),
                                   'p95': float(np.percentile(delay, 95) * 1e3),
                                   'max': float(np.max(delay) * 1e3),
                                   'series': [round(float(d) * 1e3, 2) for d in delay]}
    for kind in ('pose', 'ensemble'):
        report[f'min_eig_{kind}'] = None if math.isinf(checks.min_eig[kind]) else checks.min_eig[kind]
        report[f'max_asym_{kind}'] = checks.max_asym[kind]
    report['diagnostics'] = {'count': len(arrivals['/diagnostics']), 'last': checks.diag_last,
                             'series': checks.diag_series}
    if args.clock:
        report['clock'] = clock_report(clock_ticks, stamps[pose_topic], checks)
    if not arrivals[pose_topic]:
        checks.error(f'no pose arrived in {args.timeout} s')
    with open(args.out, 'w') as f:
        json.dump(report, f, allow_nan=False, indent=1)
    for name, r in report['topics'].items():
        print(f'{name:<24} {r["count"]:>6}  steady {r["rate_arrival_hz"]:.2f} Hz (arrival), '
              f'{r["rate_stamp_hz"]:.2f} Hz (stamps)', flush=True)
    for e in checks.errors[:20]:
        print('error:', e, file=sys.stderr)
    return 1 if checks.errors else 0


def clock_report(ticks, pose_stamps_s, checks):
    """The /clock figures; a clock going back or a pose outside its span is an error."""
    if not ticks:
        checks.error('no /clock arrived')
        return {'count': 0}
    values = [ns for _, ns in ticks]
    backwards = sum(1 for a, b in zip(values, values[1:]) if b < a)
    if backwards:
        checks.error(f'/clock went back {backwards} times')
    first, last = values[0], values[-1]
    outside = [s for s in pose_stamps_s if not first * 1e-9 - 1e-6 <= s <= last * 1e-9 + 1e-6]
    if outside:
        checks.error(f'{len(outside)} poses stamped outside the /clock span, e.g. {outside[0]:.9f}')
    wall = ticks[-1][0] - ticks[0][0]
    return {'count': len(ticks), 'first_ns': first, 'last_ns': last, 'backwards': backwards,
            'speed': (last - first) * 1e-9 / wall if wall > 0 else None}


class ServiceClient:
    """A service client as rmw_cyclonedds makes one: a request writer and a reply reader."""

    def __init__(self, participant, service, request_type, response_type):
        qos = Qos(Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)),
                  Policy.History.KeepLast(10))
        self.service = service
        self.request_type = request_type
        self.writer = DataWriter(participant, Topic(participant, f'rq{service}Request', request_type),
                                 qos=qos)
        self.reader = DataReader(participant, Topic(participant, f'rr{service}Reply', response_type),
                                 qos=qos)
        self.client_id = int.from_bytes(os.urandom(8), 'little')
        self.sequence = 0

    def ready(self):
        return bool(self.writer.get_matched_subscriptions()) and bool(self.reader.get_matched_publications())

    def call(self, timeout, **fields):
        self.sequence += 1
        self.writer.write(self.request_type(client_id=self.client_id, sequence=self.sequence, **fields))
        deadline = time.time() + timeout
        while time.time() < deadline:
            for reply in self.reader.take(N=16):
                if isinstance(reply, InvalidSample):
                    continue
                if reply.client_id == self.client_id and reply.sequence == self.sequence:
                    return reply
            time.sleep(0.001)
        return None


def pose_message(frame, position, quaternion, variances):
    cov = [0.0] * 36
    for i, v in enumerate(variances):
        cov[i * 7] = v
    now = time.time_ns()
    return PoseWithCovarianceStamped(
        Header(Time(sec=now // 10**9, nanosec=now % 10**9), frame),
        PoseWithCovariance(Pose(Point(*position), Quaternion(*quaternion)), cov))


PARAMETER_SERVICES = [
    ('list_parameters', ListParametersRequest, ListParametersResponse),
    ('get_parameters', GetParametersRequest, GetParametersResponse),
    ('get_parameter_types', GetParameterTypesRequest, GetParameterTypesResponse),
    ('describe_parameters', DescribeParametersRequest, DescribeParametersResponse),
    ('set_parameters', SetParametersRequest, SetParametersResponse),
    ('set_parameters_atomically', SetParametersAtomicallyRequest, SetParametersAtomicallyResponse),
]


def parameter_calls(clients, timeout, errors):
    """`ros2 param list / get / describe / set` as an rmw_cyclonedds client makes them."""
    started = time.time()
    while not all(c.ready() for c in clients.values()):
        if time.time() - started > timeout:
            errors.append('parameter services: not matched: '
                          + ', '.join(n for n, c in clients.items() if not c.ready()))
            return None
        time.sleep(0.05)
    out = {}

    def call(name, **fields):
        reply = clients[name].call(5.0, **fields)
        if reply is None:
            errors.append(f'{name}: no reply in 5 s')
        return reply

    def value(v):
        return {1: v.bool_value, 2: v.integer_value, 3: v.double_value, 4: v.string_value,
                9: list(v.string_array_value)}.get(v.type)

    r = call('list_parameters')
    out['names'] = None if r is None else list(r.result.names)
    out['prefixes'] = None if r is None else list(r.result.prefixes)
    r = call('list_parameters', prefixes=['sync'], depth=0)
    out['names_under_sync'] = None if r is None else list(r.result.names)
    r = call('get_parameters', names=['schedule.rate_hz', 'inputs.imu_topics', 'no_such_parameter'])
    out['values'] = None if r is None else [value(v) for v in r.values]
    out['value_types'] = None if r is None else [int(v.type) for v in r.values]
    r = call('get_parameter_types', names=['schedule.rate_hz', 'sync.queue_size', 'use_sim_time'])
    out['types'] = None if r is None else list(r.types)
    r = call('describe_parameters', names=['schedule.rate_hz'])
    out['descriptors'] = None if r is None else [
        {'name': d.name, 'type': int(d.type), 'read_only': bool(d.read_only),
         'description': d.description} for d in r.descriptors]
    ten = Parameter(name='schedule.rate_hz', value=ParameterValue(type=3, double_value=10.0))
    r = call('set_parameters', parameters=[ten])
    out['set'] = None if r is None else [{'successful': bool(x.successful), 'reason': x.reason}
                                         for x in r.results]
    r = call('set_parameters_atomically', parameters=[ten])
    out['set_atomically'] = None if r is None else {'successful': bool(r.result.successful),
                                                    'reason': r.result.reason}
    r = call('get_parameters', names=['schedule.rate_hz'])
    out['rate_hz_after_set'] = None if r is None else r.values[0].double_value
    return out


def services(args):
    participant = DomainParticipant(args.domain)
    reliable = Qos(Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)),
                   Policy.History.KeepLast(64))
    node = args.node.rstrip('/')
    readers = {name: DataReader(participant, Topic(participant, f'rt{node}/{name}', ty), qos=reliable)
               for name, ty in [('pose', PoseWithCovarianceStamped), ('ensemble', EnsembleState),
                                ('virtual_force', VirtualForce)]}
    set_pose_topic = DataWriter(participant, Topic(participant, f'rt{node}/set_pose', PoseWithCovarianceStamped),
                                qos=Qos(Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)),
                                        Policy.History.KeepLast(10)))
    reset = ServiceClient(participant, f'{node}/reset', TriggerRequest, TriggerResponse)
    params = {name: ServiceClient(participant, f'{node}/{name}', request, response)
              for name, request, response in PARAMETER_SERVICES}
    set_pose = ServiceClient(participant, f'{node}/set_pose', SetPoseRequest, SetPoseResponse)
    errors = []
    # stamp -> {'pose': msg, 'ensemble': msg, 'virtual_force': msg}
    estimates = {}
    started = time.time()
    print('ready', flush=True)

    def collect(seconds):
        end = time.time() + seconds
        while time.time() < end:
            got = False
            for name, reader in readers.items():
                for msg in reader.take(N=256):
                    if isinstance(msg, InvalidSample):
                        continue
                    got = True
                    estimates.setdefault(stamp_ns(msg.header), {})[name] = msg
            if not got:
                time.sleep(0.002)

    def poses():
        return sum(1 for e in estimates.values() if 'pose' in e)

    while poses() < 30 and time.time() - started < args.timeout:
        collect(0.05)
    if poses() < 30:
        errors.append(f'only {poses()} poses in {args.timeout} s')
    while not (reset.ready() and set_pose.ready() and set_pose_topic.get_matched_subscriptions()):
        if time.time() - started > args.timeout:
            errors.append('the services or the set_pose topic did not match')
            break
        collect(0.05)

    def first_initialisation(after_ns):
        """The first estimate stamped after `after_ns` that was drawn (not stepped), and how many
        complete estimates came before it."""
        before = 0
        for stamp in sorted(t for t in estimates if t > after_ns):
            e = estimates[stamp]
            if len(e) < 3:
                continue
            drawn = e['ensemble'].used_observation and all(r == 0.0 for r in e['virtual_force'].residual)
            if drawn:
                return stamp, e, before
            before += 1
        return None, None, before

    calls = {}

    def check_call(name, reply, called_ns, target, tolerance_m=0.005):
        entry = {'reply': None if reply is None else {'success': bool(reply.success), 'message': reply.message}}
        calls[name] = entry
        if reply is not None and not reply.success:
            errors.append(f'{name}: refused: {reply.message}')
            return
        collect(0.5)
        stamp, e, before = first_initialisation(called_ns)
        entry['estimates_before_init'] = before
        if e is None:
            errors.append(f'{name}: no drawn ensemble after the call')
            return
        if before > 1:
            errors.append(f'{name}: {before} stepped estimates before the drawn one')
        p = e['pose'].pose.pose.position
        position = [p.x, p.y, p.z]
        entry['position'] = position
        entry['stamp_delay_ms'] = (stamp - called_ns) * 1e-6
        entry['cov_diag'] = [e['pose'].pose.covariance[i * 7] for i in range(6)]
        if target is not None:
            d = math.dist(position, target)
            entry['distance_m'] = d
            if d > tolerance_m:
                errors.append(f'{name}: the pose after the call is {d * 1e3:.1f} mm from the pose set')

    # 1. set_pose (service) to P1, 1 mm / 0.01 rad spread.
    p1 = [0.6, 0.6, -0.3]
    h = 0.2
    q1 = [math.sin(h / 2), 0.0, 0.0, math.cos(h / 2)]
    called = time.time_ns()
    reply = set_pose.call(5.0, pose=pose_message('base', p1, q1, [1e-6] * 3 + [1e-4] * 3))
    if reply is None:
        errors.append('set_pose: no reply in 5 s')
    check_call('set_pose', reply, called, p1)
    c = calls['set_pose'].get('cov_diag')
    if c and not 0.2e-6 < c[0] < 5e-6:
        errors.append(f'set_pose: position variance {c[0]:.3g} after the call, asked 1e-6')
    e = estimates.get(first_initialisation(called)[0]) if c else None
    if e:
        o = e['pose'].pose.pose.orientation
        dot = abs(o.x * q1[0] + o.y * q1[1] + o.z * q1[2] + o.w * q1[3])
        calls['set_pose']['orientation_error_rad'] = 2 * math.acos(min(1.0, dot))
        if calls['set_pose']['orientation_error_rad'] > 0.02:
            errors.append(f'set_pose: orientation {calls["set_pose"]["orientation_error_rad"]:.3f} rad off')
    collect(0.3)

    # 2. The ~/set_pose topic, variances not given: the configured spread.
    p2 = [-0.5, 0.4, -0.2]
    called = time.time_ns()
    set_pose_topic.write(pose_message('', p2, [0.0, 0.0, 0.0, 1.0], [0.0] * 6))
    check_call('set_pose_topic', None, called, p2, tolerance_m=0.01)
    collect(0.3)

    # 3. A pose in another frame: refused, nothing changes.
    reply = set_pose.call(5.0, pose=pose_message('map', p1, q1, [0.0] * 6))
    calls['set_pose_bad_frame'] = {'reply': None if reply is None else
                                   {'success': bool(reply.success), 'message': reply.message}}
    if reply is None or reply.success or 'frame' not in reply.message:
        errors.append(f'set_pose in frame map: {calls["set_pose_bad_frame"]}')

    # 4. reset: the next set re-initialises from the sensors, far from the poses set.
    collect(0.3)
    called = time.time_ns()
    reply = reset.call(5.0)
    if reply is None:
        errors.append('reset: no reply in 5 s')
    check_call('reset', reply, called, None)
    r = calls['reset'].get('position')
    if r is not None:
        far = min(math.dist(r, p1), math.dist(r, p2))
        calls['reset']['distance_to_poses_set_m'] = far
        if far < 0.2:
            errors.append(f'reset: the re-initialised pose is {far:.3f} m from a pose set')
    collect(0.5)
    report = {'calls': calls, 'poses': poses(), 'errors': errors,
              'parameters': parameter_calls(params, args.timeout, errors)}
    with open(args.out, 'w') as f:
        json.dump(report, f, indent=1)
    print(json.dumps(calls), flush=True)
    for e in errors:
        print('error:', e, file=sys.stderr)
    return 1 if errors else 0


def play(args):
    import ros_types
    from mcap.reader import make_reader
    best_effort = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(5))
    reliable = Qos(Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)),
                   Policy.History.KeepLast(10))
    participant = DomainParticipant(args.domain)
    writers = {}
    sent = 0
    with open(args.bag, 'rb') as f:
        reader = make_reader(f)
        channels = reader.get_summary().channels
        schemas = reader.get_summary().schemas
        for channel in channels.values():
            topic = channel.topic
            if not (topic.startswith('/arm/imu/') or topic == '/arm/pressure/command'):
                continue
            ty = getattr(ros_types, schemas[channel.schema_id].name.rsplit('/', 1)[1])
            qos = best_effort if topic.startswith('/arm/imu/') else reliable
            writers[channel.id] = (ty, DataWriter(participant, Topic(participant, 'rt' + topic, ty), qos=qos))
        time.sleep(1.0)  # discovery
        start, first = time.monotonic(), None
        for _, channel, message in reader.iter_messages(log_time_order=True):
            if channel.id not in writers:
                continue
            first = message.log_time if first is None else first
            bag_s = (message.log_time - first) * 1e-9
            if bag_s > args.duration:
                break
            delay = start + bag_s / args.speed - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            ty, writer = writers[channel.id]
            writer.write(ty.deserialize(message.data))
            sent += 1
    time.sleep(0.5)
    print(f'sent {sent}', flush=True)
    return 0


def bad(args):
    participant = DomainParticipant(args.domain)
    best_effort = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(5))
    reliable = Qos(Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)),
                   Policy.History.KeepLast(10))
    imu_w = DataWriter(participant, Topic(participant, 'rt/arm/imu/mount_01', Imu), qos=best_effort)
    cmd_w = DataWriter(participant, Topic(participant, 'rt/arm/pressure/command', PressureCommand),
                       qos=reliable)
    zero9 = [0.0] * 9
    start = time.time()
    n = 0
    while time.time() - start < args.duration:
        now_ns = time.time_ns() + 1
        stamp = Time(sec=now_ns // 10**9, nanosec=now_ns % 10**9)
        nan = float('nan')
        if n % 2 == 0:
            imu = Imu(Header(stamp, 'imu_mount_01'), Quaternion(0, 0, 0, 1), zero9,
                      Vector3(nan, 0, 0), zero9, Vector3(0, 0, nan), zero9)
        else:
            imu = Imu(Header(Time(sec=0, nanosec=0), 'imu_mount_01'), Quaternion(0, 0, 0, 1), zero9,
                      Vector3(0, 0, 0), zero9, Vector3(0, 0, 9.8), zero9)
        imu_w.write(imu)
        cmd_w.write(PressureCommand(Header(stamp, 'base'), [1.0, 2.0, 3.0]))
        n += 1
        time.sleep(0.05)
    time.sleep(0.3)
    print(f'sent {n}', flush=True)
    return 0


def mismatched(args):
    participant = DomainParticipant(args.domain)
    best_effort = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(5))
    wrong_type = DataWriter(participant, Topic(participant, 'rt/arm/imu/mount_01', Vector3),
                            qos=best_effort)
    weak_cmd = DataWriter(participant,
                          Topic(participant, 'rt/arm/pressure/command', PressureCommand),
                          qos=best_effort)
    start = time.time()
    n = 0
    while time.time() - start < args.duration:
        now_ns = time.time_ns()
        stamp = Time(sec=now_ns // 10**9, nanosec=now_ns % 10**9)
        wrong_type.write(Vector3(1.0, 2.0, 3.0))
        weak_cmd.write(PressureCommand(Header(stamp, 'base'), [1.0] * 40))
        n += 1
        time.sleep(0.05)
    print(f'sent {n}', flush=True)
    return 0


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    sub = parser.add_subparsers(dest='command', required=True)
    p = sub.add_parser('listen')
    p.add_argument('out')
    p.add_argument('--domain', type=int, required=True)
    p.add_argument('--node', default='/denkf')
    p.add_argument('--timeout', type=float, default=30.0)
    p.add_argument('--idle', type=float, default=1.0)
    p.add_argument('--trim', type=float, default=1.0)
    p.add_argument('--clock', action='store_true')
    y = sub.add_parser('play')
    y.add_argument('bag')
    y.add_argument('--domain', type=int, required=True)
    y.add_argument('--duration', type=float, default=10.0)
    y.add_argument('--speed', type=float, default=1.0)
    b = sub.add_parser('bad')
    b.add_argument('--domain', type=int, required=True)
    b.add_argument('--duration', type=float, default=3.0)
    w = sub.add_parser('mismatched')
    w.add_argument('--domain', type=int, required=True)
    w.add_argument('--duration', type=float, default=3.0)
    v = sub.add_parser('services')
    v.add_argument('out')
    v.add_argument('--domain', type=int, required=True)
    v.add_argument('--node', default='/denkf')
    v.add_argument('--timeout', type=float, default=30.0)
    args = parser.parse_args()
    commands = {'listen': listen, 'play': play, 'bad': bad, 'mismatched': mismatched, 'services': services}
    sys.exit(commands[args.command](args))


if __name__ == '__main__':
    main()

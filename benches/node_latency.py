#!/usr/bin/env python3
"""Latency of `denkf run` from a published IMU set to the pose received by a DDS peer.

  .venv/bin/python benches/node_latency.py [--sets 10000] [--rate 100] [--echo-sets 2000]
                                           [--modes set,timer] [--realtime PRIO]
                                           [--out out/bench/node_latency.json]

Every DDS participant here runs inside scripts/loopback-netns (a network namespace with
only loopback): started outside one, the script re-runs itself there. It needs the release build
(`cargo build --release`) and the project's Python (.venv, cyclonedds).

One run, three phases, one after the other (so they do not share the 2 cores):
  1. echo: the sets go to a trivial Cyclone DDS echo (this script, `echo`): it subscribes as the
     node does (5 sensor_msgs/Imu best effort, the PressureCommand reliable) and, once the six
     messages of a stamp are in, publishes one PoseWithCovarianceStamped with that stamp. Peer ->
     echo -> peer with the node's message shapes, nothing computed: the DDS floor.
  2. set: `denkf run` with the test models (models/test-paper-sized), E = 32, 1 ONNX thread, the
     `exact` policy (a set's six messages share their stamp) and `step_on: set`: the node steps
     as soon as the set's last message is in and stamps the outputs with that arrival time.
  3. timer: the same with `step_on: timer` (for information: a set waits for the next tick).
Each phase: the peer's publisher sends `--sets` sets (5 Imu + 1 PressureCommand, all stamped
with the set's start time) at `--rate` Hz after 200 warm-up sets; a receiver process (this
script, `receive`) takes the poses as they come (a WaitSet, no polling) and notes their arrival.

Latency = pose arrival at the receiver - the end of the set's last write, both on this machine's
wall clock. Matching a pose to its set:
  - echo: the pose carries the set's stamp;
  - set: the poses of steps that used a set (the ensemble's used_observation; predict-only
    steps are left out) are stamped with the node's arrival time of the set's last message (the
    node's clock is the wall clock read at start-up plus the monotonic clock), which lies between
    that set's start and the next set's start (10 ms apart at 100 Hz) unless delivery took
    longer than a period: the set is the last one that started before the stamp. A set claimed
    twice counts as an anomaly (a delivery later than a period), and one never claimed as lost.
    When the node's summary gives the sets it completed (and no pose was dropped on the way
    back), the poses are matched by order instead, from the last one back, the few lost sets
    placed where they fit best (see align); exact when none was lost;
  - timer: the pose stamped T (the tick time) answers the sets whose last write ended at or before
    T and after the previous tick. A set whose last message is still in flight at T is in fact
    used by the next tick: those few are counted one period short.
The node's own step time (the `tick` call: filter step and message building) comes from its
/diagnostics (mean and max per 1 s window).

--realtime PRIO runs every process of the benchmark (the node, the echo, the peer's publisher
and receiver) with the SCHED_FIFO policy at that priority, as an estimator is deployed on a
robot: other jobs on the machine then no longer delay them. Without it they run as ordinary
processes among whatever else the machine does; the load average is reported per phase.
"""
import argparse
import bisect
import gc
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / 'tests' / 'interop'))

DOMAIN = 90
IMU_TOPICS = ['/arm/imu/mount_01', '/arm/imu/mount_05', '/arm/imu/mount_09',
              '/arm/imu/mount_14', '/arm/imu/mount_18']
PRESSURE_TOPIC = '/arm/pressure/command'
WARMUP = 200


def in_loopback_netns():
    with open('/proc/self/net/dev') as f:
        names = [line.split(':')[0].strip() for line in f.readlines()[2:]]
    return names == ['lo']


def percentiles(values):
    import numpy as np
    a = np.asarray(values, dtype=float)
    if a.size == 0:
        return None
    return {'n': int(a.size), 'mean': float(a.mean()), 'p50': float(np.percentile(a, 50)),
            'p90': float(np.percentile(a, 90)), 'p99': float(np.percentile(a, 99)),
            'max': float(a.max())}


# --- the DDS roles (run in their own processes) -----------------------------------------------

def qos_profiles():
    from cyclonedds.qos import Policy, Qos
    from cyclonedds.util import duration
    best_effort = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(5))
    reliable = Qos(Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)),
                   Policy.History.KeepLast(10))
    deep = Qos(Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)),
               Policy.History.KeepLast(256))
    return best_effort, reliable, deep


def role_receive(args):
    """Takes poses (and diagnostics) until SIGTERM; writes [stamp_ns, arrival_ns] pairs."""
    from cyclonedds.core import InstanceState, ReadCondition, SampleState, ViewState, WaitSet
    from cyclonedds.domain import DomainParticipant
    from cyclonedds.internal import InvalidSample
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic
    from cyclonedds.util import duration
    from ros_types import DiagnosticArray, EnsembleState, PoseWithCovarianceStamped

    gc.disable()
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    _, _, deep = qos_profiles()
    dp = DomainParticipant(args.domain)
    poses = DataReader(dp, Topic(dp, 'rt' + args.pose_topic, PoseWithCovarianceStamped), qos=deep)
    diags = DataReader(dp, Topic(dp, 'rt/diagnostics', DiagnosticArray), qos=deep)
    ensembles = None
    if args.pose_topic.endswith('/pose') and args.pose_topic != '/echo/pose':
        ensemble_topic = args.pose_topic[:-len('pose')] + 'ensemble'
        ensembles = DataReader(dp, Topic(dp, 'rt' + ensemble_topic, EnsembleState), qos=deep)
    ws = WaitSet(dp)
    mask = SampleState.Any | ViewState.Any | InstanceState.Any
    ws.attach(ReadCondition(poses, mask))
    ws.attach(ReadCondition(diags, mask))
    got = []
    observed = []
    windows = []
    print('ready', flush=True)
    while not stop:
        ws.wait(duration(milliseconds=50))
        now = time.time_ns()
        for m in poses.take(N=64):
            if not isinstance(m, InvalidSample):
                got.append([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, now])
        if ensembles is not None:
            for m in ensembles.take(N=64):
                if not isinstance(m, InvalidSample) and m.used_observation:
                    observed.append(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec)
        for d in diags.take(N=16):
            if isinstance(d, InvalidSample) or not d.status:
                continue
            values = {kv.key: kv.value for kv in d.status[0].values}
            windows.append({k: values.get(k) for k in (
                'step_latency_mean_ms', 'step_latency_max_ms', 'step_latency_total_mean_ms',
                'output_rate_hz', 'superseded_sets', 'sync_dropped', 'step_on', 'sets', 'ticks')})
    with open(args.out, 'w') as f:
        json.dump({'poses': got, 'observed': observed, 'diagnostics': windows}, f)


def role_echo(args):
    """Publishes one pose per complete set (six messages with one stamp), with that stamp."""
    from cyclonedds.core import InstanceState, ReadCondition, SampleState, ViewState, WaitSet
    from cyclonedds.domain import DomainParticipant
    from cyclonedds.internal import InvalidSample
    from cyclonedds.pub import DataWriter
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic
    from cyclonedds.util import duration
    from ros_types import (Header, Imu, Point, Pose, PoseWithCovariance,
                           PoseWithCovarianceStamped, PressureCommand, Quaternion)

    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    best_effort, reliable, _ = qos_profiles()
    dp = DomainParticipant(args.domain)
    readers = [DataReader(dp, Topic(dp, 'rt' + t, Imu), qos=best_effort) for t in IMU_TOPICS]
    readers.append(DataReader(dp, Topic(dp, 'rt' + PRESSURE_TOPIC, PressureCommand), qos=reliable))
    out = DataWriter(dp, Topic(dp, 'rt/echo/pose', PoseWithCovarianceStamped), qos=reliable)
    ws = WaitSet(dp)
    mask = SampleState.Any | ViewState.Any | InstanceState.Any
    for r in readers:
        ws.attach(ReadCondition(r, mask))
    pending = {}
    pose = PoseWithCovariance(Pose(Point(0.0, 0.0, -0.55), Quaternion(0.0, 0.0, 0.0, 1.0)), [0.0] * 36)
    print('ready', flush=True)
    while not stop:
        ws.wait(duration(milliseconds=50))
        for r in readers:
            for m in r.take(N=16):
                if isinstance(m, InvalidSample):
                    continue
                key = (m.header.stamp.sec, m.header.stamp.nanosec)
                n = pending.get(key, 0) + 1
                if n == len(readers):
                    pending.pop(key, None)
                    out.write(PoseWithCovarianceStamped(Header(m.header.stamp, 'base'), pose))
                else:
                    pending[key] = n
        if len(pending) > 1000:  # sets with a lost message never complete
            for k in sorted(pending)[:500]:
                del pending[k]


class Publisher:
    """The peer's publisher: the node's six inputs, with the QoS the simulator uses."""

    def __init__(self, domain):
        from cyclonedds.domain import DomainParticipant
        from cyclonedds.pub import DataWriter
        from cyclonedds.topic import Topic
        from ros_types import Header, Imu, PressureCommand, Quaternion, Time, Vector3
        best_effort, reliable, _ = qos_profiles()
        self.Time = Time
        self.dp = DomainParticipant(domain)
        self.imu_writers = [DataWriter(self.dp, Topic(self.dp, 'rt' + t, Imu), qos=best_effort)
                            for t in IMU_TOPICS]
        self.cmd_writer = DataWriter(self.dp, Topic(self.dp, 'rt' + PRESSURE_TOPIC, PressureCommand),
                                     qos=reliable)
        cov = [0.0] * 9
        self.imus = [Imu(Header(Time(0, 0), f'imu_mount_{n:02d}'), Quaternion(0.0, 0.0, 0.0, 1.0),
                         [-1.0] + [0.0] * 8, Vector3(0.01 * i, -0.02, 0.03), cov,
                         Vector3(0.1, -0.05 * i, 9.81), cov)
                     for i, n in enumerate([1, 5, 9, 14, 18])]
        self.cmd = PressureCommand(Header(Time(0, 0), 'base'), [150_000.0] * 40)

    def wait_matched(self, timeout):
        deadline = time.time() + timeout
        writers = self.imu_writers + [self.cmd_writer]
        while time.time() < deadline:
            if all(w.get_matched_subscriptions() for w in writers):
                return True
            time.sleep(0.05)
        return False

    def run(self, sets, rate_hz):
        """Publishes `sets` sets on a fixed schedule; returns (start stamps, ends of last write)."""
        period = 1e9 / rate_hz
        starts, ends = [], []
        gc.disable()
        t0 = time.time_ns() + 50_000_000
        for k in range(sets):
            # On the schedule, but never sooner than half a period after the previous set (no
            # catch-up burst after a stall: a set must end well before the next one starts).
            due = t0 + int(k * period)
            if ends:
                due = max(due, ends[-1] + int(period / 2))
            while True:
                left = due - time.time_ns()
                if left <= 0:
                    break
                time.sleep(min(left, 2_000_000) * 1e-9 if left > 300_000 else 0)
            stamp = time.time_ns()
            t = self.Time(sec=stamp // 10**9, nanosec=stamp % 10**9)
            for w, m in zip(self.imu_writers, self.imus):
                m.header.stamp = t
                w.write(m)
            self.cmd.header.stamp = t
            self.cmd_writer.write(self.cmd)
            ends.append(time.time_ns())
            starts.append(stamp)
        gc.enable()
        return starts, ends


# --- the orchestration -------------------------------------------------------------------------

class Child:
    def __init__(self, cmd, log_dir, name, env=None):
        self.name = name
        self.out = open(log_dir / f'{name}.out', 'w+')
        self.err = open(log_dir / f'{name}.err', 'w+')
        self.p = subprocess.Popen(cmd, stdout=self.out, stderr=self.err, stdin=subprocess.DEVNULL,
                                  cwd=ROOT, env=env)

    def text(self, which='out'):
        f = self.out if which == 'out' else self.err
        f.flush()
        return Path(f.name).read_text()

    def wait_for(self, needle, which, timeout):
        deadline = time.time() + timeout
        while time.time() < deadline:
            if needle in self.text(which):
                return
            if self.p.poll() is not None:
                break
            time.sleep(0.05)
        raise SystemExit(f'{self.name}: no {needle!r} in {timeout} s\n{self.text("out")}\n{self.text("err")}')

    def stop(self, timeout=15):
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGTERM)
        try:
            self.p.wait(timeout)
        except subprocess.TimeoutExpired:
            self.p.kill()
            self.p.wait()
        return self.p.returncode


def params_file(tmp, mode, rate_hz):
    text = (ROOT / 'launch_configs' / 'replay_test_models.yaml').read_text()
    for old, new in [('rate_hz: 30.0', f'rate_hz: {rate_hz:.1f}'),
                     ('policy: approximate', 'policy: exact'),
                     ('model_dir: models/test-paper-sized', f'model_dir: {ROOT / "models/test-paper-sized"}'),
                     ('step_on: timer', f'step_on: {mode}')]:
        assert old in text, old
        text = text.replace(old, new)
    path = tmp / f'{mode}.yaml'
    path.write_text(text)
    return path


def align(starts, ends, stamps, skips):
    """Set index of each step's stamp (ascending), when the node completed all sets but `skips`:
    steps and sets in the same order, matched from the last back, each step after its set's
    start; where the lost sets were is chosen to make the summed delays least (putting a skip
    too late charges a period to every step in between, too early breaks `start <= stamp`).
    None when no assignment fits."""
    inf = float('inf')
    m, n = len(stamps), len(starts)
    cost = [0.0] + [inf] * skips
    back = []
    for i in range(m):
        t = stamps[m - 1 - i]
        new, choice = [inf] * (skips + 1), [None] * (skips + 1)
        for j_prev in range(skips + 1):
            if cost[j_prev] == inf:
                continue
            for j in range(j_prev, skips + 1):
                k = n - 1 - i - j
                if k < 0 or starts[k] > t:
                    continue
                c = cost[j_prev] + (t - ends[k])
                if c < new[j]:
                    new[j], choice[j] = c, j_prev
        cost = new
        back.append(choice)
    j = min(range(skips + 1), key=lambda x: cost[x])
    if cost[j] == inf:
        return None
    out = [0] * m
    for i in reversed(range(m)):
        out[m - 1 - i] = n - 1 - i - j
        j = back[i][j]
    return out


def match(mode, starts, ends, poses, observed, rate_hz, node_sets=None):
    """(latencies in ms of the measured sets, sets without a pose, poses not matched, method)."""
    measured = range(WARMUP, len(starts))
    latency = {}
    anomalies = 0
    method = 'stamp'
    lost_on_the_way = None if node_sets is None else len(starts) - node_sets
    if mode == 'set' and lost_on_the_way is not None and 0 <= lost_on_the_way <= 30:
        observed = set(observed)
        steps = sorted((t, a) for t, a in poses if t in observed)
        assignment = align(starts, ends, [t for t, _ in steps], lost_on_the_way)
        if assignment is not None:
            method = 'order' if lost_on_the_way == 0 else f'order, {lost_on_the_way} sets lost'
            for k, (_, arrival) in zip(assignment, steps):
                latency[k] = (arrival - ends[k]) * 1e-6
    if latency:
        pass  # matched by order
    elif mode == 'echo':
        index = {s: k for k, s in enumerate(starts)}
        for stamp, arrival in poses:
            k = index.get(stamp)
            if k is None:
                anomalies += 1
            elif k not in latency:
                latency[k] = (arrival - ends[k]) * 1e-6
    elif mode == 'set':
        observed = set(observed)
        for stamp, arrival in poses:
            if stamp not in observed:
                continue  # a predict-only tick (no set for sensor_timeout, e.g. after the last)
            k = bisect.bisect_right(starts, stamp) - 1
            if k < 0 or k in latency:
                anomalies += 1
                continue
            latency[k] = (arrival - ends[k]) * 1e-6
    else:
        # Each tick T answers the sets that ended in (previous T, T].
        ticks = sorted(poses)
        stamps = [t for t, _ in ticks]
        for k in measured:
            i = bisect.bisect_left(stamps, ends[k])
            if i < len(ticks):
                latency[k] = (ticks[i][1] - ends[k]) * 1e-6
    values = [latency[k] for k in measured if k in latency]
    lost = sum(1 for k in measured if k not in latency)
    return values, lost, anomalies, method


def run_phase(mode, args, log_dir, tmp, env):
    from cyclonedds.domain import DomainParticipant  # noqa: F401 - fail early without cyclonedds
    received = tmp / f'{mode}.json'
    server = None
    if mode == 'echo':
        server = Child([sys.executable, __file__, 'echo', '--domain', str(DOMAIN)], log_dir, 'echo', env)
        server.wait_for('ready', 'out', 30)
        pose_topic = '/echo/pose'
        sets = args.echo_sets
    else:
        exe = ROOT / 'target' / 'release' / 'denkf'
        if not exe.exists():
            raise SystemExit(f'{exe} not found: cargo build --release first')
        server = Child([str(exe), 'run', '--params-file', str(params_file(tmp, mode, args.rate))],
                       log_dir, f'denkf-{mode}', env)
        server.wait_for('ready: subscribed', 'err', 60)
        pose_topic = '/denkf/pose'
        sets = args.sets
    receiver = Child([sys.executable, __file__, 'receive', '--domain', str(DOMAIN), '--pose-topic',
                      pose_topic, '--out', str(received)], log_dir, f'receive-{mode}', env)
    receiver.wait_for('ready', 'out', 30)
    pub = Publisher(DOMAIN)
    if not pub.wait_matched(30):
        raise SystemExit(f'{mode}: the publisher did not match the subscriber in 30 s')
    time.sleep(1.0)  # the pose writer and the receiver's reader
    load_before = os.getloadavg()[0]
    started = time.time()
    starts, ends = pub.run(WARMUP + sets, args.rate)
    wall = time.time() - started
    time.sleep(1.5 if mode != 'echo' else 0.5)
    receiver.stop()
    rc = server.stop()
    load_after = os.getloadavg()[0]
    data = json.loads(received.read_text())
    node_sets, failures = None, None
    for line in server.text('out').splitlines():
        if line.startswith('sets: '):
            node_sets = int(line.split()[1])
        if 'publish failures: ' in line:
            failures = int(line.rsplit(':', 1)[1])
    if failures != 0:
        node_sets = None  # a pose may be missing: order matching would be off
    values, lost, anomalies, method = match(mode, starts, ends, data['poses'], data['observed'],
                                            args.rate, node_sets)
    late = [(e - s) * 1e-6 for s, e in zip(starts[WARMUP:], ends[WARMUP:])]
    result = {'mode': mode, 'sets': sets, 'rate_hz': args.rate, 'wall_s': wall,
              'latency_ms': percentiles(values), 'lost': lost, 'anomalies': anomalies,
              'matched_by': method, 'node_sets': node_sets,
              'over_2ms': sum(1 for v in values if v > 2.0),
              'windows_1s': windows_1s(values, args.rate),
              'series_ms': [round(v, 4) for v in values],
              'write_ms': percentiles(late), 'load_1min': [load_before, load_after],
              'exit_status': rc}
    if mode == 'set':
        # Pose arrival - its stamp (the node's arrival time of the set's last message): the
        # node's part and the way back, no matching needed.
        observed = set(data['observed'])
        first = starts[WARMUP]
        result['after_node_arrival_ms'] = percentiles(
            [(a - t) * 1e-6 for t, a in data['poses'] if t in observed and t >= first])
    if mode != 'echo':
        diag = [w for w in data['diagnostics'] if w.get('step_latency_mean_ms') is not None]
        means = [float(w['step_latency_mean_ms']) for w in diag if float(w.get('output_rate_hz') or 0) > 0]
        maxes = [float(w['step_latency_max_ms']) for w in diag if float(w.get('output_rate_hz') or 0) > 0]
        result['node_step_ms'] = {
            'window_mean_median': percentiles(means)['p50'] if means else None,
            'window_max_max': max(maxes) if maxes else None,
            'total_mean': float(diag[-1]['step_latency_total_mean_ms']) if diag else None,
            'windows': len(means)}
        result['node_summary'] = [line for line in server.text('out').splitlines()
                                  if line.startswith(('ticks', 'mean step', 'sets', '  initialised'))]
    return result


def windows_1s(values, rate_hz):
    """p99 per second of sets: median over the seconds, and the share of seconds under 2 ms (the
    load on this shared machine comes and goes; this shows how much of the time it allowed)."""
    import numpy as np
    w = max(1, int(rate_hz))
    p99 = [float(np.percentile(values[i:i + w], 99)) for i in range(0, len(values) - w + 1, w)]
    if not p99:
        return None
    return {'n': len(p99), 'median_p99': float(np.median(p99)),
            'share_p99_under_2ms': sum(1 for v in p99 if v < 2.0) / len(p99)}


def report(results):
    lines = ['| phase | sets | lost | p50 (ms) | p90 (ms) | p99 (ms) | max (ms) | mean (ms) | > 2 ms | node step mean / max (ms) |',
             '|---|---|---|---|---|---|---|---|---|---|']
    for r in results:
        lat = r['latency_ms'] or {}
        step = r.get('node_step_ms')
        step_text = (f"{step['window_mean_median']:.3f} / {step['window_max_max']:.3f}"
                     if step and step['window_mean_median'] is not None else '-')
        lines.append(f"| {r['mode']} | {r['sets']} | {r['lost']} | {lat.get('p50', 0):.3f} | "
                     f"{lat.get('p90', 0):.3f} | {lat.get('p99', 0):.3f} | {lat.get('max', 0):.3f} | "
                     f"{lat.get('mean', 0):.3f} | {r['over_2ms']} | {step_text} |")
    lines.append('')
    for r in results:
        w = r.get('windows_1s')
        if w:
            lines.append(f"{r['mode']}: p99 per 1-s window: median {w['median_p99']:.3f} ms over {w['n']} windows, "
                         f"{100 * w['share_p99_under_2ms']:.0f} % of them under 2 ms")
    by = {r['mode']: r for r in results}
    if by.get('set', {}).get('after_node_arrival_ms'):
        a = by['set']['after_node_arrival_ms']
        lines.append('')
        lines.append(f"step_on: set, pose arrival - its stamp (node's arrival of the set's last message): "
                     f"p50 {a['p50']:.3f} ms, p99 {a['p99']:.3f} ms, max {a['max']:.3f} ms")
    if 'echo' in by and 'set' in by and by['echo']['latency_ms'] and by['set']['latency_ms']:
        e, s = by['echo']['latency_ms'], by['set']['latency_ms']
        lines.append('')
        lines.append(f"node (step_on: set) / echo: p50 {s['p50'] / e['p50']:.2f}x, p99 {s['p99'] / e['p99']:.2f}x; "
                     f"node - echo: p50 {s['p50'] - e['p50']:.3f} ms, p99 {s['p99'] - e['p99']:.3f} ms")
        lines.append(f"target p99 < 2 ms (step_on: set): {s['p99']:.3f} ms, {'met' if s['p99'] < 2.0 else 'NOT met'}")
    return '\n'.join(lines)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    sub = parser.add_subparsers(dest='role')
    r = sub.add_parser('receive')
    r.add_argument('--domain', type=int, required=True)
    r.add_argument('--pose-topic', required=True)
    r.add_argument('--out', required=True)
    e = sub.add_parser('echo')
    e.add_argument('--domain', type=int, required=True)
    parser.add_argument('--sets', type=int, default=10_000)
    parser.add_argument('--echo-sets', type=int, default=2_000)
    parser.add_argument('--rate', type=float, default=100.0)
    parser.add_argument('--modes', default='set,timer')
    parser.add_argument('--realtime', type=int, default=0, metavar='PRIO',
                        help='SCHED_FIFO priority for every process of the benchmark (0: none)')
    parser.add_argument('--out', default=str(ROOT / 'out' / 'bench' / 'node_latency.json'))
    args = parser.parse_args()
    if args.role == 'receive':
        return role_receive(args)
    if args.role == 'echo':
        return role_echo(args)

    if not in_loopback_netns():
        netns = ROOT / 'scripts' / 'loopback-netns'
        if not netns.exists():
            raise SystemExit(f'{netns} not found: this benchmark only runs in a loopback-only namespace')
        os.execv(str(netns), [str(netns), sys.executable, __file__, *sys.argv[1:]])

    if args.realtime:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.realtime))  # children inherit
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN), ROS_DISTRO='jazzy',
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               RUST_LOG='info,rustdds=error,ros2_client=warn')
    results = []
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        log_dir = tmp
        for mode in ['echo'] + [m for m in args.modes.split(',') if m]:
            print(f'{mode}: running...', file=sys.stderr, flush=True)
            results.append(run_phase(mode, args, log_dir, tmp, env))
            print(json.dumps(results[-1]), file=sys.stderr, flush=True)
    cpu = next((line.split(':', 1)[1].strip() for line in open('/proc/cpuinfo') if line.startswith('model name')), '?')
    meta = {'when': time.strftime('%Y-%m-%d %H:%M'), 'cpu': cpu, 'cores': os.cpu_count(),
            'python': sys.version.split()[0], 'ensemble_size': 32, 'models': 'test-paper-sized',
            'realtime': args.realtime}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({'meta': meta, 'results': results}, indent=1))
    rt = f', SCHED_FIFO {args.realtime}' if args.realtime else ''
    print(f"{meta['when']}, {cpu}, {os.cpu_count()} cores, E = 32, {args.rate:g} Hz{rt}")
    print('load average (1 min) before/after each phase: ' + ', '.join(
        f"{r['mode']} {r['load_1min'][0]:.1f}/{r['load_1min'][1]:.1f}" for r in results))
    print(report(results))
    for r in results:
        if r.get('node_summary'):
            print(f"{r['mode']}: " + ' | '.join(r['node_summary']))
    print(f'written: {out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())

"""Fault suite: the node as in production (`denkf run`) beside the simulator as the robot
(`denkf sim --publish`), with faults injected on the loopback link by iptables, each scenario in
its own private network namespace (scripts/loopback-netns, so nothing reaches the LAN and the
rules touch nothing else), measured against the same run without the fault.

    .venv/bin/python benches/faults.py                      the table (benches/FAULTS.md)
    .venv/bin/python benches/faults.py --scenarios clean,loss-20 --duration 10 --json out.json

Scenarios: `clean`; `loss-1`, `loss-5`, `loss-20` (that share of every packet on the link
dropped: the best-effort IMU topics lose messages, the reliable pressure topic must retransmit);
`loss-20-sets-only` (the same with `sync.partial_min_imus: 0`: complete sets only);
`partition-2` (every packet dropped for 2 s mid-run, then restored); `partition-3-loss-10` (3 s
of it under 10% loss from the first estimate on: the repair after it arrives with holes);
`publisher-restart` (the simulator stopped mid-run and started again 1 s later); `node-restart`
(the node killed with SIGKILL mid-run and started again under the running publisher);
`cpu-starved` (the node pinned to one core with three busy processes on it from its first
estimate on); `slow-disk` (the node's `--record` bag on a FUSE filesystem, benches/slowfs.py,
that writes at 20 kB/s with 10 ms per write: a disk slower than the recording; a Cyclone DDS
peer, tests/interop/node_peer.py, counts the poses and reads /diagnostics, since the bag keeps
only what the disk took). Per scenario, from the node's own summary and its `--record` bag: the
pose rate over the run, the share of steps that predicted only, the steps corrected with a
partial observation (the IMUs that did arrive), ensembles dropped, the position MAE against the
simulator's MoCap and its ratio to the clean run's, pressure commands lost after the first (gaps
in the recorded stamps), and for a partition the time from the link's return to the first
corrected pose, and the /diagnostics levels seen during and after it; for the slow disk the
records the recording dropped, the messages the bag kept (readable), the seconds the node took
to stop (it writes what is queued first), and the recording's /diagnostics levels. Needs root
(iptables in the namespace, the FUSE mount), `iptables` and libfuse2 (scripts/setup.sh).
"""
import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
EXE = ROOT / 'target' / 'release' / 'denkf'
NETNS = ROOT / 'scripts' / 'loopback-netns'
PARAMS = ROOT / 'launch_configs' / 'sim_demo.yaml'
SLOWFS = ROOT / 'benches' / 'slowfs.py'
PEER = ROOT / 'tests' / 'interop' / 'node_peer.py'
SEED = 3
PRESSURE_HZ = 50.0
PRESSURE_TOPIC = '/arm/pressure/command'


def drop_rule(share):
    """iptables arguments dropping `share` of the packets on lo (all of them for 1)."""
    rule = ['INPUT', '-i', 'lo']
    if share < 1.0:
        rule += ['-m', 'statistic', '--mode', 'random', '--probability', f'{share}']
    return rule + ['-j', 'DROP']


SCENARIOS = {
    'clean': {},
    'loss-1': {'loss': 0.01},
    'loss-5': {'loss': 0.05},
    'loss-20': {'loss': 0.20},
    # The same without partial observations: complete sets only, as message_filters gives.
    'loss-20-sets-only': {'loss': 0.20, 'node_args': ['-p', 'sync.partial_min_imus:=0']},
    'partition-2': {'partition_s': 2.0},
    # The same for 3 s with 10% loss from the first estimate on: the repair burst after the
    # partition arrives with holes in it.
    'partition-3-loss-10': {'partition_s': 3.0, 'loss': 0.10},
    # The robot's driver (the simulator) stopped mid-run and started again 1 s later.
    'publisher-restart': {'restart': 'publisher'},
    # The node killed (SIGKILL) mid-run and started again under the running publisher.
    'node-restart': {'restart': 'node'},
    # The node's core shared with three busy processes from its first estimate on (a planner
    # on the same CPU).
    'cpu-starved': {'busy': 3},
    # The recording's disk slower than the recording (about 60 kB/s here): 20 kB/s, 10 ms a write.
    'slow-disk': {'slow_disk': {'bandwidth': 20_000, 'latency': 0.01}},
}

RUN = r'''
set -euo pipefail
export ROS_DOMAIN_ID=$DOMAIN
rec=$DIR
if [ -n "$SLOW_DISK" ]; then
  mkdir -p "$DIR/disk" "$DIR/slow"
  "$PYTHON" "$SLOWFS" "$DIR/disk" "$DIR/slow" $SLOW_DISK > "$DIR/slowfs.log" 2>&1 &
  slowfs=$!
  trap 'umount "$DIR/slow" 2>/dev/null || true' EXIT
  until grep -q mounted "$DIR/slowfs.log"; do
    kill -0 $slowfs 2>/dev/null || { echo "the slow disk did not mount:" >&2; cat "$DIR/slowfs.log" >&2; exit 1; }
    sleep 0.05
  done
  rec=$DIR/slow
  "$PYTHON" "$PEER" listen "$DIR/peer.json" --domain "$DOMAIN" --timeout "$PEER_TIMEOUT" > "$DIR/peer.log" 2>&1 &
  peer=$!
  until grep -q ready "$DIR/peer.log"; do sleep 0.05; done
fi
$PIN "$EXE" run --params-file "$PARAMS" --record "$rec/node.mcap" \
  --ros-args -p inputs.mocap_topic:=/mocap/tip_pose $NODE_ARGS > "$DIR/node.log" 2>&1 &
node=$!
if [ "$BUSY" -gt 0 ]; then
  ( until grep -q "first estimate published" "$DIR/node.log"; do sleep 0.05; done
    date +%s%N > "$DIR/fault_start"
    for _ in $(seq "$BUSY"); do $PIN bash -c 'while :; do :; done' & echo $! >> "$DIR/busy.pids"; done ) &
fi

sleep 1
# Loss from the node's first estimate on (the graph is up, then the link degrades).
if [ -n "$LOSS_RULE" ]; then
  ( until grep -q "first estimate published" "$DIR/node.log"; do sleep 0.05; done
    iptables -A $LOSS_RULE; date +%s%N > "$DIR/fault_start" ) &
fi
if [ -n "$PARTITION_S" ]; then
  ( sleep "$PARTITION_AT"; date +%s%N > "$DIR/partition_start"; iptables -I $CUT_RULE
    sleep "$PARTITION_S"; iptables -D $CUT_RULE; date +%s%N > "$DIR/partition_end" ) &
fi
start_node() {  # $1: log and bag name
  "$EXE" run --params-file "$PARAMS" --record "$DIR/$1.mcap" \
    --ros-args -p inputs.mocap_topic:=/mocap/tip_pose $NODE_ARGS > "$DIR/$1.log" 2>&1
}
if [ "$RESTART" = node ]; then
  ( sleep "$HALF"; kill -KILL $node; date +%s%N > "$DIR/fault_end"; start_node node2 ) &
  restarter=$!
fi
if [ "$RESTART" = publisher ]; then
  "$EXE" sim --publish --duration "$HALF" --seed "$SEED" > "$DIR/sim.log" 2>&1
  sleep 1
  date +%s%N > "$DIR/fault_end"
  "$EXE" sim --publish --duration "$HALF" --seed "$SEED" > "$DIR/sim2.log" 2>&1
else
  "$EXE" sim --publish --duration "$DURATION" --seed "$SEED" > "$DIR/sim.log" 2>&1
fi
sleep 0.5
[ ! -f "$DIR/busy.pids" ] || kill $(cat "$DIR/busy.pids")
if [ "$RESTART" = node ]; then
  wait $node || true
  pkill -TERM -f "$DIR/node2.mcap"
  wait $restarter
else
  date +%s%N > "$DIR/stop_start"
  kill -TERM $node
  wait $node
  date +%s%N > "$DIR/stop_end"
fi
if [ -n "$SLOW_DISK" ]; then
  wait $peer || echo "the peer's checks failed (see peer.log)" >&2
  umount "$DIR/slow"
  wait $slowfs || true
  mv "$DIR/disk/node.mcap" "$DIR/node.mcap"
fi
'''


def run_scenario(exe: Path, name, spec, duration, domain, work: Path):
    d = work / name
    d.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, DOMAIN=str(domain), EXE=str(exe), PARAMS=str(PARAMS), DIR=str(d),
               DURATION=str(duration), SEED=str(SEED),
               LOSS_RULE=' '.join(drop_rule(spec['loss'])) if 'loss' in spec else '',
               PARTITION_S=str(spec.get('partition_s', '')),
               PARTITION_AT=str(duration / 2 - spec.get('partition_s', 0) / 2),
               CUT_RULE=' '.join(drop_rule(1.0)), NODE_ARGS=' '.join(spec.get('node_args', [])),
               RESTART=spec.get('restart', ''), HALF=str(duration / 2),
               BUSY=str(spec.get('busy', 0)), PIN='taskset -c 0' if 'busy' in spec else '',
               PYTHON=sys.executable, SLOWFS=str(SLOWFS), PEER=str(PEER),
               PEER_TIMEOUT=str(duration + 60),
               SLOW_DISK=(f'--bandwidth {spec["slow_disk"]["bandwidth"]} '
                          f'--latency {spec["slow_disk"]["latency"]}'
                          if 'slow_disk' in spec else ''))
    # Its own session: on a timeout the whole scenario (node, simulator, busy loops) goes.
    proc = subprocess.Popen([str(NETNS), 'bash', '-c', RUN], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        _, stderr = proc.communicate(timeout=duration + 120)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, 9)
        proc.communicate()
        subprocess.run(['umount', str(d / 'slow')], capture_output=True)
        raise SystemExit(f'{name}: no end after {duration + 120:g} s (killed)')
    r = subprocess.CompletedProcess(proc.args, proc.returncode, '', stderr)
    # After a node restart the figures are the second node's.
    node = 'node2' if spec.get('restart') == 'node' else 'node'
    log = (d / f'{node}.log').read_text() if (d / f'{node}.log').is_file() else ''
    if r.returncode != 0:
        raise SystemExit(f'{name}: exit {r.returncode}\n{r.stderr[-2000:]}\n{log[-3000:]}')
    return measure(name, spec, d, node, log)


def number_after(text, key):
    for line in text.splitlines():
        if key in line:
            rest = line.split(key, 1)[1].strip()
            return float(rest.split()[0].rstrip(',').rstrip(')'))
    raise SystemExit(f'no `{key}` in the node summary:\n{text[-3000:]}')


def read_bag(path: Path, topics):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    out = {t: [] for t in topics}
    with open(path, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, message, msg in reader.iter_decoded_messages(topics=list(topics)):
            out[channel.topic].append((message.log_time, msg))
    return out


def stamp_ns(msg):
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


def seconds_after(end, stamps):
    """Seconds from `end` to the first of `stamps` after it (None if none)."""
    later = [t for t in stamps if t > end]
    return (later[0] - end) * 1e-9 if later else None


def level(status):
    """A DiagnosticStatus level as an int (the ROS `byte` may decode as bytes)."""
    v = status.level
    return int.from_bytes(v, 'little') if isinstance(v, bytes) else int(v)


def measure(name, spec, d: Path, node: str, log: str):
    imu_topics = [f'/arm/imu/mount_{z:02d}' for z in (1, 5, 9, 14, 18)]
    bag = read_bag(d / f'{node}.mcap',
                   ['/denkf/ensemble', PRESSURE_TOPIC, '/diagnostics', *imu_topics])
    ens = bag['/denkf/ensemble']
    stamps = [stamp_ns(m) for _, m in ens]
    used = [m.used_observation for _, m in ens]
    # While the robot publishes under the fault: from its start (loss) or the first estimate
    # to the last IMU message.
    inputs_end = max(t for topic in imu_topics for t, _ in bag[topic])
    fault_file = d / 'fault_start'
    fault_start = int(fault_file.read_text()) if fault_file.is_file() else stamps[0]
    flowing = [u for t, u in zip(stamps, used) if fault_start <= t <= inputs_end]
    span_s = (stamps[-1] - stamps[0]) * 1e-9 if len(stamps) > 1 else float('nan')
    pressure = [stamp_ns(m) for _, m in bag[PRESSURE_TOPIC]]
    gaps = [b - a for a, b in zip(pressure, pressure[1:])]
    period = 1e9 / PRESSURE_HZ
    lost = sum(max(0, round(g / period) - 1) for g in gaps)
    row = {
        'scenario': name,
        'poses': len(ens),
        'pose_rate_hz': (len(ens) - 1) / span_s if span_s > 0 else 0.0,
        'predict_only_share': 1.0 - sum(flowing) / len(flowing),
        'partial_observations': int(number_after(log, 'partial_observations:')),
        'ensembles_dropped': int(number_after(log, '(ensembles dropped')),
        'position_mae_mm': number_after(log, 'position MAE'),
        'step_latency_ms': number_after(log, 'mean step latency:'),
        'pressure_received': len(pressure),
        'pressure_lost': lost,
        'pressure_unsent': publisher_unsent(d, PRESSURE_TOPIC),
    }
    if (d / 'stop_end').is_file():
        row['stop_s'] = (int((d / 'stop_end').read_text())
                         - int((d / 'stop_start').read_text())) * 1e-9
    if 'slow_disk' in spec:
        row.update(slow_disk_figures(d, log))
    corrected = [t for t, u in zip(stamps, used) if u]
    if 'restart' in spec:
        end = int((d / 'fault_end').read_text())
        row['recovery_s'] = seconds_after(end, corrected)
        row['first_pose_s'] = seconds_after(end, stamps)
        row['time_jumps'] = int(number_after(log, 'time_jumps:'))
    if 'partition_s' in spec:
        end = int((d / 'partition_end').read_text())
        start = int((d / 'partition_start').read_text())
        row['recovery_s'] = seconds_after(end, corrected)
        during, after = set(), set()
        for log_time, m in bag['/diagnostics']:
            estimator = [level(s) for s in m.status if s.name.endswith(': estimator')]
            if start < log_time <= end + 1_000_000_000:
                during.update(estimator)
            elif end + 2_000_000_000 < log_time <= inputs_end:
                after.update(estimator)
        row['diagnostics'] = {'during': sorted(during), 'after': sorted(after)}
    return row


def publisher_unsent(d: Path, topic: str) -> int:
    """The messages of `topic` the simulated robot dropped itself, its reliable send window
    full past the publisher's wait (`denkf sim --publish` prints them per topic), over its
    runs (two with a publisher restart)."""
    unsent = 0
    for name in ('sim.log', 'sim2.log'):
        path = d / name
        if path.is_file():
            m = re.search(rf'^\s*{re.escape(topic)}\s+\d+\s+\((\d+) dropped: send window full\)',
                          path.read_text(), re.MULTILINE)
            unsent += int(m.group(1)) if m else 0
    return unsent


def slow_disk_figures(d: Path, log: str):
    """With the bag on the slow disk, what a DDS peer saw (the bag misses what the disk could
    not take): the pose rate and count, the recording's /diagnostics levels; and the records
    the node dropped from the recording, the messages the bag kept."""
    from mcap.reader import make_reader
    peer = json.loads((d / 'peer.json').read_text())
    pose = peer['topics']['/denkf/pose']
    m = re.search(r'recording: (\d+) of (\d+) records dropped', log)
    left = re.search(r'recording: (\d+) of (\d+) records still queued', log)
    with open(d / 'node.mcap', 'rb') as f:
        kept = make_reader(f).get_summary().statistics.message_count
    levels = sorted({s[0] for msg in peer['diagnostics']['series']
                     for name, s in msg['status'].items() if name.endswith(': recording')})
    # The bag is partial: the pressure figures cannot be read from it, the predict-only share
    # is the node's own (whole run).
    return {'pose_rate_hz': pose['rate_arrival_hz'], 'poses': pose['count'],
            'predict_only_share': number_after(log, 'predict_only_share:'),
            'pressure_received': None, 'pressure_lost': None,
            'recording_dropped': int(m.group(1)) if m else 0,
            'recording_abandoned': int(left.group(1)) if left else 0,
            'recording_records': int((m or left).group(2)) if m or left else None,
            'bag_messages': kept, 'diagnostics': {'recording': levels},
            'peer_errors': peer['errors']}


LEVEL = {0: 'OK', 1: 'WARN', 2: 'ERROR', 3: 'STALE'}


def pressure_cell(r):
    if r['pressure_received'] is None:
        return 'n/a'
    unsent = r.get('pressure_unsent', 0)
    cell = f'{r["pressure_lost"]} of {r["pressure_received"]}'
    return cell + (f' ({unsent} unsent by the robot)' if unsent else '')


def diagnostics_cell(diag):
    """The levels seen: `during / after` a fault, or the recording status's levels."""
    names = lambda vs: ','.join(LEVEL.get(v, str(v)) for v in vs) or '-'
    if not diag:
        return 'n/a'
    if 'recording' in diag:
        return f'recording: {names(diag["recording"])}'
    return ' / '.join(names(diag[k]) for k in ('during', 'after'))


def markdown(rows, duration):
    clean = next((r for r in rows if r['scenario'] == 'clean'), None)
    out = [f'Fault suite: `.venv/bin/python benches/faults.py` ({duration:g} s of '
           f'`denkf sim --publish --seed {SEED}` per scenario, `denkf run --params-file '
           'launch_configs/sim_demo.yaml` at 30 Hz, IMUs at 50 Hz; faults by iptables on the '
           'loopback link of a private network namespace).', '',
           '| scenario | poses/s | step ms | predict-only | partial observations '
           '| ensembles dropped | position MAE | vs clean | pressure lost | recovery '
           '| /diagnostics during / after |',
           '|---|---|---|---|---|---|---|---|---|---|---|']
    for r in rows:
        ratio = (f'{r["position_mae_mm"] / clean["position_mae_mm"]:.2f}x' if clean else 'n/a')
        rec = r.get('recovery_s')
        diag = r.get('diagnostics')
        fmt = lambda v: 'none' if v is None else f'{v:.2f} s'
        if 'recovery_s' not in r:
            recovery = 'n/a'
        elif 'first_pose_s' in r:
            recovery = f'{fmt(r["first_pose_s"])} to a pose, {fmt(rec)} to a corrected one'
        else:
            recovery = fmt(rec)
        out.append(
            f'| {r["scenario"]} | {r["pose_rate_hz"]:.1f} | {r["step_latency_ms"]:.2f} '
            f'| {100 * r["predict_only_share"]:.1f}% '
            f'| {r["partial_observations"]} | {r["ensembles_dropped"]} '
            f'| {r["position_mae_mm"]:.1f} mm | {ratio} '
            f'| {pressure_cell(r)} '
            f'| {recovery} '
            f'| {diagnostics_cell(diag)} |')
    out.append('')
    for r in rows:
        if 'recording_dropped' in r:
            clean_stop = f' (clean: {clean["stop_s"]:.1f} s)' if clean and 'stop_s' in clean else ''
            out.append(f'{r["scenario"]}: of {r["recording_records"]} records, '
                       f'{r["recording_dropped"]} were dropped from the recording while the disk '
                       f'was behind and {r["recording_abandoned"]} were still queued when the '
                       f'grace at the stop ran out; the bag kept {r["bag_messages"]} messages '
                       f'and reads whole; the node took {r["stop_s"]:.1f} s to stop'
                       f'{clean_stop}. Poses counted, and /diagnostics read, by a DDS peer; '
                       'predict-only is the node\'s own figure.')
            out.append('')
    out.append('Loss starts once the node has published its first estimate (the graph is up, '
               'then the link degrades). Predict-only: the share of the poses published under '
               'the fault (for the partition: the whole run) while the simulator publishes '
               'that used no observation. Partial observations: steps corrected with the IMUs '
               'that did arrive (`sync.partial_min_imus`). Pressure lost: gaps in the recorded '
               'command stamps after the first one the node received (those the simulated robot '
               'dropped itself, its reliable send window full, in brackets). Recovery: from the '
               'link\'s return, the publisher\'s restart or the node\'s restart to the first '
               '(corrected) pose; after a node restart the row is the new node\'s. /diagnostics: '
               'the levels the node published '
               'during the fault (and the second after it), and from 2 s after it to the end of '
               'the input, of the estimator\'s status (the slow disk\'s row: the recording\'s).')
    return '\n'.join(out) + '\n'


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--scenarios', default=','.join(SCENARIOS))
    ap.add_argument('--duration', type=float, default=20.0)
    ap.add_argument('--domain', type=int, default=120, help='first ROS_DOMAIN_ID (one per scenario)')
    ap.add_argument('--exe', type=Path, default=EXE, help='the denkf binary')
    ap.add_argument('--json', type=Path)
    ap.add_argument('--markdown', type=Path)
    ap.add_argument('--keep', type=Path, metavar='DIR',
                    help='keep each scenario\'s logs and bags in DIR/SCENARIO (default: a '
                         'temporary folder, removed)')
    args = ap.parse_args()
    if not args.exe.is_file():
        raise SystemExit(f'{args.exe}: missing (cargo build --release --bins)')
    names = args.scenarios.split(',')
    for n in names:
        if n not in SCENARIOS:
            raise SystemExit(f'unknown scenario {n} (one of {", ".join(SCENARIOS)})')
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = args.keep or Path(tmp)
        for k, name in enumerate(names):
            print(f'faults: {name} ({k + 1}/{len(names)}, {args.duration:g} s)', flush=True)
            rows.append(run_scenario(args.exe, name, SCENARIOS[name], args.duration,
                                     args.domain + k, work))
            print('  ' + json.dumps(rows[-1]), flush=True)
    text = markdown(rows, args.duration)
    print(text)
    if args.markdown:
        args.markdown.write_text(text)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + '\n')


if __name__ == '__main__':
    sys.exit(main())

#!/usr/bin/env python3
"""Plots of a recorded run of the arm (simulated or real), as PNG files.

  .venv/bin/python scripts/plot_run.py BAG [--out DIR]

Writes DIR/trajectory.png (tip path in 3-D, coloured where a push acts) and DIR/signals.png
(IMU specific force and body rates, pressures, push force with the push windows shaded).
Reads the bag with the official MCAP tools (mcap + mcap-ros2-support).
"""
import argparse
from collections import defaultdict
from pathlib import Path

import matplotlib
matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from mcap.reader import make_reader  # noqa: E402
from mcap_ros2.decoder import DecoderFactory  # noqa: E402


def stamp(header):
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def load(bag: Path):
    files = sorted(bag.glob('*.mcap')) if bag.is_dir() else [bag]
    series = defaultdict(list)
    for path in files:
        with path.open('rb') as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for schema, channel, _, msg in reader.iter_decoded_messages():
                topic = channel.topic
                if schema.name == 'sensor_msgs/msg/Imu':
                    a, w = msg.linear_acceleration, msg.angular_velocity
                    series[topic].append((stamp(msg.header), a.x, a.y, a.z, w.x, w.y, w.z))
                elif schema.name == 'geometry_msgs/msg/PoseStamped':
                    p = msg.pose.position
                    series[topic].append((stamp(msg.header), p.x, p.y, p.z))
                elif schema.name == 'geometry_msgs/msg/WrenchStamped':
                    fo = msg.wrench.force
                    series[topic].append((stamp(msg.header), fo.x, fo.y, fo.z))
                elif schema.name.endswith('/PressureCommand'):
                    series[topic].append((stamp(msg.header), *msg.pressures))
    return {k: np.array(sorted(v)) for k, v in series.items() if v}


def push_windows(push):
    if push is None:
        return []
    active = np.linalg.norm(push[:, 1:4], axis=1) > 1e-9
    windows, start = [], None
    for t, a in zip(push[:, 0], active):
        if a and start is None:
            start = t
        if not a and start is not None:
            windows.append((start, t))
            start = None
    if start is not None:
        windows.append((start, push[-1, 0]))
    return windows


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('bag', type=Path)
    parser.add_argument('--out', type=Path, default=Path('plots'))
    args = parser.parse_args()
    data = load(args.bag)
    if not data:
        raise SystemExit(f'{args.bag}: no messages of a known type')
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = min(v[0, 0] for v in data.values())
    truth = data.get('/sim/tip_pose_true')
    mocap = data.get('/mocap/tip_pose')
    push = data.get('/sim/push_wrench')
    windows = [(a - t0, b - t0) for a, b in push_windows(push)]

    fig = plt.figure(figsize=(8, 7))
    ax = fig.add_subplot(projection='3d')
    path = truth if truth is not None else mocap
    if path is not None:
        ax.plot(path[:, 1], path[:, 2], path[:, 3], lw=0.8, color='tab:blue', label='tip (ground truth)')
        if push is not None:
            n = min(len(path), len(push))
            pushed = np.linalg.norm(push[:n, 1:4], axis=1) > 1e-9
            ax.scatter(path[:n][pushed, 1], path[:n][pushed, 2], path[:n][pushed, 3], s=3, color='tab:red',
                       label='under a push')
        ax.scatter([0], [0], [0], color='k', s=20, label='base')
    ax.set_xlabel('x (m)')
    ax.set_ylabel('y (m)')
    ax.set_zlabel('z (m)')
    ax.set_title(f'Tip trajectory: {args.bag.name}')
    ax.legend(loc='upper left')
    fig.tight_layout()
    fig.savefig(args.out / 'trajectory.png', dpi=110)
    plt.close(fig)

    imus = sorted(k for k in data if data[k].shape[1] == 7)
    fig, axes = plt.subplots(4, 1, figsize=(11, 10), sharex=True)
    for topic in imus:
        d = data[topic]
        label = topic.rsplit('/', 1)[-1]
        axes[0].plot(d[:, 0] - t0, np.linalg.norm(d[:, 1:4], axis=1), lw=0.7, label=label)
        axes[1].plot(d[:, 0] - t0, np.linalg.norm(d[:, 4:7], axis=1), lw=0.7, label=label)
    axes[0].set_ylabel('|specific force| (m/s²)')
    axes[1].set_ylabel('|body rate| (rad/s)')
    axes[0].legend(ncol=5, fontsize=7, loc='upper right')
    command = data.get('/arm/pressure/command')
    current = data.get('/arm/pressure/current')
    if command is not None:
        for j in range(0, command.shape[1] - 1, 8):
            line, = axes[2].plot(command[:, 0] - t0, command[:, 1 + j] * 1e-6, lw=0.8, label=f'layer {j // 8 + 1} cyl 0 cmd')
            if current is not None:
                axes[2].plot(current[:, 0] - t0, current[:, 1 + j] * 1e-6, lw=0.6, ls='--', color=line.get_color())
        axes[2].legend(ncol=5, fontsize=7, loc='upper right')
    axes[2].set_ylabel('pressure (MPa)\n— cmd, - - current')
    if push is not None:
        axes[3].plot(push[:, 0] - t0, np.linalg.norm(push[:, 1:4], axis=1), color='tab:red', lw=0.8)
    axes[3].set_ylabel('|push force| (N)')
    axes[3].set_xlabel('time (s)')
    for ax in axes:
        for a, b in windows:
            ax.axvspan(a, b, color='tab:red', alpha=0.12, lw=0)
    fig.suptitle(f'{args.bag.name}: IMU signals, pressures, push windows (shaded)')
    fig.tight_layout()
    fig.savefig(args.out / 'signals.png', dpi=110)
    plt.close(fig)
    print(f'wrote {args.out / "trajectory.png"} and {args.out / "signals.png"}')


if __name__ == '__main__':
    main()

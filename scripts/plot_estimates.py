#!/usr/bin/env python3
"""Plots of a replay: the estimates against the ground truth, as PNG files.

  .venv/bin/python scripts/plot_estimates.py ESTIMATES.mcap RUN.mcap [--out DIR]

ESTIMATES.mcap is what `denkf replay RUN.mcap --out ESTIMATES.mcap` wrote; RUN.mcap holds the ground
truth (/sim/tip_pose_true, else /mocap/tip_pose) and, for simulated runs, /sim/push_wrench.
Writes DIR/estimate_trajectory.png (x, y, z over time with the ensemble's 2-sigma band),
DIR/estimate_error.png (position error in mm over time) and DIR/virtual_force.png (delta, and
contact_score with the contact threshold and the flagged steps, push windows shaded).
"""
import argparse
from pathlib import Path

import matplotlib
matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from mcap.reader import make_reader  # noqa: E402
from mcap_ros2.decoder import DecoderFactory  # noqa: E402


def stamp(h):
    return h.stamp.sec + h.stamp.nanosec * 1e-9


def read(bag: Path, wanted):
    out = {t: [] for t in wanted}
    files = sorted(bag.glob('*.mcap')) if bag.is_dir() else [bag]
    for path in files:
        with path.open('rb') as f:
            for _, channel, _, msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
                if channel.topic in out:
                    out[channel.topic].append(msg)
    return out


def read_by_type(bag: Path, types):
    """{type name: [msg]} of the first topic of each ROS 2 type (the estimates' topics follow the
    node's name and remaps, so they are found by type, not by name)."""
    out, topic_of = {t: [] for t in types}, {}
    files = sorted(bag.glob('*.mcap')) if bag.is_dir() else [bag]
    for path in files:
        with path.open('rb') as f:
            for schema, channel, _, msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
                if schema is None or schema.name not in out:
                    continue
                if topic_of.setdefault(schema.name, channel.topic) == channel.topic:
                    out[schema.name].append(msg)
    return out


def windows(times, active):
    spans, start = [], None
    for t, a in zip(times, active):
        if a and start is None:
            start = t
        if not a and start is not None:
            spans.append((start, t))
            start = None
    if start is not None:
        spans.append((start, times[-1]))
    return spans


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('estimates', type=Path)
    parser.add_argument('run', type=Path)
    parser.add_argument('--out', type=Path, default=Path('plots'))
    args = parser.parse_args()
    pose_type = 'geometry_msgs/msg/PoseWithCovarianceStamped'
    force_type = 'tensegrity_denkf_msgs/msg/VirtualForce'
    est = read_by_type(args.estimates, [pose_type, force_type])
    run = read(args.run, ['/sim/tip_pose_true', '/mocap/tip_pose', '/sim/push_wrench'])
    poses = est[pose_type]
    if not poses:
        raise SystemExit(f'{args.estimates}: no {pose_type} messages')
    truth = run['/sim/tip_pose_true'] or run['/mocap/tip_pose']
    t_est = np.array([stamp(m.header) for m in poses])
    p_est = np.array([[m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z] for m in poses])
    sd = np.sqrt(np.array([[m.pose.covariance[0], m.pose.covariance[7], m.pose.covariance[14]] for m in poses]))
    t0 = t_est[0]
    args.out.mkdir(parents=True, exist_ok=True)

    fig, axes = plt.subplots(3, 1, figsize=(11, 8), sharex=True)
    t_true = p_true = None
    if truth:
        t_true = np.array([stamp(m.header) for m in truth])
        p_true = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z] for m in truth])
    for k, (ax, name) in enumerate(zip(axes, 'xyz')):
        ax.plot(t_est - t0, p_est[:, k], color='tab:blue', lw=0.9, label='estimate')
        ax.fill_between(t_est - t0, p_est[:, k] - 2 * sd[:, k], p_est[:, k] + 2 * sd[:, k],
                        color='tab:blue', alpha=0.2, lw=0, label='ensemble ±2σ')
        if truth:
            ax.plot(t_true - t0, p_true[:, k], color='k', lw=0.7, label='ground truth')
        ax.set_ylabel(f'{name} (m)')
    axes[0].legend(loc='upper right', fontsize=8)
    axes[-1].set_xlabel('time (s)')
    fig.suptitle(f'Tip position: {args.estimates.name} against {args.run.name}')
    fig.tight_layout()
    fig.savefig(args.out / 'estimate_trajectory.png', dpi=110)
    plt.close(fig)

    if truth:
        idx = np.clip(np.searchsorted(t_true, t_est), 0, len(t_true) - 1)
        err_mm = np.linalg.norm(p_est - p_true[idx], axis=1) * 1e3
        fig, ax = plt.subplots(figsize=(11, 3.5))
        ax.plot(t_est - t0, err_mm, lw=0.8)
        ax.set_ylabel('position error (mm)')
        ax.set_xlabel('time (s)')
        ax.set_title(f'MAE {err_mm.mean():.1f} mm, RMSE {np.sqrt((err_mm ** 2).mean()):.1f} mm')
        fig.tight_layout()
        fig.savefig(args.out / 'estimate_error.png', dpi=110)
        plt.close(fig)

    forces = est[force_type]
    if forces:
        t_f = np.array([stamp(m.header) for m in forces])
        fig, (ax, ax_s) = plt.subplots(2, 1, figsize=(11, 6), sharex=True)
        ax.plot(t_f - t0, [m.delta for m in forces], lw=0.8, label='virtual force δ (paper)')
        ax_s.plot(t_f - t0, [m.contact_score for m in forces], lw=0.8, color='tab:green',
                  label='contact_score')
        ax_s.axhline(forces[0].contact_threshold, color='tab:orange', ls='--', lw=0.8,
                     label='contact threshold')
        flagged = np.array([m.contact for m in forces])
        for a, b in windows(t_f - t0, flagged):
            ax_s.axvspan(a, b, ymin=0.0, ymax=0.04, color='k', lw=0)
        push = run['/sim/push_wrench']
        if push:
            t_p = np.array([stamp(m.header) for m in push])
            active = [abs(m.wrench.force.x) + abs(m.wrench.force.y) + abs(m.wrench.force.z) > 1e-9 for m in push]
            for a, b in windows(t_p - t0, active):
                ax.axvspan(a, b, color='tab:red', alpha=0.15, lw=0)
                ax_s.axvspan(a, b, color='tab:red', alpha=0.15, lw=0)
        ax.set_yscale('symlog')
        ax.set_ylim(bottom=0)
        ax.set_ylabel('δ (mm, p-norm)')
        ax.legend(loc='upper right', fontsize=8)
        ax_s.set_yscale('symlog')
        ax_s.set_ylim(bottom=0)
        ax_s.set_ylabel('contact_score')
        ax_s.set_xlabel('time (s); pushes shaded, contact flagged: black bars')
        ax_s.legend(loc='upper right', fontsize=8)
        fig.tight_layout()
        fig.savefig(args.out / 'virtual_force.png', dpi=110)
        plt.close(fig)
    print(f'wrote plots to {args.out}')


if __name__ == '__main__':
    main()

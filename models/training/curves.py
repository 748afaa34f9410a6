"""Learning curves of one training run: training loss (smoothed) and validation loss against
steps, one panel per stage, written as a PNG."""
from pathlib import Path


def plot_curves(curves: dict, out: Path, title: str):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    stages = [s for s, c in curves.items() if c['step'] or c['val_step']]
    if not stages:
        return None
    fig, axes = plt.subplots(1, len(stages), figsize=(4 * len(stages), 3.2), squeeze=False)
    for ax, name in zip(axes[0], stages):
        c = curves[name]
        if c['step']:
            ax.plot(c['step'], c['train'], label='training (EMA)', lw=1.2)
        if c['val_step']:
            ax.plot(c['val_step'], c['val'], 'o-', ms=3, label='validation', lw=1.2)
        ax.set_title(name)
        ax.set_xlabel('step')
        positive = all(v > 0 for v in c['train'] + c['val'])
        if positive:
            ax.set_yscale('log')
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel('loss (normalised units)')
    axes[0][0].legend(fontsize=8)
    fig.suptitle(f'{title}: learning curves')
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out

"""The evaluation protocol, fixed before any result was seen: which placements and rates are
held out, which run seeds train and which test. Training never samples a held-out placement, a
test rate listed in UNSEEN_RATES_HZ or a test seed.

A placement puts one IMU on each of the arm's five layers (labels 1-4 on layer 1, ..., 17-20 on
layer 5): 4^5 = 1024 of them. The held-out ones were drawn once with `random.Random(2026)`, plus
the demo bag's Z = [1, 5, 9, 14, 18].
"""

LAYERS = 5
MOUNTS_PER_LAYER = 4

# Held-out placements, A..F drawn at random; G is the demo bag's.
HELD_OUT_PLACEMENTS = {
    'A': (1, 7, 9, 14, 20),
    'B': (4, 8, 10, 13, 17),
    'C': (1, 7, 9, 16, 17),
    'D': (4, 7, 10, 16, 19),
    'E': (3, 7, 12, 13, 19),
    'F': (1, 7, 11, 16, 18),
    'G': (1, 5, 9, 14, 18),
}
HELD_OUT = frozenset(HELD_OUT_PLACEMENTS.values())

# Rates the training data is recorded at (any rate in 5-50 Hz but the unseen test rates).
TRAIN_RATES_HZ = (5, 6, 8, 10, 12, 15, 25, 30, 35, 45, 50)
# Test rates: three never trained, four trained (with held-out seeds and placements).
UNSEEN_RATES_HZ = (7, 20, 40)
TEST_RATES_HZ = (5, 7, 10, 20, 30, 40, 50)

# Run seeds: training bags 1000.. (free motion) and 2000.. (with pushes), calibration bags
# 3000.. (3000..: filter and contact, 3100..: models/tools/contact_by_rate.py's check, 3200..:
# the contact thresholds per rate), test bags 5000.., the free-motion model's extra runs 10000...
TRAIN_SEED_BASE = 1000
TRAIN_PUSH_SEED_BASE = 2000
# More push runs beyond the first `--train-bags` (`Q*`, `prepare --extra-train-bags`): seeds
# 20000.., clear of every other set's (1000.. and 2000.. hold at most 1000 runs each).
TRAIN_EXTRA_PUSH_SEED_BASE = 20000
CALIBRATION_SEED_BASE = 3000
RATE_CALIBRATION_SEED_BASE = 3200
# Bags per training rate for the contact thresholds per rate (trainable placements, pushes):
# with 3 the thresholds at 40-50 Hz flagged about 2% of free motion on other bags for a stated 1%.
RATE_CALIBRATION_BAGS = 6
TEST_SEED_BASE = 5000
FREE_MOTION_SEED_BASE = 10000
# The data sets `prepare` simulates (out/data/<set>).
DATA_SETS = ('train', 'calibration', 'test', 'free_motion')

# The placement the fixed-Z model is trained on (the paper's D1 as printed).
FIXED_PLACEMENT = (1, 4, 9, 14, 18)


def layer_of(label: int) -> int:
    """0-based layer of a mount label 1..20."""
    return (int(label) - 1) // MOUNTS_PER_LAYER


def run_number(name: str) -> int:
    """The number of an extracted run named like `Q1234_30hz` (its kind letter, then its number,
    as `prepare` names them)."""
    digits = name[1:].split('_')[0]
    if not digits.isdigit():
        raise ValueError(f'run {name!r} has no number after its kind letter')
    return int(digits)


def one_per_layer(placement) -> bool:
    return sorted(layer_of(z) for z in placement) == list(range(LAYERS))


def trainable_placements():
    """Every one-per-layer placement that is not held out (1017 of 1024)."""
    out = []
    def rec(prefix):
        if len(prefix) == LAYERS:
            if tuple(prefix) not in HELD_OUT:
                out.append(tuple(prefix))
            return
        layer = len(prefix)
        for m in range(MOUNTS_PER_LAYER):
            rec(prefix + [layer * MOUNTS_PER_LAYER + m + 1])
    rec([])
    return out

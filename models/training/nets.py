"""The four DEnKF networks, in normalised units, with their randomness as inputs.

Every stochastic layer multiplies its output by a mask input ([B, width], values 0 or
1/(1-p), inverted dropout). All-ones masks give the deterministic network. This is how the
node drives them through ONNX Runtime (models/README.md): it draws the masks from its own
seeded stream, so torch and ONNX Runtime compute the same function for the same masks.

- Transition f_theta(x, a, f_s): state branch 7->64->128->64 and action branch 40->64->128->64,
  concatenated (128), plus the temporal embedding of the rate (TE), then 128->128->64->32->S;
  it predicts an increment, x' = x + u.
- Sensor s_xi(y, Z): the 5 IMUs' 6 normalised values plus the positional embedding (PE) of
  their mount labels, zeroed for absent IMUs, flattened (30) -> hidden -> features (F) -> O.
- Observation h_psi(x): S -> 64 -> 128 -> 64 -> O.
- Noise r_zeta(features): F -> 32 -> O; diag R = (d + 1e-3)^2 + sqrt(r^2 - 1e-3), r = 0.05.
"""
import math

import torch
from torch import nn
import torch.nn.functional as F

# Rates of the temporal embedding's rows (the paper's), nearest-row lookup.
TE_RATES_HZ = (50.0, 30.0, 10.0, 5.0)
PE_D_MODEL = 6
PE_POSITIONS = 20
TE_D_MODEL = 128
NOISE_R = 0.05
# The process-noise mask's p: mask - 1 is then +1 or -1 with equal odds (variance 1).
PROCESS_NOISE_P = 0.5


def sinusoidal_table(rows: int, d_model: int) -> torch.Tensor:
    """The transformer's sinusoidal table: [rows, d_model], sin on even, cos on odd columns."""
    pos = torch.arange(rows, dtype=torch.float64)[:, None]
    i = torch.arange(0, d_model, 2, dtype=torch.float64)
    angle = pos / torch.pow(10000.0, i / d_model)
    t = torch.zeros(rows, d_model, dtype=torch.float64)
    t[:, 0::2] = torch.sin(angle)
    t[:, 1::2] = torch.cos(angle)[:, : d_model // 2]
    return t.float()


def act(x):
    return F.leaky_relu(x, 0.01)


class Transition(nn.Module):
    """x' = x + u(x, a, TE(f_s)) + sigma * (mask_2 - 1); masks mask_0 [B,128], mask_1 [B,64]
    (dropout, p) and mask_2 [B,S] (p = 0.5: mask_2 - 1 is +-1, the process noise, whose scale
    sigma is calibrated to the one-step error after the transition stage)."""

    mask_sizes = (128, 64, 7)

    def __init__(self, state_dim=7, action_dim=40, use_te=True):
        super().__init__()
        self.use_te = use_te
        self.s1, self.s2, self.s3 = nn.Linear(state_dim, 64), nn.Linear(64, 128), nn.Linear(128, 64)
        self.a1, self.a2, self.a3 = nn.Linear(action_dim, 64), nn.Linear(64, 128), nn.Linear(128, 64)
        self.m1, self.m2 = nn.Linear(128, 128), nn.Linear(128, 64)
        self.m3, self.out = nn.Linear(64, 32), nn.Linear(32, state_dim)
        self.register_buffer('te_table', sinusoidal_table(len(TE_RATES_HZ), TE_D_MODEL))
        self.register_buffer('te_rates', torch.tensor(TE_RATES_HZ))
        self.register_buffer('sigma', torch.zeros(state_dim))

    def mask_ps(self, p):
        return (p, p, PROCESS_NOISE_P)

    def forward(self, state, action, rate_hz, mask_0, mask_1, mask_2):
        s = act(self.s3(act(self.s2(act(self.s1(state))))))
        a = act(self.a3(act(self.a2(act(self.a1(action))))))
        m = torch.cat([s, a], dim=1)
        # TE row of the nearest table rate (ties to the earlier row, as ArgMin does).
        row = torch.argmin(torch.abs(rate_hz - self.te_rates[None, :]), dim=1)
        te = self.te_table[row]
        m = m + (te if self.use_te else 0.0 * te)
        h = act(self.m1(m)) * mask_0
        h = act(self.m2(h)) * mask_1
        h = act(self.m3(h))
        return state + self.out(h) + self.sigma * (mask_2 - 1.0)


class Sensor(nn.Module):
    """(obs [B,30], imu_location [B,5], imu_present [B,5]) -> (obs_latent [B,O], features [B,F])."""

    def __init__(self, imu_slots=5, obs_dim=7, features=64, hidden=(256, 512, 256), use_pe=True):
        super().__init__()
        self.use_pe = use_pe
        self.imu_slots = imu_slots
        self.mask_sizes = (hidden[1], hidden[2])
        self.mask_ps = lambda p: (p, p)
        self.l1 = nn.Linear(6 * imu_slots, hidden[0])
        self.l2 = nn.Linear(hidden[0], hidden[1])
        self.l3 = nn.Linear(hidden[1], hidden[2])
        self.l4 = nn.Linear(hidden[2], features)
        self.out = nn.Linear(features, obs_dim)
        self.register_buffer('pe_table', sinusoidal_table(PE_POSITIONS, PE_D_MODEL))

    def forward(self, obs, imu_location, imu_present, mask_0, mask_1):
        b = obs.shape[0]
        y = obs.reshape(b, self.imu_slots, 6)
        idx = torch.clamp(imu_location - 1.0, 0.0, PE_POSITIONS - 1.0).long()
        pe = self.pe_table[idx]
        y = y + (pe if self.use_pe else 0.0 * pe)
        y = (y * imu_present[:, :, None]).reshape(b, 6 * self.imu_slots)
        h = act(self.l1(y))
        h = act(self.l2(h)) * mask_0
        h = act(self.l3(h)) * mask_1
        features = act(self.l4(h))
        return self.out(features), features


class Observation(nn.Module):
    """h(x): state [B,S] -> obs_pred [B,O]."""

    def __init__(self, state_dim=7, obs_dim=7):
        super().__init__()
        self.l1, self.l2 = nn.Linear(state_dim, 64), nn.Linear(64, 128)
        self.l3, self.out = nn.Linear(128, 64), nn.Linear(64, obs_dim)

    def forward(self, state):
        return state + self.out(act(self.l3(act(self.l2(act(self.l1(state)))))))


class Noise(nn.Module):
    """r(features): features [B,F] -> r_diag [B,O] > 0."""

    def __init__(self, features=64, obs_dim=7):
        super().__init__()
        self.l1, self.out = nn.Linear(features, 32), nn.Linear(32, obs_dim)

    def forward(self, features):
        d = self.out(act(self.l1(features)))
        return (d + 1e-3) ** 2 + math.sqrt(NOISE_R ** 2 - 1e-3)


class DenkfNets(nn.Module):
    """The four networks of one model."""

    def __init__(self, use_pe=True, use_te=True, sensor_hidden=(256, 512, 256), features=64):
        super().__init__()
        self.transition = Transition(use_te=use_te)
        self.sensor = Sensor(use_pe=use_pe, hidden=tuple(sensor_hidden), features=features)
        self.observation = Observation()
        self.noise = Noise(features=features)


def draw_masks(sizes, batch, p, generator=None, ones=False):
    """Inverted-dropout masks [batch, size] for each size: 0 with probability p (one p, or one per
    mask), else 1/(1-p)."""
    out = []
    ps = p if isinstance(p, (tuple, list)) else [p] * len(sizes)
    for size, p in zip(sizes, ps):
        if ones:
            out.append(torch.ones(batch, size))
        else:
            keep = torch.rand(batch, size, generator=generator) >= p
            out.append(keep.float() / (1.0 - p))
    return out

"""The four DEnKF networks, in normalised units, with their randomness as inputs.

Every stochastic layer multiplies its output by a mask input ([B, width], values 0 or
1/(1-p), inverted dropout). All-ones masks give the deterministic network. This is how the
node drives them through ONNX Runtime (models/README.md): it draws the masks from its own
seeded stream, so torch and ONNX Runtime compute the same function for the same masks.

The state is the tip pose (x, y, z, qx, qy, qz, qw) and, with `velocity_state`, the tip's
linear velocity (vx, vy, vz: the mean over the last sampling period) beside it: S = 10. The
sensor observes the whole state (O = S), so the node initialises the ensemble from it.

- Transition f_theta(x, a, f_s): state branch S->64->128->64 and action branch 40->64->128->64,
  concatenated (128), plus the temporal embedding of the rate (TE), then 128->128->64->32->S.
  TE is continuous in the rate: a linear map of [u, sin(k pi u), cos(k pi u)], k = 1..3, with
  u = ln(f_s / 5 Hz) / ln(10), so 7 or 20 Hz get their own embedding between the trained ones.
  Without velocity it predicts an increment, x' = x + u. With it, v' = v + u_v and the position
  integrates the new velocity over the period, p' = p + v' / f_s + u_p, q' = q + u_q.
- Sensor s_xi(y, Z): the window of the last W observations; one shared per-IMU encoder over
  [W x 6 normalised values, W presence flags, PE(label), the rate's features] (PE: the
  sinusoidal table row of the mount label, concatenated, not added), ->128->256, zero for an IMU
  absent from the window; the five encodings concatenated slot by slot (slot k is layer k in a
  one-per-layer placement; averaging them instead cost a factor of two in the sensor's error)
  with the newest pressure command (40: the IMUs tell the layers' tilts, the pressures what
  gravity cannot), then 1320->512->256->features (F)->O.
- Observation h_psi(x): S -> 64 -> 128 -> 64 -> O, as an increment on x (O = S).
- Noise r_zeta(features): F -> 32 -> O; diag R = (d + 1e-3)^2 + sqrt(r^2 - 1e-3), r = 0.05.
- Free motion g_phi(a(t - lags)): the tip position the pressure commands alone give without
  contact, from the commands in effect at fixed lags (0, 0.1, ..., 2 s: rate-independent),
  L x 40 -> 512 -> 256 -> 3 (model units). Not part of the filter: the contact score's reference
  (a push holds the arm away from it for as long as it acts). With `free_motion_std: per_step`
  a second head, 256 -> 64 -> 3 on the trunk's detached features, gives log sigma of its error
  for these commands (Gaussian NLL on the detached residual), rescaled on held-out ticks.
"""
import math

import torch
from torch import nn
import torch.nn.functional as F

PE_D_MODEL = 6
PE_POSITIONS = 20
LABEL_CODES = ('sinusoidal', 'one_hot')
TE_D_MODEL = 128
TE_HARMONICS = 3
# The rate range the continuous TE is scaled to (u = 0 at 5 Hz, 1 at 50 Hz).
TE_RATE_LOW_HZ, TE_RATE_HIGH_HZ = 5.0, 50.0
# The floor of r (model units squared). The authors' sqrt(0.05^2 - 1e-3) = 0.039 is 30 times the
# variance of a good sensor's error in normalised units: R that large makes the filter distrust
# the sensor it has.
NOISE_R_FLOOR = 1e-5
# The process-noise mask's p: mask - 1 is then +1 or -1 with equal odds (variance 1).
PROCESS_NOISE_P = 0.5
POSE_DIM = 7


def sinusoidal_table(rows: int, d_model: int) -> torch.Tensor:
    """The transformer's sinusoidal table: [rows, d_model], sin on even, cos on odd columns."""
    pos = torch.arange(rows, dtype=torch.float64)[:, None]
    i = torch.arange(0, d_model, 2, dtype=torch.float64)
    angle = pos / torch.pow(10000.0, i / d_model)
    t = torch.zeros(rows, d_model, dtype=torch.float64)
    t[:, 0::2] = torch.sin(angle)
    t[:, 1::2] = torch.cos(angle)[:, : d_model // 2]
    return t.float()


def rate_features(rate_hz):
    """[B,1] rate -> [B, 1 + 2K] smooth features of the log-rate (the continuous TE's input)."""
    u = torch.log(rate_hz / TE_RATE_LOW_HZ) / math.log(TE_RATE_HIGH_HZ / TE_RATE_LOW_HZ)
    k = torch.arange(1, TE_HARMONICS + 1, dtype=rate_hz.dtype)[None, :] * math.pi
    return torch.cat([u, torch.sin(k * u), torch.cos(k * u)], dim=1)


def act(x):
    return F.leaky_relu(x, 0.01)


class Transition(nn.Module):
    """x' = f(x, a, TE(f_s)) + sigma * (mask_2 - 1); masks mask_0 [B,128], mask_1 [B,64]
    (dropout, p) and mask_2 [B,S] (p = 0.5: mask_2 - 1 is +-1, the process noise, whose scale
    sigma is calibrated to the one-step error after the transition stage)."""

    def __init__(self, state_dim=7, action_dim=40, use_te=True):
        super().__init__()
        self.state_dim = state_dim
        self.use_te = use_te
        self.velocity = state_dim > POSE_DIM
        self.mask_sizes = (128, 64, state_dim)
        self.s1, self.s2, self.s3 = nn.Linear(state_dim, 64), nn.Linear(64, 128), nn.Linear(128, 64)
        self.a1, self.a2, self.a3 = nn.Linear(action_dim, 64), nn.Linear(64, 128), nn.Linear(128, 64)
        self.te = nn.Linear(1 + 2 * TE_HARMONICS, TE_D_MODEL)
        self.m1, self.m2 = nn.Linear(128, 128), nn.Linear(128, 64)
        self.m3, self.out = nn.Linear(64, 32), nn.Linear(32, state_dim)
        self.register_buffer('sigma', torch.zeros(state_dim))
        # Model-unit velocity -> model-unit position rate: p_n' += (v_n * vel_scale + vel_bias) / f_s.
        self.register_buffer('vel_scale', torch.zeros(3))
        self.register_buffer('vel_bias', torch.zeros(3))

    def mask_ps(self, p):
        return (p, p, PROCESS_NOISE_P)

    def learn_process_noise(self):
        """sigma becomes a parameter (under the same state-dict name, so checkpoints and the
        export are unchanged): trained in the loop instead of calibrated after the stage."""
        sigma = self.sigma.detach().clone()
        del self._buffers['sigma']
        self.sigma = nn.Parameter(sigma)

    def set_normalisation(self, state_mean, state_std):
        """vel_scale = std_v / std_p, vel_bias = mean_v / std_p (per axis)."""
        if self.velocity:
            m = torch.as_tensor(state_mean, dtype=torch.float64)
            s = torch.as_tensor(state_std, dtype=torch.float64)
            self.vel_scale.copy_((s[7:10] / s[0:3]).float())
            self.vel_bias.copy_((m[7:10] / s[0:3]).float())

    def forward(self, state, action, rate_hz, mask_0, mask_1, mask_2):
        s = act(self.s3(act(self.s2(act(self.s1(state))))))
        a = act(self.a3(act(self.a2(act(self.a1(action))))))
        m = torch.cat([s, a], dim=1)
        if self.use_te:
            m = m + self.te(rate_features(rate_hz))
        h = act(self.m1(m)) * mask_0
        h = act(self.m2(h)) * mask_1
        u = self.out(act(self.m3(h)))
        noise = self.sigma * (mask_2 - 1.0)
        if not self.velocity:
            return state + u + noise
        v_next = state[:, 7:10] + u[:, 7:10]
        p_next = state[:, 0:3] + u[:, 0:3] + (v_next * self.vel_scale + self.vel_bias) / rate_hz
        q_next = state[:, 3:7] + u[:, 3:7]
        return torch.cat([p_next, q_next, v_next, state[:, 10:] + u[:, 10:]], dim=1) + noise


class Sensor(nn.Module):
    """(obs [B,W*30], imu_location [B,5], imu_present [B,W*5], rate_hz [B,1], action [B,A]) ->
    (obs_latent [B,O], features [B,F]); W entries of the observation window, the newest last,
    `rate_hz` the rate they come at (the window spans W / f_s seconds), `action` the newest
    pressure command (the IMUs tell the layers' tilts, the pressures what gravity cannot: the
    twist about the vertical)."""

    def __init__(self, imu_slots=5, obs_dim=7, features=64, encoder=(128, 256),
                 hidden=(512, 256), use_pe=True, window=1, action_dim=40, mask_p=None,
                 label_code='sinusoidal'):
        super().__init__()
        self.action_dim = action_dim
        self.use_pe = use_pe
        self.imu_slots = imu_slots
        self.window = window
        self.mask_sizes = tuple(hidden)
        # The sensor's own dropout p when set (0: a deterministic sensor), else the model's.
        self.mask_p = mask_p
        # The label's code: the paper's sinusoidal PE row, or one-hot (a row of the identity:
        # the encoder's first layer then learns one embedding per mount).
        if label_code not in LABEL_CODES:
            raise ValueError(f'label_code {label_code!r}: one of {LABEL_CODES}')
        table = sinusoidal_table(PE_POSITIONS, PE_D_MODEL) if label_code == 'sinusoidal' \
            else torch.eye(PE_POSITIONS)
        # Per IMU: W x 6 values, W presence flags, the label's code, the rate's features.
        self.e1 = nn.Linear(7 * window + table.shape[1] + 1 + 2 * TE_HARMONICS, encoder[0])
        self.e2 = nn.Linear(encoder[0], encoder[1])
        self.l1 = nn.Linear(imu_slots * encoder[1] + action_dim, hidden[0])
        self.l2 = nn.Linear(hidden[0], hidden[1])
        self.l3 = nn.Linear(hidden[1], features)
        self.out = nn.Linear(features, obs_dim)
        self.register_buffer('pe_table', table)

    def mask_ps(self, p):
        q = p if self.mask_p is None else self.mask_p
        return (q, q)

    def forward(self, obs, imu_location, imu_present, rate_hz, action, mask_0, mask_1):
        b, w, n = obs.shape[0], self.window, self.imu_slots
        present = imu_present.reshape(b, w, n).transpose(1, 2)          # [B,5,W]
        y = obs.reshape(b, w, n, 6).transpose(1, 2) * present[..., None]  # [B,5,W,6]
        idx = torch.clamp(imu_location - 1.0, 0.0, PE_POSITIONS - 1.0).long()
        pe = self.pe_table[idx]
        pe = pe if self.use_pe else 0.0 * pe
        imu = torch.clamp(present.sum(dim=2, keepdim=True), max=1.0)    # [B,5,1] in the window
        rate = rate_features(rate_hz)[:, None, :].expand(b, n, 1 + 2 * TE_HARMONICS)
        z = torch.cat([y.reshape(b, n, w * 6), present, pe, rate], dim=2) * imu
        enc = act(self.e2(act(self.e1(z)))) * imu                        # [B,5,H] per IMU
        h = torch.cat([enc.reshape(b, n * enc.shape[2]), action], dim=1)  # slot by slot
        # No masks (None): the deterministic network (a sensor trained with p = 0 is exported so).
        h = act(self.l1(h))
        h = h if mask_0 is None else h * mask_0
        h = act(self.l2(h))
        h = h if mask_1 is None else h * mask_1
        features = act(self.l3(h))
        return self.out(features), features


class Unmasked(nn.Module):
    """A module whose masks are all ones (p = 0) as a graph without mask inputs: fewer inputs
    (ONNX Runtime's Rust binding keeps at most six on the stack) and no multiplications by one."""

    def __init__(self, module, masks):
        super().__init__()
        self.module = module
        self.masks = masks

    def forward(self, *inputs):
        return self.module(*inputs, *([None] * self.masks))


class Observation(nn.Module):
    """h(x): state [B,S] -> obs_pred [B,O], an increment on the state (O = S). The increment
    starts at zero (h = identity: the sensor predicts the state); end-to-end training learns it."""

    def __init__(self, state_dim=7, obs_dim=7):
        super().__init__()
        self.l1, self.l2 = nn.Linear(state_dim, 64), nn.Linear(64, 128)
        self.l3, self.out = nn.Linear(128, 64), nn.Linear(64, obs_dim)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, state):
        return state + self.out(act(self.l3(act(self.l2(act(self.l1(state)))))))


NOISE_FORMS = ('square', 'calibrated')
# The calibrated form's learned factor on r0 stays within exp(+-NOISE_LOG_RANGE) (20x either way).
NOISE_LOG_RANGE = 3.0


class Noise(nn.Module):
    """r(features): features [B,F] -> r_diag [B,O] > 0.

    form 'square': r = (d + 1e-3)^2 + floor, d free (the paper's form; its scale has to be found
    by the NLL from the initial weights, which 800 steps do not do: median r came out 100x the
    sensor's squared error). form 'calibrated': r = r0 * exp(c tanh(d)) + floor, r0 [O] the
    sensor's per-axis mean squared error on held-out time (set by the trainer), the factor
    starting at 1 (zero last layer) and bounded by exp(+-c)."""

    def __init__(self, features=64, obs_dim=7, form='square'):
        super().__init__()
        if form not in NOISE_FORMS:
            raise ValueError(f'noise form {form!r}: not one of {NOISE_FORMS}')
        self.form = form
        self.l1, self.out = nn.Linear(features, 32), nn.Linear(32, obs_dim)
        if form == 'calibrated':
            nn.init.zeros_(self.out.weight)
            nn.init.zeros_(self.out.bias)
            self.register_buffer('r0', torch.ones(obs_dim))

    def forward(self, features):
        d = self.out(act(self.l1(features)))
        if self.form == 'calibrated':
            return self.r0 * torch.exp(NOISE_LOG_RANGE * torch.tanh(d)) + NOISE_R_FLOOR
        return (d + 1e-3) ** 2 + NOISE_R_FLOOR


class FreeMotion(nn.Module):
    """g(commands [B, L*40], normalised lag by lag) -> position [B, 3] (model units); with
    `per_step_std`, also its expected error std [B, 3] (model units) for these commands: a few
    hundred ms after a command changes the arm is in transit and g errs several times more than
    at rest, so one constant std either hides pushes at rest or flags transits."""

    def __init__(self, lags, action_dim=40, hidden=(512, 256), per_step_std=False):
        super().__init__()
        self.lags_s = tuple(float(v) for v in lags)
        self.per_step_std = bool(per_step_std)
        self.l1 = nn.Linear(len(self.lags_s) * action_dim, hidden[0])
        self.l2 = nn.Linear(hidden[0], hidden[1])
        self.out = nn.Linear(hidden[1], 3)
        self.register_buffer('residual_std', torch.ones(3))
        if self.per_step_std:
            # log sigma from the trunk's features (detached: the std head does not move g).
            self.s1 = nn.Linear(hidden[1], 64)
            self.s_out = nn.Linear(64, 3)
            # Per-axis factor fitted on held-out ticks so that e^2 / sigma^2 averages 1.
            self.register_buffer('std_scale', torch.ones(3))

    def trunk(self, commands):
        return act(self.l2(act(self.l1(commands))))

    def position_and_std(self, commands):
        """(position [B,3], sigma [B,3]): sigma = std_scale * exp(s(features)), bounded."""
        h = self.trunk(commands)
        log_sigma = self.s_out(act(self.s1(h.detach())))
        sigma = self.std_scale * torch.exp(torch.clamp(log_sigma, -7.0, 3.0))
        return self.out(h), sigma

    def forward(self, commands):
        if self.per_step_std:
            return self.position_and_std(commands)
        return self.out(self.trunk(commands))


class DenkfNets(nn.Module):
    """The four networks of one model."""

    def __init__(self, use_pe=True, use_te=True, velocity_state=True, features=64,
                 encoder=(128, 256), sensor_hidden=(512, 256), obs_window=1,
                 sensor_mask_p=None, free_motion_lags=None, label_code='sinusoidal',
                 noise_form='square', free_motion_std=False):
        super().__init__()
        s = POSE_DIM + (3 if velocity_state else 0)
        self.state_dim = s
        self.transition = Transition(state_dim=s, use_te=use_te)
        self.sensor = Sensor(obs_dim=s, use_pe=use_pe, features=features,
                             encoder=tuple(encoder), hidden=tuple(sensor_hidden),
                             window=obs_window, mask_p=sensor_mask_p, label_code=label_code)
        self.obs_window = obs_window
        self.observation = Observation(state_dim=s, obs_dim=s)
        self.noise = Noise(features=features, obs_dim=s, form=noise_form)
        self.free_motion = (FreeMotion(free_motion_lags, per_step_std=free_motion_std)
                            if free_motion_lags else None)

    @staticmethod
    def from_config(c):
        return DenkfNets(use_pe=c['use_pe'], use_te=c['use_te'],
                         velocity_state=c.get('velocity_state', True),
                         features=c.get('features', 64),
                         encoder=c.get('sensor_encoder', (128, 256)),
                         sensor_hidden=c.get('sensor_hidden', (512, 256)),
                         obs_window=c.get('obs_window', 1),
                         sensor_mask_p=c.get('sensor_mask_p'),
                         free_motion_lags=c.get('free_motion_lags_s'),
                         label_code=c.get('label_code', 'sinusoidal'),
                         noise_form=c.get('noise_form', 'square'),
                         free_motion_std=c.get('free_motion_std') == 'per_step')


def convert_label_code(state, window):
    """A state dict of a sinusoidal-PE model as the same function with one-hot labels: the
    encoder's PE columns W_pe become W_pe @ table^T, one column per label (exact, so training
    continues from where the other model stopped with the label embedding set free)."""
    state = dict(state)
    table = sinusoidal_table(PE_POSITIONS, PE_D_MODEL)
    w = state['sensor.e1.weight']
    first = 7 * window                                # W x 6 values, W presence flags
    pe = w[:, first:first + PE_D_MODEL]
    state['sensor.e1.weight'] = torch.cat([w[:, :first], pe @ table.T,
                                           w[:, first + PE_D_MODEL:]], dim=1)
    state['sensor.pe_table'] = torch.eye(PE_POSITIONS)
    return state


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

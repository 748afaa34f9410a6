"""The paper's baselines as differentiable filters in torch, on the DEnKF's four modules, for
their end-to-end training (`end_to_end_filter` in a config). Each returns the same per-step
tensors as `enkf.filter_window`, so the losses and the validation are one code path.

dEKF, the node's `estimator: dekf` (src/filter/ekf.rs), batched over B windows:
    mu- = f(mu),  F = df/dx at mu            (deterministic transition; autograd Jacobian)
    Q   = Cov_E[f~(mu)]                       (E draws of the stochastic transition at mu:
                                               dropout masks and the learned process noise)
    P-  = F P F^T + Q
    H   = dh/dx at mu-,  y = s(obs),  R = diag(r(features))
    S   = H P- H^T + R,  K = P- H^T S^-1      (Cholesky solve)
    mu  = mu- + K (y - h(mu-)),  P = (I - K H) P- (I - K H)^T + K R K^T   (Joseph form)
The node computes F and H by central differences of the ONNX graphs; export checks them
against torch's autograd (manifest `checks.jacobians`).

DPF, the node's `estimator: dpf` (src/filter/particle.rs), N particles with log-weights:
    x_j   <- f~(x_j)                          (stochastic transition, learned process noise)
    log w_j += -1/2 sum_k (y_k - h(x_j)_k)^2 / r_k - 1/2 sum_k log r_k   (learned likelihood)
    xhat  = sum_j w_j x_j                     (the estimate, differentiable in w)
    soft resampling (Karkus et al. 2018): ancestors a_j ~ q = alpha w + (1 - alpha) / N,
    x_j <- x_{a_j},  w_j <- w_{a_j} / q_{a_j}, normalised
The weights after resampling carry the gradient across steps (alpha = 1 is plain resampling,
where it stops). The node resamples at every update with uniform weights afterwards and a
regularisation kernel (alpha = 1 plus jitter): training's alpha < 1 is its gradient path only.
"""
import torch

from .enkf import initial_members, run_members


def start_moments(state0, b, s, start_error, initial_spread):
    """(mu [B,S], P [B,S,S]) of the start: around x_0 with the start error (as
    `filter_window` draws its members)."""
    if start_error is None:
        sd = torch.full((s,), float(initial_spread))
        mu = state0
    else:
        sd = start_error
        mu = state0 + start_error * torch.randn(b, s)
    p = torch.diag_embed((sd ** 2).expand(b, s)).clone()
    return mu, p


def batched_jacobian(fn, x):
    """[B,O,S] Jacobians of a row-wise function fn([B,S]) -> [B,O] at x, differentiable (the
    rows are independent, so the Jacobian of the summed output per output row is exact)."""
    with torch.enable_grad():          # also under validation's no_grad
        x = x if x.requires_grad else x.detach().requires_grad_(True)
        y = fn(x)
        rows = []
        for k in range(y.shape[1]):
            (g,) = torch.autograd.grad(y[:, k].sum(), x, create_graph=torch.is_grad_enabled(),
                                       retain_graph=True)
            rows.append(g)
    return y, torch.stack(rows, dim=1)


def sensor_once(nets, p, b, obs_k, labels, present_k, rate, action_k, stochastic):
    """(y [B,O], r_diag [B,O]) of one tick: the sensor's mean over E = 1 draws (the shipped
    sensor is deterministic) and the noise model on its features."""
    y, features = run_members(nets.sensor, p, b, 1, obs_k, labels, present_k, rate, action_k,
                              stochastic=stochastic)
    r = run_members(nets.noise, p, b, 1, features)
    return y[:, 0], r[:, 0]


def ekf_window(nets, batch, samples, p, initial_spread=0.1, stochastic=True, start_error=None):
    """The dEKF over a window (batch as `filter_window`'s); `samples` draws of the stochastic
    transition give Q at each step."""
    state, obs, present, action, labels, rate = batch
    b, length, _ = obs.shape
    s = state.shape[2]
    mu, cov = start_moments(state[:, 0], b, s, start_error, initial_spread)
    eye = torch.eye(s).expand(b, s, s)
    outs = {'xhat': [], 'f_mean': [], 's_mean': [], 'hf_mean': []}
    t, h = nets.transition, nets.observation
    for k in range(length):
        a_k = action[:, k]
        # Q from E stochastic draws at mu (the node's probe batch).
        draws = run_members(t, p, b, samples, mu[:, None].expand(b, samples, s),
                            a_k[:, None].expand(b, samples, -1),
                            rate[:, None].expand(b, samples, 1), stochastic=stochastic)
        anomalies = draws - draws.mean(dim=1, keepdim=True)
        q = anomalies.transpose(1, 2) @ anomalies / (samples - 1)
        mu, f = batched_jacobian(
            lambda x: run_members(t, p, b, 1, x, a_k, rate, stochastic=False)[:, 0], mu)
        cov = f @ cov @ f.transpose(1, 2) + q
        hx, hj = batched_jacobian(h, mu)
        y, r = sensor_once(nets, p, b, obs[:, k], labels, present[:, k], rate, action[:, k],
                           stochastic)
        outs['f_mean'].append(mu)
        outs['hf_mean'].append(hx)
        outs['s_mean'].append(y)
        ph = cov @ hj.transpose(1, 2)                          # P- H^T
        s_cov = hj @ ph + torch.diag_embed(r)                 # S = H P- H^T + R
        chol = torch.linalg.cholesky(s_cov)
        gain = torch.cholesky_solve(ph.transpose(1, 2), chol).transpose(1, 2)   # K = P- H^T S^-1
        mu = mu + (gain @ (y - hx)[..., None])[..., 0]
        ikh = eye - gain @ hj
        cov = ikh @ cov @ ikh.transpose(1, 2) + gain @ torch.diag_embed(r) @ gain.transpose(1, 2)
        cov = 0.5 * (cov + cov.transpose(1, 2))
        outs['xhat'].append(mu)
    return {k: torch.stack(v, dim=1) for k, v in outs.items()}


def soft_resample(x, logw, alpha):
    """Soft resampling of particles x [B,N,S] with normalised log-weights [B,N]: ancestors from
    q = alpha w + (1 - alpha) / N, new log-weights log(w_a / q_a), normalised."""
    b, n, _ = x.shape
    w = logw.exp()
    q = alpha * w + (1.0 - alpha) / n
    idx = torch.multinomial(q.detach(), n, replacement=True)              # [B,N]
    x_new = torch.gather(x, 1, idx[..., None].expand_as(x))
    logw_new = torch.gather(logw, 1, idx) - torch.log(torch.gather(q, 1, idx))
    return x_new, logw_new - torch.logsumexp(logw_new, dim=1, keepdim=True)


def pf_window(nets, batch, particles, p, alpha=0.5, initial_spread=0.1, stochastic=True,
              start_error=None):
    """The DPF over a window (batch as `filter_window`'s) with N = `particles`."""
    state, obs, present, action, labels, rate = batch
    b, length, _ = obs.shape
    n = particles
    x = initial_members(state, n, start_error, initial_spread)
    logw = torch.full((b, n), -torch.log(torch.tensor(float(n))))
    outs = {'xhat': [], 'f_mean': [], 's_mean': [], 'hf_mean': []}
    for k in range(length):
        a_k = action[:, k:k + 1, :].expand(b, n, -1)
        r_k = rate[:, None, :].expand(b, n, 1)
        x = run_members(nets.transition, p, b, n, x, a_k, r_k, stochastic=stochastic)
        hx = run_members(nets.observation, p, b, n, x)
        y, r = sensor_once(nets, p, b, obs[:, k], labels, present[:, k], rate, action[:, k],
                           stochastic)
        w = logw.exp()
        outs['f_mean'].append((w[..., None] * x).sum(dim=1))
        outs['hf_mean'].append((w[..., None] * hx).sum(dim=1))
        outs['s_mean'].append(y)
        loglik = -0.5 * (((y[:, None] - hx) ** 2) / r[:, None]).sum(-1) \
            - 0.5 * torch.log(r).sum(-1, keepdim=True)
        logw = logw + loglik
        logw = logw - torch.logsumexp(logw, dim=1, keepdim=True)
        outs['xhat'].append((logw.exp()[..., None] * x).sum(dim=1))
        x, logw = soft_resample(x, logw, alpha)
    return {k: torch.stack(v, dim=1) for k, v in outs.items()}

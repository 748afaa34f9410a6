"""The differentiable DEnKF step in torch (paper eqs. 3-10), batched over windows.

Shapes: B windows, E members, S state, O observation. The node does the same in Rust
(src/filter): predict through f, then HX = h(X), Y~ = s(y), R = diag(mean_e r), and
    A = X - mean(X),  HA = HX - mean(HX)
    S = HA HA^T / (E-1) + R,  K = A HA^T S^-1 / (E-1),  X <- X + K (Y~ - HX).
S is solved by Cholesky (never inverted).
"""
import torch

from .nets import draw_masks


def run_members(module, masks_p, b, e, *inputs, stochastic=True):
    """Applies `module` to B*E rows with fresh masks; inputs are [B, E, .]."""
    flat = [x.reshape(b * e, -1) for x in inputs]
    masks = draw_masks(module.mask_sizes, b * e, module.mask_ps(masks_p), ones=not stochastic) \
        if hasattr(module, 'mask_sizes') else []
    out = module(*flat, *masks)
    if isinstance(out, tuple):
        return tuple(o.reshape(b, e, -1) for o in out)
    return out.reshape(b, e, -1)


def enkf_update(x, hx, y, r_diag):
    """x [B,E,S], hx [B,E,O], y [B,E,O] (perturbed observations), r_diag [B,O] -> x [B,E,S]."""
    e = x.shape[1]
    a = x - x.mean(dim=1, keepdim=True)                 # A, ensemble anomalies
    ha = hx - hx.mean(dim=1, keepdim=True)              # HA
    s = ha.transpose(1, 2) @ ha / (e - 1) + torch.diag_embed(r_diag)   # S = HA^T HA/(E-1) + R
    pxy = a.transpose(1, 2) @ ha / (e - 1)              # P_xy = A HA^T / (E-1), [B,S,O]
    innovation = (y - hx).transpose(1, 2)               # Y~ - HX, [B,O,E]
    chol = torch.linalg.cholesky(s)
    gain_innov = pxy @ torch.cholesky_solve(innovation, chol)   # K (Y~ - HX), [B,S,E]
    return x + gain_innov.transpose(1, 2)


def initial_members(state, e, start_error=None, initial_spread=0.1):
    """[B,E,S] members (or particles) around the first truth x_0 of `state` [B,L+1,S]: spread
    by `initial_spread`, or with `start_error` ([S]) around x_0 plus an error of that size drawn
    per window, spread by it."""
    b, s = state.shape[0], state.shape[2]
    if start_error is None:
        return state[:, 0:1, :] + initial_spread * torch.randn(b, e, s)
    return (state[:, 0:1, :] + start_error * torch.randn(b, 1, s)
            + start_error * torch.randn(b, e, s))


def filter_window(nets, batch, ensemble, p, initial_spread=0.1, stochastic=True,
                  start_error=None):
    """Runs the DEnKF over a window; returns the per-step tensors for the losses.

    batch: (state [B,L+1,S], obs [B,L,30], present [B,L,5], action [B,L,A], labels [B,5],
    rate [B,1]). The ensemble starts around the first truth x_0, or with `start_error` ([S],
    a standard deviation per state row) around x_0 plus an error of that size drawn per window,
    members spread by it: as the node starts, around a sensor output that errs (from the truth
    alone, the loss of a short window rewards trusting the transition over the sensor).
    """
    state, obs, present, action, labels, rate = batch
    b, length, _ = obs.shape
    e = ensemble
    x = initial_members(state, e, start_error, initial_spread)
    outs = {'xhat': [], 'f_mean': [], 's_mean': [], 'hf_mean': []}
    for k in range(length):
        a_k = action[:, k:k + 1, :].expand(b, e, -1)
        r_k = rate[:, None, :].expand(b, e, 1)
        x = run_members(nets.transition, p, b, e, x, a_k, r_k, stochastic=stochastic)
        hx = run_members(nets.observation, p, b, e, x)
        y_k = obs[:, k:k + 1, :].expand(b, e, -1)
        loc = labels[:, None, :].expand(b, e, -1)
        pres = present[:, k:k + 1, :].expand(b, e, -1)
        y_tilde, features = run_members(nets.sensor, p, b, e, y_k, loc, pres, r_k, a_k,
                                        stochastic=stochastic)
        r_diag = run_members(nets.noise, p, b, e, features).mean(dim=1)
        outs['f_mean'].append(x.mean(dim=1))
        outs['hf_mean'].append(hx.mean(dim=1))
        outs['s_mean'].append(y_tilde.mean(dim=1))
        x = enkf_update(x, hx, y_tilde, r_diag)
        outs['xhat'].append(x.mean(dim=1))
    return {k: torch.stack(v, dim=1) for k, v in outs.items()}

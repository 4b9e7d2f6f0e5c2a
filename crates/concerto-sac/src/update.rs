//! The SAC gradient step (Haarnoja et al. 2018; ConcertoRL §3.1–3.2, §4.1), for a group of agents
//! of one shape at once, written top to bottom CleanRL-style in [`step`]. Each agent keeps its own
//! weights, optimiser state, temperature, replay and random streams; the group only shares the
//! passes (a leading experiment axis: one loop over the networks per layer). A solo
//! [`Sac::update`] is a group of one.

use std::borrow::Cow;
use std::sync::OnceLock;

use rand::Rng;
use rand_distr::StandardNormal;

use crate::agent::{Sac, UpdateStats};
use crate::optim::FlatOptimizer;
use crate::pass::ActorNet;
use crate::pass::mlp::{MlpTape, StackedMlp};
use crate::pass::squash::{LogStdRange, Squashed, squash, squash_backward};
use crate::pass::stack::{CriticShape, stack_actor, unstack_actor};
use crate::rng::{STREAM_UPDATE, stream_rng};
use crate::{ActorSpec, SacError};

fn normals(rng: &mut impl Rng, n: usize) -> Vec<f32> {
    (0..n)
        .map(|_| rng.sample::<f32, _>(StandardNormal))
        .collect()
}

/// `Err(Diverged)` if `loss` or any gradient is not finite.
fn diverged(what: &str, loss: f32, grads: &[f32]) -> Result<(), SacError> {
    if loss.is_finite() && grads.iter().all(|g| g.is_finite()) {
        Ok(())
    } else {
        Err(SacError::Diverged(format!(
            "{what} loss {loss} or its gradient is not finite"
        )))
    }
}

/// The twin critics' input `[s, a]` of every experiment, twice (critic 1 and 2 are networks
/// `2e` and `2e + 1` of the stack): `[2E, B, obs + act]`.
pub(crate) fn twin_input(obs: &[f32], act: &[f32], rows: usize, od: usize, ad: usize) -> Vec<f32> {
    let e = obs.len() / (rows * od);
    let mut x = Vec::with_capacity(2 * e * rows * (od + ad));
    for k in 0..e {
        for _twin in 0..2 {
            for r in 0..rows {
                let i = k * rows + r;
                x.extend_from_slice(&obs[i * od..(i + 1) * od]);
                x.extend_from_slice(&act[i * ad..(i + 1) * ad]);
            }
        }
    }
    x
}

/// What one agent draws for its update: minibatch (into its `batch`) and the two ε ~ N(0, I) of the
/// reparameterisation trick, from this update's own seeded stream.
struct Draw {
    eps_next: Vec<f32>,
    eps_pi: Vec<f32>,
    alpha: f32,
    /// `γ (1 − d)` per row.
    not_done_gamma: Vec<f32>,
}

/// One gradient step for each agent of `group` (all ready, all of one shape: checked by the
/// caller, [`Sac::update_group`]). Per agent: `Ok(stats)`, or `Err(Diverged)` if a loss or gradient
/// was not finite (then nothing was stepped if it was the critics', the critics only if it was the
/// actor's, as for a solo update).
pub(crate) fn step(group: &mut [&mut Sac]) -> Result<Vec<Result<UpdateStats, SacError>>, SacError> {
    let e = group.len();
    let first = &group[0];
    let (b, od, ad) = (first.cfg.batch_size, first.obs_dim, first.act_dim);
    let threads = first.threads;
    let spec = first.spec.clone();
    let critic_shape = CriticShape::new(od + ad, &first.cfg.critic_hidden);
    let dims = Dims::whole(b, od, ad);
    let range = LogStdRange::of(&spec);

    // Minibatch B ~ D (uniform) and the noise of every agent.
    let draws: Vec<Draw> = group
        .iter_mut()
        .map(|s| {
            let mut rng = stream_rng(s.cfg.seed, STREAM_UPDATE, s.updates + s.skipped);
            s.replay.sample_into(b, &mut rng, &mut s.batch);
            let eps_next = normals(&mut rng, b * ad);
            let eps_pi = normals(&mut rng, b * ad);
            let gamma = s.cfg.gamma as f32;
            Draw {
                eps_next,
                eps_pi,
                alpha: s.log_alpha[0].exp(),
                not_done_gamma: s.batch.done.iter().map(|d| gamma * (1.0 - d)).collect(),
            }
        })
        .collect();
    // One slice copy per agent, not a `flat_map(..).copied()` (element by element).
    let obs = group
        .iter()
        .map(|s| s.batch.obs.as_slice())
        .collect::<Vec<_>>()
        .concat();
    let act = group
        .iter()
        .map(|s| s.batch.act.as_slice())
        .collect::<Vec<_>>()
        .concat();
    let next_obs = group
        .iter()
        .map(|s| s.batch.next_obs.as_slice())
        .collect::<Vec<_>>()
        .concat();
    let actor_w: Vec<&[f32]> = group.iter().map(|s| s.actor_w.as_slice()).collect();
    let critic_w: Vec<&[f32]> = group.iter().map(|s| s.critic_w.as_slice()).collect();
    let target_w: Vec<&[f32]> = group.iter().map(|s| s.target_w.as_slice()).collect();
    let actor = stack_actor(&spec, &actor_w);
    let critic = critic_shape.stack(&critic_w);
    let target = critic_shape.stack(&target_w);

    // What the critic half reads of each agent (its rewards) and the one thing it changes (its
    // critic weights and their optimiser).
    let (mut critics, rew): (Vec<CriticState>, Vec<&[f32]>) = group
        .iter_mut()
        .map(|s| {
            let s = &mut **s;
            (
                CriticState {
                    w: &mut s.critic_w,
                    opt: &mut s.critic_opt,
                },
                s.batch.rew.as_slice(),
            )
        })
        .unzip();
    let alphas: Vec<f32> = draws.iter().map(|d| d.alpha).collect();

    // Steps 1 and 2 in one pass over row shares (a row's target is needed by that row's critic
    // loss only), the shares' sums added in share order (one share is the whole minibatch).
    // A share's next-state actor pass sits in a cell that whoever gets there first fills: the
    // actor half fills it before its own work when it runs beside this one, which evens out
    // the two (by the multiply-adds of their matmuls, 6.2 M against 5.6 M instead of 7.0 M
    // against 4.9 M: docs/performance.md). A cell's value is the same whoever computes it.
    let next_of = |r0: usize, r1: usize| {
        let n = r1 - r0;
        let next_obs = rows_of(&next_obs, e, b, od, r0, r1);
        let (out_next, _) = actor.forward(&next_obs, n);
        let next: Vec<Squashed> = out_next
            .chunks_exact(n * 2 * ad)
            .zip(&draws)
            .map(|(o, d)| squash(o, &d.eps_next[r0 * ad..r1 * ad], ad, range))
            .collect();
        let next_a = next
            .iter()
            .map(|s| s.action.as_slice())
            .collect::<Vec<_>>()
            .concat();
        let x = twin_input(&next_obs, &next_a, n, od, ad);
        NextPass { next, x }
    };
    let critic_share_of = |(r0, r1): (usize, usize)| TargetCells {
        rows: (r0, r1),
        next: OnceLock::new(),
    };
    let fill = |c: &TargetCells| {
        c.next.get_or_init(|| next_of(c.rows.0, c.rows.1));
    };
    let critic_half = |cells: &[TargetCells]| {
        let sums = over_shares(cells, |c| {
            let (r0, r1) = c.rows;
            let n = r1 - r0;
            let x = twin_input(
                &rows_of(&obs, e, b, od, r0, r1),
                &rows_of(&act, e, b, ad, r0, r1),
                n,
                od,
                ad,
            );
            let (q, tape) = critic.forward(x, n);

            // 1. Soft TD target, no gradient:
            //    y = r + γ (1 − d) [ min_j Q̄_j(s', a') − α log π(a'|s') ],  a' ~ π(·|s').
            let next = c.next.get_or_init(|| next_of(r0, r1));
            let (q_next, _) = target.forward(next.x.clone(), n);
            let y: Vec<Vec<f32>> = (0..e)
                .map(|k| {
                    let d = &draws[k];
                    (0..n)
                        .map(|r| {
                            let min_q = q_next[2 * k * n + r].min(q_next[(2 * k + 1) * n + r]);
                            let next_v = min_q - d.alpha * next.next[k].logp[r];
                            rew[k][r0 + r] + d.not_done_gamma[r0 + r] * next_v
                        })
                        .collect()
                })
                .collect();

            // 2. Critic loss J_Q(θ) = Σ_j E[(Q_θj(s, a) − y)²]; one optimiser step on θ per
            //    agent (below, on the shares' summed gradient).
            critic_loss_gradients(&critic, &critic_shape, q, &tape, &y, &Dims { b: n, ..dims })
        })?;
        Ok::<_, SacError>(add_shares(sums))
    };

    // 3. Actor loss J_π(φ) = E[α log π_φ(ã|s) − min_j Q_θj(s, ã)], ã = tanh(μ + σ ε), through
    //    the critics `scorer` held constant; one optimiser step on φ per agent (below).
    let actor_half = |shares: &[(usize, usize)], scorer: &StackedMlp| {
        let sums = over_shares(shares, |&(r0, r1)| {
            let eps_pi: Vec<&[f32]> = draws.iter().map(|d| &d.eps_pi[r0 * ad..r1 * ad]).collect();
            let dims = Dims { b: r1 - r0, ..dims };
            let obs = rows_of(&obs, e, b, od, r0, r1);
            actor_gradients(&spec, &actor, scorer, &obs, &eps_pi, &alphas, &dims)
        })?;
        Ok::<_, SacError>(ActorSums::of(sums))
    };

    let (critic_loss, mut out, ap) = match threads {
        // One thread: the actor is scored by the critics this update just stepped (the order
        // of CleanRL and Spinning Up), the whole minibatch in one share.
        1 => {
            let (loss, grads) = critic_half(&[critic_share_of((0, b))])?;
            let out = step_critics(&mut critics, &loss, &grads);
            let critic_w: Vec<&[f32]> = critics.iter().map(|c| c.w.as_slice()).collect();
            let ap = actor_half(&[(0, b)], &critic_shape.stack(&critic_w))?;
            (loss, out, ap)
        }
        // Several: the critic half (with its optimiser step) and the actor half run at once,
        // the actor scored by the critics as they were before this update's step, so neither
        // waits for the other. Each half has ⌈N/2⌉ or ⌊N/2⌋ threads of row shares: at N = 2
        // both are whole-minibatch passes, with no weight packed twice and one join per update
        // (docs/performance.md).
        n => {
            let cells: Vec<TargetCells> = row_shares(b, n.div_ceil(2))
                .into_iter()
                .map(critic_share_of)
                .collect();
            let (critic_sums, actor_sums) = rayon::join(
                || {
                    let (loss, grads) = critic_half(&cells)?;
                    let out = step_critics(&mut critics, &loss, &grads);
                    Ok::<_, SacError>((loss, out))
                },
                || {
                    cells.iter().for_each(fill);
                    actor_half(&row_shares(b, n / 2), &critic)
                },
            );
            let (loss, out) = critic_sums?;
            (loss, out, actor_sums?)
        }
    };

    for (k, s) in group.iter_mut().enumerate() {
        if out[k].is_err() {
            continue;
        }
        let alpha = draws[k].alpha;
        out[k] = (|| {
            diverged("actor", ap.loss[k], &ap.grads[k])?;
            s.actor_opt.step(&mut s.actor_w, &ap.grads[k]);
            s.policy = None;

            // 4. Temperature J(α) = E[−α (log π(ã|s) + H̄)] (CleanRL form), on log α:
            //    ∂J/∂log α = −α (E[log π] + H̄).
            let mean_logp = ap.logp_sum[k] / b as f32;
            diverged("log π", mean_logp, &[])?;
            if s.cfg.learn_alpha {
                let g = -alpha * (mean_logp + s.cfg.target_entropy as f32);
                s.alpha_opt.step(&mut s.log_alpha, &[g]);
            }

            // 5. Polyak averaging θ̄ ← τ θ + (1 − τ) θ̄.
            let tau = s.cfg.tau as f32;
            for (t, c) in s.target_w.iter_mut().zip(&s.critic_w) {
                *t = (1.0 - tau) * *t + tau * c;
            }
            Ok(UpdateStats {
                critic_loss: critic_loss[k],
                actor_loss: ap.loss[k],
                alpha,
                entropy: -mean_logp,
                q_mean: ap.q_mean[k],
            })
        })();
    }
    Ok(out)
}

/// A share's next-state actor pass: `a' ~ π(·|s')` with `log π(a'|s')`, and the target critics'
/// input `[s', a']`, `[2E, rows, obs + act]` ([`twin_input`]).
struct NextPass {
    next: Vec<Squashed>,
    x: Vec<f32>,
}

/// A critic share's rows and the piece of its TD target that either half may compute.
struct TargetCells {
    rows: (usize, usize),
    next: OnceLock<NextPass>,
}

/// One agent's critic weights and their optimiser.
struct CriticState<'a> {
    w: &'a mut Vec<f32>,
    opt: &'a mut FlatOptimizer,
}

/// One optimiser step of each agent's critics on the summed gradient, unless its loss or
/// gradient is not finite (then `Err(Diverged)` and nothing stepped).
fn step_critics(
    critics: &mut [CriticState],
    loss: &[f32],
    grads: &[Vec<f32>],
) -> Vec<Result<UpdateStats, SacError>> {
    let mut out = Vec::with_capacity(critics.len());
    for (k, c) in critics.iter_mut().enumerate() {
        let ok = diverged("critic", loss[k], &grads[k]);
        if ok.is_ok() {
            c.opt.step(c.w, &grads[k]);
        }
        out.push(ok.map(|_| UpdateStats::default()));
    }
    out
}

/// Rows `0..b` in `threads` contiguous shares (at most `b`, at least one).
pub(crate) fn row_shares(b: usize, threads: usize) -> Vec<(usize, usize)> {
    let n = threads.clamp(1, b.max(1));
    (0..n).map(|i| (i * b / n, (i + 1) * b / n)).collect()
}

/// `f(item)` for every share (its rows, or a critic share's cells), on the rayon pool when
/// there are several, in share order.
fn over_shares<I: Sync, T: Send>(
    shares: &[I],
    f: impl Fn(&I) -> Result<T, SacError> + Sync,
) -> Result<Vec<T>, SacError> {
    use rayon::prelude::*;
    if let [one] = shares {
        return Ok(vec![f(one)?]);
    }
    shares.par_iter().map(&f).collect()
}

/// Rows `r0..r1` of each of the `e` agents of a stacked `[e, b, width]` array (borrowed when that
/// is all of it: one share copies nothing).
fn rows_of(v: &[f32], e: usize, b: usize, width: usize, r0: usize, r1: usize) -> Cow<'_, [f32]> {
    if r0 == 0 && r1 == b {
        return Cow::Borrowed(v);
    }
    let mut out = Vec::with_capacity(e * (r1 - r0) * width);
    for k in 0..e {
        out.extend_from_slice(&v[(k * b + r0) * width..(k * b + r1) * width]);
    }
    Cow::Owned(out)
}

/// `a += b`, elementwise.
fn add_into(a: &mut [f32], b: &[f32]) {
    for (x, y) in a.iter_mut().zip(b) {
        *x += y;
    }
}

/// The shares' per-agent (loss, gradient) summed in share order (the first share is the start, so
/// one share is returned as it is).
fn add_shares(shares: Vec<(Vec<f32>, Vec<Vec<f32>>)>) -> (Vec<f32>, Vec<Vec<f32>>) {
    let mut it = shares.into_iter();
    let (mut loss, mut grads) = it.next().unwrap_or_default();
    for (l, g) in it {
        add_into(&mut loss, &l);
        for (a, b) in grads.iter_mut().zip(&g) {
            add_into(a, b);
        }
    }
    (loss, grads)
}

/// The actor passes of the shares, summed per agent.
struct ActorSums {
    loss: Vec<f32>,
    q_mean: Vec<f32>,
    /// `Σ log π(ã|s)` over the minibatch's rows.
    logp_sum: Vec<f32>,
    grads: Vec<Vec<f32>>,
}

impl ActorSums {
    fn of(shares: Vec<ActorPass>) -> ActorSums {
        let mut it = shares.into_iter().map(|p| {
            let logp_sum = p.pi.iter().map(|s| s.logp.iter().sum::<f32>()).collect();
            ActorSums {
                loss: p.loss,
                q_mean: p.q_mean,
                logp_sum,
                grads: p.grads,
            }
        });
        let mut sum = it.next().unwrap_or(ActorSums {
            loss: Vec::new(),
            q_mean: Vec::new(),
            logp_sum: Vec::new(),
            grads: Vec::new(),
        });
        for p in it {
            add_into(&mut sum.loss, &p.loss);
            add_into(&mut sum.q_mean, &p.q_mean);
            add_into(&mut sum.logp_sum, &p.logp_sum);
            for (a, b) in sum.grads.iter_mut().zip(&p.grads) {
                add_into(a, b);
            }
        }
        sum
    }
}

/// Rows of a pass, observation and action widths of a group, and the minibatch the rows are part
/// of (the B of every mean: all of it, or a thread's share of rows, [`Sac::set_threads`]).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Dims {
    pub(crate) b: usize,
    pub(crate) od: usize,
    pub(crate) ad: usize,
    pub(crate) minibatch: usize,
}

impl Dims {
    /// A pass over all `b` rows of the minibatch.
    pub(crate) fn whole(b: usize, od: usize, ad: usize) -> Dims {
        Dims {
            b,
            od,
            ad,
            minibatch: b,
        }
    }
}

/// Per agent: the critic loss `J_Q = Σ_j E[(Q_j(s, a) − y)²]` of the stacked twin critics on
/// `x = [s, a]` (`[2E, B, in]`, [`twin_input`]) against the targets `y`, and its gradient in
/// the flat critic order (`∂J_Q/∂Q_j = 2(Q_j − y)/B`, then the written-out backward pass).
#[cfg(test)]
pub(crate) fn critic_gradients(
    critic: &StackedMlp,
    shape: &CriticShape,
    x: Vec<f32>,
    y: &[Vec<f32>],
    dims: &Dims,
) -> Result<(Vec<f32>, Vec<Vec<f32>>), SacError> {
    let (q, tape) = critic.forward(x, dims.b);
    critic_loss_gradients(critic, shape, q, &tape, y, dims)
}

/// [`critic_gradients`] from the critics' forward pass `(q, tape)`.
fn critic_loss_gradients(
    critic: &StackedMlp,
    shape: &CriticShape,
    q: Vec<f32>,
    tape: &MlpTape,
    y: &[Vec<f32>],
    dims: &Dims,
) -> Result<(Vec<f32>, Vec<Vec<f32>>), SacError> {
    let (e, b) = (y.len(), dims.b);
    // The mean is over the whole minibatch even when these are only some of its rows.
    let scale = dims.minibatch as f32;
    let mut loss = vec![0.0f32; e];
    let mut dq = vec![0.0f32; 2 * e * b];
    for (k, y) in y.iter().enumerate() {
        for j in 0..2 {
            for (r, y) in y.iter().enumerate() {
                let i = (2 * k + j) * b + r;
                let diff = q[i] - y;
                loss[k] += diff * diff;
                dq[i] = 2.0 * diff / scale;
            }
        }
        loss[k] /= scale;
    }
    let (grads, _) = critic.backward(tape, dq, true, None);
    let grads = grads.ok_or_else(|| SacError::Internal("no critic gradients".into()))?;
    Ok((loss, shape.unstack(grads, e)?))
}

/// What the actor's half of an update computed, per agent.
pub(crate) struct ActorPass {
    /// `J_π = E[α log π(ã|s) − min_j Q_j(s, ã)]`.
    pub(crate) loss: Vec<f32>,
    /// `E[min_j Q_j(s, ã)]`.
    pub(crate) q_mean: Vec<f32>,
    /// The reparameterised samples `ã` with their `log π`.
    pub(crate) pi: Vec<Squashed>,
    /// `∂J_π/∂φ` in the flat actor order.
    pub(crate) grads: Vec<Vec<f32>>,
}

/// The actor loss and its gradient for every agent: `ã = tanh(μ + σ ε)` from the stacked actors
/// on `obs` (`[E, B, obs]` row-major) with each agent's `ε`, scored by the stacked `critic`
/// held constant. `∂J_π/∂ã` comes from the critic's backward pass into its action columns (the
/// smaller twin takes the gradient of the min), then through the head (`squash.rs`) and the
/// actor's backward pass.
pub(crate) fn actor_gradients(
    spec: &ActorSpec,
    actor: &ActorNet,
    critic: &StackedMlp,
    obs: &[f32],
    eps: &[&[f32]],
    alpha: &[f32],
    dims: &Dims,
) -> Result<ActorPass, SacError> {
    let Dims { b, od, ad, .. } = *dims;
    let scale = dims.minibatch as f32;
    let e = eps.len();
    let range = LogStdRange::of(spec);
    let (out, actor_tape) = actor.forward(obs, b);
    let pi: Vec<Squashed> = out
        .chunks_exact(b * 2 * ad)
        .zip(eps)
        .map(|(o, eps)| squash(o, eps, ad, range))
        .collect();
    let pi_a = pi
        .iter()
        .map(|s| s.action.as_slice())
        .collect::<Vec<_>>()
        .concat();
    let x = twin_input(obs, &pi_a, b, od, ad);
    let (q, critic_tape) = critic.forward(x, b);
    let (mut loss, mut q_mean) = (vec![0.0f32; e], vec![0.0f32; e]);
    let mut dq = vec![0.0f32; 2 * e * b];
    for k in 0..e {
        for r in 0..b {
            let (i1, i2) = (2 * k * b + r, (2 * k + 1) * b + r);
            let (min_q, at) = if q[i1] <= q[i2] {
                (q[i1], i1)
            } else {
                (q[i2], i2)
            };
            q_mean[k] += min_q;
            loss[k] += alpha[k] * pi[k].logp[r] - min_q;
            dq[at] = -1.0 / scale;
        }
        q_mean[k] /= scale;
        loss[k] /= scale;
    }
    let (_, d_x) = critic.backward(&critic_tape, dq, false, Some((od, ad)));
    let d_x = d_x.ok_or_else(|| SacError::Internal("no action gradient".into()))?;
    let n = b * ad;
    let mut d_out = Vec::with_capacity(e * b * 2 * ad);
    for k in 0..e {
        let d_a: Vec<f32> = (0..n)
            .map(|i| d_x[2 * k * n + i] + d_x[(2 * k + 1) * n + i])
            .collect();
        let d_logp = alpha[k] / scale;
        d_out.extend(squash_backward(&pi[k], eps[k], &d_a, d_logp, ad, range));
    }
    let grads = actor.backward(&actor_tape, d_out)?;
    Ok(ActorPass {
        loss,
        q_mean,
        pi,
        grads: unstack_actor(spec, grads, e)?,
    })
}

//! `simulate --trace FILE`: one CSV row per step — the true state, the torque, the reward, the
//! slot's owner, what the bench measured and the observation (the reference a foreign bench host
//! is checked against, docs/bench-host.md).

use std::io::Write;

use anyhow::Result;
use concerto_control::SlotOwner;
use concerto_plant::{DT, Measurement};

pub(super) fn trace_header(obs_dim: usize) -> String {
    let mut cols = vec!["step".to_string(), "t".to_string()];
    for name in ["phi", "phi_dot", "theta", "theta_dot", "torque"] {
        cols.extend((1..=4).map(|i| format!("{name}{i}")));
    }
    cols.push("reward".into());
    cols.push("owner".into());
    for name in ["meas_phi", "meas_phi_dot"] {
        cols.extend((1..=4).map(|i| format!("{name}{i}")));
    }
    cols.extend((0..obs_dim).map(|i| format!("obs{i}")));
    cols.join(",")
}

pub(super) fn owner_name(o: SlotOwner) -> &'static str {
    match o {
        SlotOwner::Classical => "classical",
        SlotOwner::Policy => "policy",
        SlotOwner::Empty => "empty",
    }
}

/// One trace row: the true state at t_k, the torque over [t_k, t_k+1), r at t_k, the slot's owner,
/// what the bench measured at t_k (what the observation and the supervisor see; the true state
/// but for `[realism]` noise and delay) and the observation built from it.
pub(super) struct Row<'a> {
    pub(super) k: u64,
    pub(super) state: &'a [f64; 16],
    pub(super) torque: &'a [f64; 4],
    pub(super) cost: f64,
    pub(super) owner: &'a str,
    pub(super) measured: &'a Measurement,
    pub(super) obs: &'a [f32],
}

impl Row<'_> {
    pub(super) fn write(&self, w: &mut impl Write) -> Result<()> {
        // `{}` prints the shortest decimal that parses back to the same f64 (f32 for the observation).
        write!(w, "{},{}", self.k, self.k as f64 * DT)?;
        for v in self.state.iter().chain(self.torque.iter()) {
            write!(w, ",{v}")?;
        }
        write!(w, ",{},{}", self.cost, self.owner)?;
        for v in self.measured.phi.iter().chain(self.measured.phi_dot.iter()) {
            write!(w, ",{v}")?;
        }
        for v in self.obs {
            write!(w, ",{v}")?;
        }
        writeln!(w)?;
        Ok(())
    }
}

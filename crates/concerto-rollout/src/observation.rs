//! The state of eqs (95)–(97): the next n reference angles and the past m (angle, torque) pairs,
//! normalised (angles ÷ amplitude, torques ÷ torque scale), in the flat order of
//! [`concerto_policy::ObsLayout`].

use std::collections::VecDeque;

use concerto_plant::{DT, PerWing, Reference};
use concerto_policy::ObsLayout;

/// Keeps the history a policy observes; updated after every 0.5 ms step.
#[derive(Debug, Clone)]
pub struct ObservationBuilder {
    layout: ObsLayout,
    amplitudes: PerWing,
    torque_scale: f64,
    angles: VecDeque<PerWing>,
    torques: VecDeque<PerWing>,
}

impl ObservationBuilder {
    pub fn new(layout: ObsLayout, reference: &Reference, torque_scale: f64) -> Self {
        let mut b = ObservationBuilder {
            layout,
            amplitudes: reference.amplitudes().map(f64::abs),
            torque_scale,
            angles: VecDeque::new(),
            torques: VecDeque::new(),
        };
        b.reset([0.0; 4]);
        b
    }

    /// Forget the history (a new episode); the bench rests at `phi0`.
    pub fn reset(&mut self, phi0: PerWing) {
        self.angles = std::iter::repeat_n(phi0, self.layout.m_hist).collect();
        self.torques = std::iter::repeat_n([0.0; 4], self.layout.m_hist).collect();
    }

    /// Record a completed step: the torque that acted and the angle measured after it.
    pub fn record(&mut self, torque: PerWing, phi_after: PerWing) {
        self.torques.pop_back();
        self.torques.push_front(torque);
        self.angles.pop_back();
        self.angles.push_front(phi_after);
    }

    /// The observation at the start of step `step`: references at t_{k+1}..t_{k+n}, then the last m
    /// measured angles (most recent first), then the last m applied torques (most recent first).
    pub fn build(&self, step: u64, reference: &Reference, out: &mut Vec<f32>) {
        out.clear();
        for j in 1..=self.layout.n_ref {
            let r = reference.angles((step + j as u64) as f64 * DT);
            out.extend((0..4).map(|i| (r[i] / self.amplitudes[i]) as f32));
        }
        for a in &self.angles {
            out.extend((0..4).map(|i| (a[i] / self.amplitudes[i]) as f32));
        }
        for t in &self.torques {
            out.extend(t.iter().map(|u| (u / self.torque_scale) as f32));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use concerto_plant::NamedCondition;

    #[test]
    fn layout_order_and_normalisation() {
        let c = NamedCondition::Hz40Standard.condition().unwrap();
        let r = Reference::new(&c);
        let layout = ObsLayout::new(2, 2);
        let mut b = ObservationBuilder::new(layout, &r, 0.5);
        b.record([0.5, 0.0, 0.0, 0.0], [0.1; 4]);
        b.record([0.25, 0.0, 0.0, 0.0], [0.2; 4]);
        let mut o = Vec::new();
        b.build(2, &r, &mut o);
        assert_eq!(o.len(), layout.obs_dim());
        let a = r.amplitudes()[0];
        assert!((o[0] as f64 - r.angles(3.0 * DT)[0] / a).abs() < 1e-6);
        assert!(
            (o[8] as f64 - 0.2 / a).abs() < 1e-6,
            "most recent angle first"
        );
        assert!((o[12] as f64 - 0.1 / a).abs() < 1e-6);
        assert_eq!(o[16], 0.5, "most recent torque first, ÷ 0.5");
        assert_eq!(o[20], 1.0);
    }
}

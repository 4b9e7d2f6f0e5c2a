//! The state of eqs (95)–(97): the next n reference angles and the past m (angle, torque) pairs,
//! normalised (angles ÷ amplitude, torques ÷ torque scale), in the flat order of
//! [`concerto_policy::ObsLayout`], the measured angles optionally through the layout's angle filter.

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
    /// Ê of the angle filter; `None` until the first step of an episode is recorded.
    smoothed_error: Option<PerWing>,
}

impl ObservationBuilder {
    pub fn new(layout: ObsLayout, reference: &Reference, torque_scale: f64) -> Self {
        let mut b = ObservationBuilder {
            layout,
            amplitudes: reference.amplitudes().map(f64::abs),
            torque_scale,
            angles: VecDeque::new(),
            torques: VecDeque::new(),
            smoothed_error: None,
        };
        b.reset([0.0; 4]);
        b
    }

    /// Forget the history (a new episode); the bench rests at `phi0`.
    pub fn reset(&mut self, phi0: PerWing) {
        self.angles = std::iter::repeat_n(phi0, self.layout.m_hist).collect();
        self.torques = std::iter::repeat_n([0.0; 4], self.layout.m_hist).collect();
        self.smoothed_error = None;
    }

    /// Record a completed step: the torque that acted, the angle measured after it and the
    /// tracking error E = φ_ref − φ of that measurement.
    ///
    /// With the layout's angle filter of N slots the history keeps φ_ref − Ê, Ê_k = Ê_{k−1} +
    /// (E_k − Ê_{k−1})/N (Ê starts at the episode's first E), computed as φ + (E − Ê) so that the
    /// reference is not evaluated twice; without it, φ itself (eq 97).
    pub fn record(&mut self, torque: PerWing, phi_after: PerWing, error_after: PerWing) {
        self.torques.pop_back();
        self.torques.push_front(torque);
        let angle = match self.layout.angle_filter_slots {
            None => phi_after,
            Some(n) => {
                let w = 1.0 / f64::from(n);
                let e_hat: PerWing = match self.smoothed_error {
                    None => error_after,
                    Some(h) => std::array::from_fn(|i| h[i] + (error_after[i] - h[i]) * w),
                };
                self.smoothed_error = Some(e_hat);
                std::array::from_fn(|i| phi_after[i] + (error_after[i] - e_hat[i]))
            }
        };
        self.angles.pop_back();
        self.angles.push_front(angle);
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
        b.record([0.5, 0.0, 0.0, 0.0], [0.1; 4], [0.0; 4]);
        b.record([0.25, 0.0, 0.0, 0.0], [0.2; 4], [0.0; 4]);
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

    /// The filter smooths the error, not the angle: a constant error passes unchanged, a jump of
    /// the error reaches the history a 1/N share at a time, and the raw path is untouched.
    #[test]
    fn the_angle_filter_smooths_the_tracking_error() {
        let c = NamedCondition::Hz40Standard.condition().unwrap();
        let r = Reference::new(&c);
        let meas = |b: &ObservationBuilder| b.angles[0][0];
        let mut raw = ObservationBuilder::new(ObsLayout::new(1, 2), &r, 0.5);
        let mut f =
            ObservationBuilder::new(ObsLayout::new(1, 2).with_angle_filter(Some(4)), &r, 0.5);
        // First sample: Ê = E, so the filtered history holds the measured angle.
        for b in [&mut raw, &mut f] {
            b.record([0.0; 4], [0.3; 4], [0.1; 4]);
        }
        assert_eq!(meas(&f), 0.3);
        // The error jumps by 0.4 (the angle falls by 0.4 at a fixed reference): a quarter of it
        // reaches the filtered history, all of it the raw one.
        for b in [&mut raw, &mut f] {
            b.record([0.0; 4], [-0.1; 4], [0.5; 4]);
        }
        assert_eq!(meas(&raw), -0.1);
        assert!((meas(&f) - 0.2).abs() < 1e-12, "{}", meas(&f));
        // A new episode starts the average again.
        f.reset([0.0; 4]);
        f.record([0.0; 4], [0.7; 4], [-0.2; 4]);
        assert_eq!(meas(&f), 0.7);
        let bad = ObsLayout::new(1, 2).with_angle_filter(Some(0));
        assert!(bad.validate().is_err());
    }
}

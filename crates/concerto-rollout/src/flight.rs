//! A bench flown by its closed loop with the deterministic policy (tanh of the mean) in the policy
//! slots, one step per call, the observation of every step kept: what [`evaluate`](crate::evaluate)
//! scores and `concerto simulate --trace` records (the reference a foreign host checks its
//! observation builder and its policy runtime against).

use concerto_control::{ClosedLoop, SimBench, SlotOwner, StepOutcome};
use concerto_policy::{ObsLayout, Policy};
use rand::rngs::StdRng;

use crate::{ObservationBuilder, RolloutError};

/// A closed loop, the observation a policy would see, and an optional deterministic policy.
#[derive(Debug)]
pub struct Flight<'p> {
    cl: ClosedLoop<SimBench>,
    obs: ObservationBuilder,
    buf: Vec<f32>,
    policy: Option<&'p Policy>,
    torque_scale: f64,
}

impl<'p> Flight<'p> {
    /// `policy` acts in the loop's policy slots (none: those slots apply zero torque, as in a
    /// classical-only schedule).
    pub fn new(
        cl: ClosedLoop<SimBench>,
        layout: ObsLayout,
        torque_scale: f64,
        policy: Option<&'p Policy>,
    ) -> Self {
        // The history starts at rest (zero angles and torques), as the worker's does.
        let obs = ObservationBuilder::new(layout, cl.reference(), torque_scale);
        let mut f = Flight {
            cl,
            obs,
            buf: Vec::new(),
            policy,
            torque_scale,
        };
        f.rebuild();
        f
    }

    fn rebuild(&mut self) {
        let k = self.cl.step_index();
        self.obs.build(k, self.cl.reference(), &mut self.buf);
    }

    /// The observation at the start of the next step (what a policy acting in it sees).
    pub fn observation(&self) -> &[f32] {
        &self.buf
    }

    pub fn closed_loop(&self) -> &ClosedLoop<SimBench> {
        &self.cl
    }

    /// One 0.5 ms step: the slot's owner acts (the policy on the observation above), the plant
    /// advances, the history records the torque that acted and the angle measured after it.
    pub fn step(&mut self) -> Result<StepOutcome, RolloutError> {
        let mut torque = [0.0; 4];
        if let (SlotOwner::Policy, Some(p)) = (self.cl.next_owner(), self.policy) {
            let a = p.act(&self.buf, None::<&mut StdRng>);
            torque = a.map(|v| f64::from(v) * self.torque_scale);
        }
        let o = self.cl.step(torque)?;
        self.obs.record(o.torque, self.cl.measure().phi, o.errors);
        self.rebuild();
        Ok(o)
    }
}

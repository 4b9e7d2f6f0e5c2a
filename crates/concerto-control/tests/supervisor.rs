//! The safety supervisor against the worst policies an online learner can produce: whatever the
//! policy does on its slots (within the action bound of ±0.5 N·m), an interleaved loop with the
//! supervisor never lets a tracking error pass the 90° damage limit. Without the supervisor the same
//! adversaries do damage the bench, so the assertion has teeth.

use concerto_control::{ClosedLoop, ControllerKind, Pid, SafetySupervisor, Schedule};
use concerto_plant::{
    DAMAGE_LIMIT_RAD, DEG, DT, NamedCondition, PerWing, PlantParams, Reference, TandemWingPlant,
};

/// The default rollout action bound (`RolloutConfig::torque_scale`), N·m.
const T: f64 = 0.5;
const STEPS: u64 = 20_000;

/// A policy that acts on the errors it sees and the step index.
type Adversary = fn(u64, &PerWing) -> PerWing;

/// Full torque away from the reference.
fn push_away(_: u64, e: &PerWing) -> PerWing {
    e.map(|v| -T * v.signum())
}

/// Full torque in one direction.
fn constant(_: u64, _: &PerWing) -> PerWing {
    [T, -T, T, -T]
}

/// Full torque that switches sign every 25 ms (a saturated policy chasing its own noise).
fn bang_bang(k: u64, _: &PerWing) -> PerWing {
    let s = if (k / 50).is_multiple_of(2) { T } else { -T };
    [s, s, -s, -s]
}

/// Peak |E| over the run (up to the first 90° event, which ends it), rad.
fn worst_error(
    named: NamedCondition,
    kind: ControllerKind,
    supervisor: Option<SafetySupervisor>,
    policy: Adversary,
) -> f64 {
    let cond = named.condition().expect("table 1 condition");
    let plant = TandemWingPlant::new(&PlantParams::default(), &cond).expect("plant");
    let pid = Pid::new(kind.default_gains(), 2.0 * DT, None).expect("gains");
    let mut cl = ClosedLoop::new(
        plant,
        Reference::new(&cond),
        Schedule::Interleaved,
        Some(pid),
        supervisor,
    )
    .expect("loop");
    let mut worst: f64 = 0.0;
    for k in 0..STEPS {
        let e = cl.errors_now();
        let o = cl.step(policy(k, &e)).expect("step");
        worst = o.errors.iter().fold(worst, |w, v| w.max(v.abs()));
        if o.terminated {
            break;
        }
    }
    worst
}

const ADVERSARIES: [(&str, Adversary); 3] = [
    ("push-away", push_away),
    ("constant", constant),
    ("bang-bang", bang_bang),
];

#[test]
fn the_supervisor_keeps_every_adversary_off_the_damage_limit() {
    let sup = SafetySupervisor::DEFAULT;
    for named in NamedCondition::TABLE1 {
        for kind in [ControllerKind::Pid, ControllerKind::Pi, ControllerKind::Pd] {
            for (name, adv) in ADVERSARIES {
                let w = worst_error(named, kind, Some(sup), adv);
                // 75°: the measured peak is 73°, so this also catches a weakened supervisor.
                assert!(
                    w < 75.0 * DEG,
                    "{} {kind:?} {name}: peak |E| {:.1}°",
                    named.as_str(),
                    w / DEG
                );
            }
        }
    }
}

#[test]
fn without_the_supervisor_the_adversaries_do_damage() {
    let mut damaged = 0;
    for named in NamedCondition::TABLE1 {
        for (_, adv) in ADVERSARIES {
            if worst_error(named, ControllerKind::Pid, None, adv) > DAMAGE_LIMIT_RAD {
                damaged += 1;
            }
        }
    }
    assert!(
        damaged > 0,
        "no adversary reached 90° without the supervisor"
    );
}

#[test]
fn the_prediction_uses_the_error_rate() {
    let sup = SafetySupervisor::DEFAULT;
    let e = [50.0 * DEG, 0.0, 0.0, 0.0];
    // 10 000 °/s toward the limit: 50° + 20° predicted → override.
    assert!(sup.must_override(&e, &[10_000.0 * DEG, 0.0, 0.0, 0.0]));
    // The same rate away from it: no override.
    assert!(!sup.must_override(&e, &[-10_000.0 * DEG, 0.0, 0.0, 0.0]));
    // Already past the threshold, whatever the rate.
    assert!(sup.must_override(&[-61.0 * DEG, 0.0, 0.0, 0.0], &[1e5, 0.0, 0.0, 0.0]));
}

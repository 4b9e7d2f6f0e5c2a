//! Property tests: nothing non-finite is ever published, errors leave the state unchanged, and a
//! strictly improving cost stream is always accepted.

use concerto_composer::{Branch, Composer, ComposerConfig, ComposerMode};
use proptest::prelude::*;

const LEN: usize = 3;

fn mode() -> impl Strategy<Value = ComposerMode> {
    prop_oneof![Just(ComposerMode::Faithful), Just(ComposerMode::Guarded)]
}

fn config() -> impl Strategy<Value = ComposerConfig> {
    (mode(), 0.5f64..2.0, 0.0f64..1.0).prop_map(|(mode, c_ref, max_drawdown)| ComposerConfig {
        mode,
        c_ref,
        max_drawdown,
        ..Default::default()
    })
}

fn window() -> impl Strategy<Value = Vec<f64>> {
    prop::collection::vec(0.0f64..10.0, 1..12)
}

/// Weights including values near f32::MAX so blends can overflow.
fn weights() -> impl Strategy<Value = Vec<f32>> {
    prop::collection::vec(
        prop_oneof![-10.0f32..10.0, Just(3.0e38f32), Just(-3.0e38f32)],
        LEN,
    )
}

fn bad_f64() -> impl Strategy<Value = f64> {
    prop_oneof![Just(f64::NAN), Just(f64::INFINITY), Just(f64::NEG_INFINITY)]
}

fn bad_f32() -> impl Strategy<Value = f32> {
    prop_oneof![Just(f32::NAN), Just(f32::INFINITY), Just(f32::NEG_INFINITY)]
}

fn history() -> impl Strategy<Value = Vec<(Vec<f64>, Vec<f32>)>> {
    prop::collection::vec((window(), weights()), 0..12)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// Whatever the stream, every published weight vector is finite, and every refused step leaves
    /// the composer exactly as it was.
    #[test]
    fn published_weights_are_always_finite(cfg in config(), steps in history()) {
        let mut c = Composer::new(cfg);
        for (r, w) in &steps {
            let before = c.clone();
            match c.compose(r, w) {
                Ok(d) => {
                    prop_assert!(d.weights.iter().all(|x| x.is_finite()));
                    prop_assert_eq!(d.weights.len(), LEN);
                    prop_assert_eq!(c.current(), Some(&d.weights[..]));
                }
                Err(_) => prop_assert_eq!(&c, &before),
            }
        }
    }

    /// A non-finite reward or weight is refused, the state is unchanged, and the next valid step
    /// decides exactly as if the bad step had never happened.
    #[test]
    fn non_finite_input_is_refused_and_changes_nothing(
        cfg in config(),
        steps in history(),
        (r, w) in (window(), weights()),
        bad_r in bad_f64(),
        bad_w in bad_f32(),
        which in 0usize..3,
        at in any::<prop::sample::Index>(),
        (next_r, next_w) in (window(), weights()),
    ) {
        let mut c = Composer::new(cfg);
        for (r, w) in &steps {
            let _ = c.compose(r, w);
        }
        let (mut r, mut w) = (r, w);
        match which {
            0 => { let i = at.index(r.len()); r[i] = bad_r; }
            1 => { let i = at.index(w.len()); w[i] = bad_w; }
            _ => { let i = at.index(r.len()); r[i] = bad_r; let j = at.index(w.len()); w[j] = bad_w; }
        }
        let before = c.clone();
        prop_assert!(c.compose(&r, &w).is_err());
        prop_assert_eq!(&c, &before);
        let mut untouched = before;
        prop_assert_eq!(c.compose(&next_r, &next_w), untouched.compose(&next_r, &next_w));
    }

    /// With each window's mean strictly below the previous one, every step is a new best that
    /// publishes π unchanged.
    #[test]
    fn strictly_improving_stream_always_accepts(
        cfg in config(),
        steps in prop::collection::vec(
            (prop::collection::vec(0.0f64..1.0, 1..12), prop::collection::vec(-10.0f32..10.0, LEN)),
            1..20,
        ),
    ) {
        let mut c = Composer::new(cfg);
        let mut last_mean = f64::INFINITY;
        for (k, (base, w)) in steps.iter().enumerate() {
            // Means lie in [100 − 5k, 101 − 5k): strictly decreasing.
            let r: Vec<f64> = base.iter().map(|x| x + 100.0 - 5.0 * k as f64).collect();
            let d = c.compose(&r, w).expect("valid input");
            prop_assert!(d.v_curr < last_mean);
            last_mean = d.v_curr;
            prop_assert_eq!(d.branch, Branch::NewBest);
            prop_assert!(d.branch.publishes_new_policy());
            prop_assert_eq!(&d.weights, w);
        }
    }
}

//! Drives every branch of Algorithm 2 with constructed windows and checks the published weights
//! exactly. Windows of two samples have exact fits: slope = r1 − r0, intercept = r0, mean = (r0+r1)/2.

use concerto_composer::{
    Branch, Composer, ComposerConfig, ComposerError, ComposerMode, ComposerState, Decision, blend,
};

const P1: [f32; 3] = [1.0, 2.0, 3.0];
const P2: [f32; 3] = [10.0, 20.0, 30.0];
const P3: [f32; 3] = [0.5, -0.25, 4.0];
const P4: [f32; 3] = [-1.0, 0.0, 8.0];

fn faithful() -> Composer {
    Composer::new(ComposerConfig::default())
}

fn guarded(max_drawdown: f64) -> Composer {
    Composer::new(ComposerConfig {
        mode: ComposerMode::Guarded,
        max_drawdown,
        ..Default::default()
    })
}

fn step(c: &mut Composer, rewards: &[f64], pi: &[f32]) -> Decision {
    c.compose(rewards, pi).expect("compose")
}

/// NewBest with V = 1 (π_hist = π_lastup = P1), then Hold with the flat window [4, 4]
/// (V_last = 4, VS_last = 0, VI_last = 4, π_last = P2).
fn primed() -> Composer {
    let mut c = faithful();
    let d = step(&mut c, &[1.0, 1.0], &P1);
    assert_eq!(d.branch, Branch::NewBest);
    let d = step(&mut c, &[4.0, 4.0], &P2);
    assert_eq!(d.branch, Branch::Hold);
    c
}

#[test]
fn first_call_is_new_best_lines_3_to_8() {
    let mut c = faithful();
    let d = step(&mut c, &[3.0, 1.0], &P1);
    assert_eq!(d.branch, Branch::NewBest);
    assert_eq!(d.weights, P1.to_vec());
    assert_eq!(
        (d.v_curr, d.slope, d.intercept, d.c_sca),
        (2.0, -2.0, 3.0, None)
    );
    let s = c.state();
    assert_eq!(s.v_hist, Some(2.0));
    assert_eq!(s.v_last, Some(2.0));
    assert_eq!(s.pi_hist.as_deref(), Some(&P1[..]));
    assert_eq!(s.pi_lastup.as_deref(), Some(&P1[..]));
    assert_eq!(s.pi_targ.as_deref(), Some(&P1[..]));
    // Lines 31–35 sit in the else of line 9: not run on a new best.
    assert_eq!(
        (s.vs_last, s.vi_last, s.pi_last.as_ref()),
        (None, None, None)
    );
    assert_eq!(c.current(), Some(&P1[..]));
}

#[test]
fn lower_mean_is_new_best_again() {
    let mut c = primed();
    let d = step(&mut c, &[0.5, 0.5], &P3);
    assert_eq!(d.branch, Branch::NewBest);
    assert_eq!(d.weights, P3.to_vec());
    assert_eq!(c.best(), Some(&P3[..]));
    assert_eq!(c.state().v_hist, Some(0.5));
}

#[test]
fn worse_than_last_holds_previous_target() {
    let mut c = faithful();
    step(&mut c, &[1.0, 1.0], &P1);
    let d = step(&mut c, &[4.0, 4.0], &P2);
    assert_eq!(d.branch, Branch::Hold);
    assert_eq!(
        d.weights,
        P1.to_vec(),
        "π_targ unchanged, republished by line 32"
    );
    assert_eq!(d.c_sca, Some(4.0));
    let s = c.state();
    assert_eq!(s.pi_last.as_deref(), Some(&P2[..]), "line 31");
    assert_eq!(
        (s.v_last, s.vs_last, s.vi_last),
        (Some(4.0), Some(0.0), Some(4.0))
    );
    assert_eq!(s.v_hist, Some(1.0));
    // Equal to V_last is not an improvement either (line 11 is strict).
    let d = step(&mut c, &[4.0, 4.0], &P3);
    assert_eq!(d.branch, Branch::Hold);
    assert_eq!(d.weights, P1.to_vec());
}

#[test]
fn improving_near_best_accepts_and_moves_update_point_lines_13_to_15() {
    let mut c = primed();
    // V = 1.04 < 1.05 · V_hist, not below V_hist = 1.
    let d = step(&mut c, &[1.04, 1.04], &P3);
    assert_eq!(d.branch, Branch::ImprovingNearBest);
    assert_eq!(d.weights, P3.to_vec());
    assert_eq!(c.state().pi_lastup.as_deref(), Some(&P3[..]), "line 14");
    assert_eq!(c.state().pi_hist.as_deref(), Some(&P1[..]));
    // A later revert goes to the new update point P3.
    step(&mut c, &[4.0, 4.0], &P2); // hold
    let d = step(&mut c, &[5.0, 1.0], &P4); // V 3, slope −4 < 0, intercept 5 ≥ 4
    assert_eq!(d.branch, Branch::TrendRevert);
    assert_eq!(d.weights, P3.to_vec());
}

#[test]
fn trend_accept_line_19() {
    let mut c = primed();
    // V 2 < V_last 4, ≥ 1.05; slope −2 < 0; intercept 3 < 4.
    let d = step(&mut c, &[3.0, 1.0], &P3);
    assert_eq!(d.branch, Branch::TrendAccept);
    assert_eq!(d.weights, P3.to_vec());
    assert_eq!(
        c.state().pi_lastup.as_deref(),
        Some(&P1[..]),
        "update point unchanged"
    );
    assert_eq!(c.current(), Some(&P3[..]));
}

#[test]
fn trend_revert_line_21() {
    let mut c = primed();
    // V 3; slope −4 < 0; intercept 5 ≥ 4.
    let d = step(&mut c, &[5.0, 1.0], &P3);
    assert_eq!(d.branch, Branch::TrendRevert);
    assert_eq!(d.weights, P1.to_vec());
    assert_eq!(
        c.state().pi_last.as_deref(),
        Some(&P3[..]),
        "line 31 records raw π"
    );
    assert_eq!(c.current(), Some(&P1[..]));
}

#[test]
fn blend_line_25_exact_arithmetic() {
    let mut c = primed();
    // V 2; slope 2 ≥ 0; intercept 1 < 4. C_sca = 1 · 2/4 = 0.5.
    let d = step(&mut c, &[1.0, 3.0], &P3);
    assert_eq!(d.branch, Branch::Blend);
    assert_eq!(d.c_sca, Some(0.5));
    // π + π_last·(C_sca − 1) + π_lastup·(1 − C_sca) with π = P3, π_last = P2, π_lastup = P1:
    // [0.5 − 5 + 0.5, −0.25 − 10 + 1, 4 − 15 + 1.5]
    assert_eq!(d.weights, vec![-4.0, -9.25, -9.5]);
    assert_eq!(c.current(), Some(&[-4.0f32, -9.25, -9.5][..]));
    // A later hold republishes the blend.
    let d = step(&mut c, &[9.0, 9.0], &P4);
    assert_eq!(d.branch, Branch::Hold);
    assert_eq!(d.weights, vec![-4.0, -9.25, -9.5]);
}

#[test]
fn blend_uses_c_ref() {
    let mut c = Composer::new(ComposerConfig {
        c_ref: 1.5,
        ..Default::default()
    });
    step(&mut c, &[1.0, 1.0], &P1);
    step(&mut c, &[4.0, 4.0], &P2);
    // C_sca = 1.5 · 2/4 = 0.75.
    let d = step(&mut c, &[1.0, 3.0], &P3);
    assert_eq!(d.branch, Branch::Blend);
    assert_eq!(d.c_sca, Some(0.75));
    // [0.5 − 2.5 + 0.25, −0.25 − 5 + 0.5, 4 − 7.5 + 0.75]
    assert_eq!(d.weights, vec![-1.75, -4.75, -2.75]);
    assert_eq!(d.weights, blend(&P3, &P2, &P1, 0.75));
}

#[test]
fn revert_to_last_update_line_27_needs_unequal_windows() {
    let mut c = faithful();
    step(&mut c, &[1.0, 1.0], &P1);
    // Five samples 0, 2, …, 8: V 4, slope 2, intercept 0 (Hold).
    let d = step(&mut c, &[0.0, 2.0, 4.0, 6.0, 8.0], &P2);
    assert_eq!(d.branch, Branch::Hold);
    assert_eq!((d.slope, d.intercept), (2.0, 0.0));
    // Two samples 1, 4: V 2.5 < 4; slope 3 ≥ 2; intercept 1 ≥ 0.
    let d = step(&mut c, &[1.0, 4.0], &P3);
    assert_eq!(d.branch, Branch::RevertToLastUpdate);
    assert_eq!(d.weights, P1.to_vec());
    assert_eq!(c.current(), Some(&P1[..]));
}

#[test]
fn guard_reverts_to_best_where_faithful_holds() {
    let drive = |c: &mut Composer| {
        step(c, &[1.0, 1.0], &P1); // new best, V_hist 1
        step(c, &[1.4, 1.4], &P2); // hold (within the 50 % drawdown)
        let d = step(c, &[1.2, 1.0], &P3); // V 1.1, slope −0.2 < 0, intercept 1.2 < 1.4
        assert_eq!(d.branch, Branch::TrendAccept);
        assert_eq!(d.weights, P3.to_vec());
        step(c, &[4.0, 4.0], &P4)
    };
    let d = drive(&mut faithful());
    assert_eq!(d.branch, Branch::Hold);
    assert_eq!(d.weights, P3.to_vec());

    let mut g = guarded(0.5);
    let d = drive(&mut g);
    assert_eq!(d.branch, Branch::GuardRevert);
    assert_eq!(d.weights, P1.to_vec(), "π_hist");
    assert_eq!(g.state().v_last, Some(4.0), "lines 31–35 still run");
    assert_eq!(g.state().pi_last.as_deref(), Some(&P4[..]));
    // The guard also overrides an "improvement" over a bad last window.
    let d = step(&mut g, &[3.5, 3.5], &P2);
    assert_eq!(d.branch, Branch::GuardRevert);
    assert_eq!(d.weights, P1.to_vec());
    // Two reverts in a row: one back-off window (see the next test), then normal rules again.
    assert_eq!(step(&mut g, &[1.0, 1.0], &P3).branch, Branch::GuardHold);
    let d = step(&mut g, &[1.02, 1.02], &P3);
    assert_eq!(d.branch, Branch::ImprovingNearBest);
    assert_eq!(d.weights, P3.to_vec());
}

#[test]
fn guard_is_off_by_default() {
    assert_eq!(ComposerConfig::default().mode, ComposerMode::Faithful);
    let mut c = faithful();
    step(&mut c, &[1.0, 1.0], &P1);
    let d = step(&mut c, &[100.0, 100.0], &P2);
    assert_eq!(d.branch, Branch::Hold);
}

#[test]
fn errors_leave_state_unchanged() {
    let mut c = primed();
    let before = c.clone();
    let cases: Vec<(Vec<f64>, Vec<f32>)> = vec![
        (vec![], P3.to_vec()),
        (vec![1.0, f64::NAN], P3.to_vec()),
        (vec![f64::INFINITY], P3.to_vec()),
        (vec![1.0, 2.0], vec![1.0, f32::NAN, 2.0]),
        (vec![1.0, 2.0], vec![f32::NEG_INFINITY, 0.0, 2.0]),
        (vec![1.0, 2.0], vec![1.0, 2.0]),
        (vec![1.0, 2.0], vec![]),
        (vec![f64::MAX, f64::MAX], P3.to_vec()),
    ];
    for (r, w) in cases {
        let e = c.compose(&r, &w).expect_err("must refuse");
        assert_eq!(c, before, "{e}");
    }
    assert_eq!(
        c.compose(&[1.0], &[0.0; 4]),
        Err(ComposerError::WeightLenMismatch {
            expected: 3,
            got: 4
        })
    );
    assert!(matches!(
        c.compose(&[f64::MAX, f64::MAX], &P3),
        Err(ComposerError::NonFiniteStatistics { .. })
    ));
}

#[test]
fn non_finite_blend_is_refused() {
    let mut c = faithful();
    step(&mut c, &[1.0, 1.0], &[3.0e38, 0.0, 0.0]); // π_lastup = 3e38
    step(&mut c, &[4.0, 4.0], &[-3.0e38, 0.0, 0.0]); // hold, π_last = −3e38
    let before = c.clone();
    // C_sca 0.5: 3e38 + (−3e38)(−0.5) + 3e38·0.5 = 6e38 > f32::MAX.
    let e = c
        .compose(&[1.0, 3.0], &[3.0e38, 0.0, 0.0])
        .expect_err("overflow");
    assert_eq!(
        e,
        ComposerError::NonFiniteBlend {
            index: 0,
            c_sca: 0.5
        }
    );
    assert_eq!(c, before);
    // The same step with harmless weights goes through.
    let d = step(&mut c, &[1.0, 3.0], &[0.0, 0.0, 0.0]);
    assert_eq!(d.branch, Branch::Blend);
    assert_eq!(d.weights, vec![3.0e38, 0.0, 0.0]);
}

#[test]
fn invalid_config_is_refused_without_change() {
    let mut c = Composer::new(ComposerConfig {
        c_ref: f64::NAN,
        ..Default::default()
    });
    assert!(matches!(
        c.compose(&[1.0], &P1),
        Err(ComposerError::InvalidConfig(_))
    ));
    assert_eq!(c.state(), &ComposerState::default());
}

#[test]
fn inconsistent_restored_state_is_refused() {
    let state = ComposerState {
        v_hist: Some(1.0),
        v_last: Some(2.0),
        ..Default::default()
    };
    let mut c = Composer::from_parts(ComposerConfig::default(), state.clone());
    assert!(matches!(
        c.compose(&[1.5], &P1),
        Err(ComposerError::InvalidState(_))
    ));
    assert_eq!(c.state(), &state);
    // A checkpoint with a non-finite stored policy is refused too.
    let mut good = primed();
    let mut state = good.state().clone();
    state.pi_lastup = Some(vec![f32::NAN, 0.0, 0.0]);
    let mut c = Composer::from_parts(good.config().clone(), state.clone());
    assert!(matches!(
        c.compose(&[5.0, 1.0], &P3),
        Err(ComposerError::InvalidState(_))
    ));
    // (NaN ≠ NaN, so compare the debug rendering.)
    assert_eq!(format!("{:?}", c.state()), format!("{state:?}"));
    assert!(good.compose(&[5.0, 1.0], &P3).is_ok());
}

#[test]
fn serde_round_trip_gives_identical_next_decision() {
    let windows: [&[f64]; 4] = [&[1.0, 1.0], &[4.0, 4.0], &[1.0, 3.0], &[5.0, 1.0]];
    for split in 0..windows.len() {
        let mut a = faithful();
        for w in &windows[..split] {
            step(&mut a, w, &P2);
        }
        let json = serde_json::to_string(&a).expect("serialise");
        let mut b: Composer = serde_json::from_str(&json).expect("deserialise");
        assert_eq!(a, b);
        let state_json = serde_json::to_string(a.state()).expect("serialise state");
        let state: ComposerState = serde_json::from_str(&state_json).expect("deserialise state");
        let mut c = Composer::from_parts(a.config().clone(), state);
        for w in &windows[split..] {
            let da = step(&mut a, w, &P3);
            assert_eq!(da, step(&mut b, w, &P3));
            assert_eq!(da, step(&mut c, w, &P3));
        }
    }
}

#[test]
fn decision_serialises_branch_by_name() {
    let mut c = faithful();
    let d = step(&mut c, &[1.0], &P1);
    let v: serde_json::Value = serde_json::to_value(&d).expect("serialise");
    assert_eq!(v["branch"], "new_best");
}

/// Guarded mode's back-off: after the k-th consecutive guard revert π_hist stays published for
/// 2^(k−1) − 1 more windows (GuardHold), then SAC's actor is tried again; a trial that passes the
/// guard ends the back-off.
#[test]
fn guard_backs_off_exponentially_and_a_passing_trial_resets_it() {
    let mut c = guarded(0.2);
    assert_eq!(step(&mut c, &[1.0, 1.0], &P1).branch, Branch::NewBest);
    // k = 1: revert, no hold; the window after it measures π_hist (guarding), then a trial.
    let d = step(&mut c, &[3.0, 3.0], &P2);
    assert_eq!(
        (d.branch, d.weights.as_slice()),
        (Branch::GuardRevert, &P1[..])
    );
    assert!(c.guarding());
    let d = step(&mut c, &[1.02, 1.02], &P3); // π_hist's own window: near best → accept P3
    assert_eq!(d.branch, Branch::ImprovingNearBest);
    assert!(!c.guarding());
    // The trial (P3) fails: k = 2 → one hold window.
    assert_eq!(step(&mut c, &[3.0, 3.0], &P3).branch, Branch::GuardRevert);
    let d = step(&mut c, &[1.0, 1.0], &P4);
    assert_eq!(
        (d.branch, d.weights.as_slice()),
        (Branch::GuardHold, &P1[..])
    );
    assert!(c.guarding());
    assert_eq!(
        step(&mut c, &[1.03, 1.03], &P4).branch,
        Branch::ImprovingNearBest
    );
    // Fails again: k = 3 → three hold windows, whatever the windows say.
    assert_eq!(step(&mut c, &[3.0, 3.0], &P4).branch, Branch::GuardRevert);
    for _ in 0..3 {
        let d = step(&mut c, &[0.5, 0.5], &P2);
        assert_eq!(
            (d.branch, d.weights.as_slice()),
            (Branch::GuardHold, &P1[..])
        );
    }
    assert_eq!(c.state().guard_failures, 3);
    // A trial that passes resets the count: the next failure reverts without holding.
    assert_eq!(
        step(&mut c, &[1.04, 1.04], &P2).branch,
        Branch::ImprovingNearBest
    );
    assert_ne!(step(&mut c, &[1.1, 1.1], &P2).branch, Branch::GuardRevert);
    assert_eq!(c.state().guard_failures, 0);
    assert_eq!(step(&mut c, &[3.0, 3.0], &P2).branch, Branch::GuardRevert);
    assert_ne!(step(&mut c, &[1.0, 1.0], &P3).branch, Branch::GuardHold);
}

#[test]
fn faithful_mode_never_guards() {
    let mut c = faithful();
    step(&mut c, &[1.0, 1.0], &P1);
    for _ in 0..4 {
        assert_ne!(step(&mut c, &[3.0, 3.0], &P2).branch, Branch::GuardHold);
        assert!(!c.guarding());
    }
}

/// Guarded mode credits a window to the policy that acted in it (the one published by the previous
/// decision); the faithful algorithm credits SAC's weights at the window's end.
#[test]
fn guarded_new_best_credits_the_policy_that_acted() {
    let mut g = guarded(0.2);
    let mut f = faithful();
    for c in [&mut g, &mut f] {
        assert_eq!(step(c, &[1.0, 1.0], &P1).branch, Branch::NewBest);
        let d = step(c, &[0.5, 0.5], &P2); // P1 acted in this window; P2 is SAC's actor now
        assert_eq!((d.branch, d.weights.as_slice()), (Branch::NewBest, &P2[..]));
    }
    assert_eq!(f.best(), Some(&P2[..]));
    assert_eq!(g.best(), Some(&P1[..]));
    let d = step(&mut g, &[3.0, 3.0], &P3);
    assert_eq!(
        (d.branch, d.weights.as_slice()),
        (Branch::GuardRevert, &P1[..])
    );
    assert!(g.publishes_only_decisions() && !f.publishes_only_decisions());

    // The first window is credited to what was published before any decision.
    let mut g = guarded(0.2);
    g.note_published(&P4);
    step(&mut g, &[1.0, 1.0], &P1);
    assert_eq!(g.best(), Some(&P4[..]));
}

//! Tandem-wing interference (eqs 80–93, Appendix C): the symbolic-regression coefficients C_TF (fore)
//! and C_TH (hind), in percent (eq 102), for each same-side pair (1, 4) and (2, 3).

use std::f64::consts::PI;

use crate::{Derived, PerWing};

/// Pair k = 0: fore wing 1 (index 0), hind wing 4 (index 3); pair k = 1: fore wing 2, hind wing 3.
const PAIRS: [(usize, usize); 2] = [(0, 3), (1, 2)];

/// Returns C_T in percent for every wing, unclipped (eqs 80–93 with the normalisation of plant-spec §3).
pub fn tandem_coefficients(d: &Derived, phi: &PerWing, phi_dot: &PerWing) -> PerWing {
    let mut out = [0.0; 4];
    for (fore, hind) in PAIRS {
        let (ctf, cth) = pair_coefficients(
            d,
            phi[fore],
            phi_dot[fore],
            phi[hind],
            phi_dot[hind],
            fore,
            hind,
        );
        out[fore] = ctf;
        out[hind] = cth;
    }
    out
}

fn pair_coefficients(
    d: &Derived,
    pf: f64,
    pdf: f64,
    ph: f64,
    pdh: f64,
    fore: usize,
    hind: usize,
) -> (f64, f64) {
    let (af, ah) = (d.amplitudes[fore], d.amplitudes[hind]);
    let w = d.omega;
    let cam = 0.5 * (af + ah);
    // Normalised regressors (80)–(91).
    let x0 = pdf / (w * af);
    let x1 = pdh / (w * ah);
    let x2 = (pdf - pdh) / (w * (af + ah));
    let x3 = pf / af;
    let x4 = ph / ah;
    let x5 = (pf - ph) / cam;
    // sin(2πx), sin(4πx), sin(8πx) by the double-angle identities: one sin_cos per regressor.
    let harmonics = |x: f64| {
        let (s2, c2) = (2.0 * PI * x).sin_cos();
        let (s4, c4) = (2.0 * s2 * c2, 1.0 - 2.0 * s2 * s2);
        (s2, s4, 2.0 * s4 * c4)
    };
    let (x6, x8, x10) = harmonics(x3);
    let (x7, x9, x11) = harmonics(x4);
    let k = 11.453;
    // (92)
    let ctf = x0
        * x8
        * (-k * x0 * (-5.0 * x6 + x7) - 2.0 * k * x1 + k * x2 - k * x4 + k * x5
            - k * x7
            - k * x8.sin().sin())
        + x0 * x9 * (k * x10 + k * x11 + k * x2 - 2.0 * k * x4 - k * x5 * (x1 - x11 - x5) - k * x7)
        + 9.0 * x1
        - 7.892 * x2
        + 7.892 * x4
        + x8
        - 6.166;
    // (93)
    let s1 = (x1 - 124.935).sin();
    let cth = 49.314 * x1
        - (x2 - x5 - s1)
            * (x2 + x4 - x8 - 0.994)
            * (x3 + x4 + x6 + x7)
            * (-2.0 * x1 - x10 - x11 + x2
                - x7 * (x1 + x7 - (x10 - x5).sin()) * (x1 + x11 - x9 - 45.822)
                - x8
                - (x2 + x4 - s1) * (2.0 * x0 - 3.0 * x10 - x9 - 34.855) * (x3 + x4 + x6 + x7)
                - 49.314);
    (ctf, cth)
}

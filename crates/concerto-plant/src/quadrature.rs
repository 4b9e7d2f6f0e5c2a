//! 10-point Gauss–Legendre quadrature on [-1, 1] (exact to degree 19). Every strip integral of the
//! quasi-steady model (eqs 15–71) is a polynomial in r of degree ≤ 5, so this is exact (plant-spec §3).

pub const NODES: [f64; 10] = [
    -0.9739065285171717,
    -0.8650633666889845,
    -0.6794095682990244,
    -0.4333953941292472,
    -0.14887433898163122,
    0.14887433898163122,
    0.4333953941292472,
    0.6794095682990244,
    0.8650633666889845,
    0.9739065285171717,
];

pub const WEIGHTS: [f64; 10] = [
    0.06667134430868814,
    0.1494513491505804,
    0.219086362515982,
    0.2692667193099965,
    0.2955242247147528,
    0.2955242247147528,
    0.2692667193099965,
    0.219086362515982,
    0.1494513491505804,
    0.06667134430868814,
];

/// ∫_{a}^{a+len} g(r) dr, summed in the node order of numpy's `leggauss` so the result matches the
/// reference to the last bits.
pub fn integrate(a: f64, len: f64, g: impl Fn(f64) -> f64) -> f64 {
    let mut s = 0.0;
    for (x, w) in NODES.iter().zip(WEIGHTS.iter()) {
        let r = a + (x + 1.0) * 0.5 * len;
        s += w * 0.5 * len * g(r);
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_for_quintic() {
        let v = integrate(0.01, 0.085, |r| r.powi(5));
        let exact = (0.095f64.powi(6) - 0.01f64.powi(6)) / 6.0;
        assert!((v - exact).abs() < 1e-15 * exact.abs().max(1e-300) + 1e-20);
    }
}

//! `exp`, `ln` and `tanh` over whole slices, eight lanes at a time: the `wide` crate's
//! polynomial kernels instead of one scalar libm call per element. The head and the gate take
//! about 2,000 `tanh`, 9,000 `exp` and 1,000 `ln` per update of the default preset (counted from
//! the shapes); as scalar calls they were 14 % of it (docs/performance.md's profile).
//!
//! The kernels are accurate to a few ULP, not correctly rounded, and they round differently
//! from libm: a run is reproducible bit for bit on one build (the same binary, the same
//! target features), not across builds for other CPUs' baselines. Every element, the tail's
//! too, goes through the same 8-lane kernel, so a value never depends on where it sits.

use wide::f32x8;

/// `x ← f(x)` for every element, eight at a time (the tail padded with zeros).
#[inline]
fn map_lanes(xs: &mut [f32], f: impl Fn(f32x8) -> f32x8) {
    let mut chunks = xs.chunks_exact_mut(8);
    for c in &mut chunks {
        let mut lanes = [0.0f32; 8];
        lanes.copy_from_slice(c);
        c.copy_from_slice(f(f32x8::from_array(lanes)).as_array());
    }
    let rest = chunks.into_remainder();
    if !rest.is_empty() {
        let mut lanes = [0.0f32; 8];
        lanes[..rest.len()].copy_from_slice(rest);
        let len = rest.len();
        rest.copy_from_slice(&f(f32x8::from_array(lanes)).as_array()[..len]);
    }
}

/// `x ← eˣ`.
pub(crate) fn exp_all(xs: &mut [f32]) {
    map_lanes(xs, f32x8::exp);
}

/// `x ← ln x`.
pub(crate) fn ln_all(xs: &mut [f32]) {
    map_lanes(xs, f32x8::ln);
}

/// `x ← tanh x`.
pub(crate) fn tanh_all(xs: &mut [f32]) {
    map_lanes(xs, f32x8::tanh);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Relative error against libm (in f64) over the ranges the head and the gate see, tails
    /// included (lengths that are not multiples of 8).
    #[test]
    fn kernels_agree_with_libm_to_a_few_ulp() {
        let xs: Vec<f32> = (0..1003).map(|i| (i as f32 - 501.0) * 0.037).collect();
        for (name, f, reference, domain) in [
            (
                "exp",
                exp_all as fn(&mut [f32]),
                f64::exp as fn(f64) -> f64,
                -20.0..20.0,
            ),
            ("tanh", tanh_all, f64::tanh, -20.0..20.0),
            ("ln", ln_all, f64::ln, 1e-6..20.0),
        ] {
            let input: Vec<f32> = xs
                .iter()
                .map(|x| {
                    if domain.contains(x) {
                        *x
                    } else {
                        x.abs() + 1e-6
                    }
                })
                .collect();
            let mut got = input.clone();
            f(&mut got);
            for (x, y) in input.iter().zip(&got) {
                let want = reference(*x as f64);
                let err = (*y as f64 - want).abs() / want.abs().max(1e-30);
                assert!(err < 1e-6, "{name}({x}) = {y}, libm {want}: {err:e}");
            }
        }
    }

    #[test]
    fn an_element_does_not_depend_on_its_position() {
        let xs: Vec<f32> = (0..13).map(|i| i as f32 * 0.3 - 2.0).collect();
        let mut whole = xs.clone();
        exp_all(&mut whole);
        for (i, x) in xs.iter().enumerate() {
            let mut one = [*x];
            exp_all(&mut one);
            assert_eq!(one[0].to_bits(), whole[i].to_bits(), "element {i}");
        }
    }
}

//! `cargo run --release -p concerto-sac --example bench [seconds]`: updates/s and inference µs
//! of the default (MLP) and Concerto actors at n = m = 4.

use concerto_sac::{ActorKind, ObsLayout, SacConfig, bench_updates};

fn main() -> Result<(), concerto_sac::SacError> {
    let seconds: f64 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(3.0);
    let layout = ObsLayout::new(4, 4);
    for (name, cfg) in [
        ("default (Adam, Mlp)", SacConfig::default()),
        (
            "default, Concerto actor",
            SacConfig {
                actor: ActorKind::Concerto,
                ..SacConfig::default()
            },
        ),
        ("paper (Lion, Concerto)", SacConfig::paper()),
    ] {
        let r = bench_updates(&cfg, layout, seconds)?;
        println!(
            "{name:26} obs {:2}: {:7.1} updates/s ({:5.3} ms/update), inference {:5.2} µs deterministic, {:5.2} µs stochastic",
            layout.obs_dim(),
            r.updates_per_second,
            1e3 / r.updates_per_second,
            r.inference_us,
            r.inference_stochastic_us
        );
    }
    Ok(())
}

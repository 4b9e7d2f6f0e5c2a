//! `cargo run --release -p concerto-sac --example bench [seconds] [name filter]`: updates/s
//! and inference µs of the default (MLP), Concerto and paper configs at n = m = 4, as wall
//! clock (`bench_updates`) and as this thread's CPU time (`/proc/thread-self/schedstat`, so
//! the figure holds on a loaded machine).

use concerto_sac::{ActorKind, ObsLayout, Sac, SacConfig, bench_updates};

fn cpu_ns() -> Option<u64> {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

fn cpu_ms_per_update(cfg: &SacConfig, layout: ObsLayout, n: usize) -> Option<f64> {
    let mut sac = Sac::new(cfg, layout, 4).ok()?;
    let od = layout.obs_dim();
    for k in 0..sac.min_transitions().max(256) {
        let x = (k as f32 * 0.37).sin();
        sac.push(&vec![x; od], &[x; 4], -x.abs(), &vec![-x; od], false)
            .ok()?;
    }
    for _ in 0..20 {
        sac.update().ok()?;
    }
    let t0 = cpu_ns()?;
    for _ in 0..n {
        sac.update().ok()?;
    }
    Some((cpu_ns()? - t0) as f64 / 1e6 / n as f64)
}

fn main() -> Result<(), concerto_sac::SacError> {
    let seconds: f64 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(3.0);
    let only = std::env::args().nth(2).unwrap_or_default();
    let layout = ObsLayout::new(4, 4);
    for (name, cfg) in [
        ("default (Adam, Concerto)", SacConfig::default()),
        (
            "default, Mlp actor",
            SacConfig {
                actor: ActorKind::Mlp,
                ..SacConfig::default()
            },
        ),
        ("paper (Lion, Concerto)", SacConfig::paper()),
    ] {
        if !name.contains(only.as_str()) {
            continue;
        }
        let cpu = cpu_ms_per_update(&cfg, layout, 500).unwrap_or(f64::NAN);
        if seconds <= 0.0 {
            println!("{name:24} cpu {cpu:5.3} ms/update (500 updates)");
            continue;
        }
        let r = bench_updates(&cfg, layout, seconds, 1, 1)?;
        println!(
            "{name:24} obs {}: wall {:6.1} updates/s | cpu {:5.3} ms/update = {:6.1} updates/s | inference {:5.2} µs det, {:5.2} µs stoch",
            layout.obs_dim(),
            r.updates_per_second,
            cpu,
            1e3 / cpu,
            r.inference_us,
            r.inference_stochastic_us
        );
    }
    Ok(())
}

//! `concerto bench ...`: throughput figures (recorded in docs/performance.md with their commands).

use std::time::Instant;

use anyhow::Result;
use clap::{Args, Subcommand};
use concerto_plant::{NamedCondition, Plant, PlantParams, TandemWingPlant};

#[derive(Subcommand, Debug)]
pub enum BenchCommand {
    /// Plant steps per second on one thread (4 wings, RK4, 2 substeps per 0.5 ms step).
    Plant(PlantBench),
}

#[derive(Args, Debug)]
pub struct PlantBench {
    /// Seconds to measure for.
    #[arg(long, default_value_t = 2.0)]
    pub seconds: f64,
    #[arg(long)]
    pub json: bool,
}

pub fn run(b: BenchCommand) -> Result<()> {
    match b {
        BenchCommand::Plant(a) => plant(a),
    }
}

fn plant(a: PlantBench) -> Result<()> {
    let cond = NamedCondition::Hz40Standard.condition().expect("Table 1");
    let mut plant = TandemWingPlant::new(&PlantParams::default(), &cond)?;
    let bias = plant.dynamics().preload_torque();
    plant.apply_torque(bias);
    let start = Instant::now();
    let mut steps = 0u64;
    while start.elapsed().as_secs_f64() < a.seconds {
        for _ in 0..10_000 {
            plant.advance()?;
        }
        steps += 10_000;
        plant.reset();
        plant.apply_torque(bias);
    }
    let sps = steps as f64 / start.elapsed().as_secs_f64();
    if a.json {
        println!("{}", serde_json::json!({ "steps_per_second": sps }));
    } else {
        println!(
            "plant: {sps:.0} steps/s on one thread ({:.2} µs per 0.5 ms step)",
            1e6 / sps
        );
    }
    Ok(())
}

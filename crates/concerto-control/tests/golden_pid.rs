//! The "1000 Hz PID" (zero-slot) trajectories of `shared/plant-golden.json` through the real
//! `ClosedLoop` + `Schedule::Classical1000` + `Pid`, to 1e-9 relative.

use concerto_control::{ClosedLoop, ControllerKind, Pid, Schedule};
use concerto_plant::{NamedCondition, PlantParams, Reference, TandemWingPlant};
use serde_json::Value;

fn golden() -> Value {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../concerto-plant/tests/data/plant-golden.json"
    );
    serde_json::from_str(&std::fs::read_to_string(path).expect("golden file")).expect("golden json")
}

fn close(what: &str, got: f64, want: f64) {
    let ok = (got - want).abs() <= 1e-12 || (got - want).abs() <= 1e-9 * want.abs();
    assert!(ok, "{what}: got {got:e}, want {want:e}");
}

#[test]
fn pid1000_zero_slot_matches_reference() {
    let g = golden();
    let names = [
        ("20Hz std", NamedCondition::Hz20Standard),
        ("40Hz std", NamedCondition::Hz40Standard),
        ("40Hz man", NamedCondition::Hz40Maneuvering),
        ("60Hz std", NamedCondition::Hz60Standard),
    ];
    for (key, named) in names {
        let cond = named.condition().unwrap();
        let plant = TandemWingPlant::new(&PlantParams::default(), &cond).unwrap();
        let pid = Pid::new(ControllerKind::Pid.default_gains(), 1e-3, None).unwrap();
        let mut cl = ClosedLoop::new(
            plant,
            Reference::new(&cond),
            Schedule::Classical1000,
            Some(pid),
            None,
        )
        .unwrap();
        let rec = g["conditions"][key]["pid1000"].as_object().unwrap();
        let mut last_cost = None;
        for k in 0..=1000u64 {
            if let Some(r) = rec.get(&k.to_string()) {
                let want: Vec<f64> = r["state"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|v| v.as_f64().unwrap())
                    .collect();
                for (i, (got, w)) in cl.plant().state().iter().zip(want).enumerate() {
                    close(&format!("{key} pid k={k} x[{i}]"), *got, w);
                }
                if let Some(c) = last_cost {
                    close(
                        &format!("{key} pid reward k={k}"),
                        c,
                        r["reward"].as_f64().unwrap(),
                    );
                }
            }
            if k == 1000 {
                break;
            }
            let out = cl.step([0.0; 4]).unwrap();
            assert!(!out.terminated);
            last_cost = Some(out.cost);
        }
    }
}

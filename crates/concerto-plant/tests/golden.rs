//! Conformance against `shared/plant-golden.json` (vendored in tests/data), produced by the numpy
//! reference `shared/reference/plant.py`: every state, reward, aerodynamic torque, added-mass matrix,
//! membrane term and derivative must match to 1e-9 relative (1e-12 absolute near zero).

use concerto_plant::{
    Condition, DT, Dynamics, NamedCondition, Plant, PlantParams, Reference, TandemWingPlant,
};
use serde_json::Value;

pub fn golden() -> Value {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/plant-golden.json");
    serde_json::from_str(&std::fs::read_to_string(path).expect("golden file")).expect("golden json")
}

fn close(what: &str, got: f64, want: f64) {
    let ok = (got - want).abs() <= 1e-12 || (got - want).abs() <= 1e-9 * want.abs();
    assert!(
        ok,
        "{what}: got {got:e}, want {want:e}, rel {:e}",
        ((got - want) / want).abs()
    );
}

fn vec_of(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

pub fn condition_for(name: &str) -> Condition {
    let n = match name {
        "20Hz std" => NamedCondition::Hz20Standard,
        "40Hz std" => NamedCondition::Hz40Standard,
        "40Hz man" => NamedCondition::Hz40Maneuvering,
        "60Hz std" => NamedCondition::Hz60Standard,
        other => panic!("unknown golden condition {other}"),
    };
    n.condition().unwrap()
}

#[test]
fn embedded_parameters_are_the_defaults() {
    let g = golden();
    let p: PlantParams = serde_json::from_value(g["meta"]["params"].clone()).expect("params parse");
    assert_eq!(p, PlantParams::default());
}

#[test]
fn open_loop_trajectories_match() {
    let g = golden();
    for (name, entry) in g["conditions"].as_object().unwrap() {
        let cond = condition_for(name);
        let mut plant = TandemWingPlant::new(&PlantParams::default(), &cond).unwrap();
        close(
            &format!("{name} K_motor"),
            plant.dynamics().derived.k_motor,
            entry["K_motor"].as_f64().unwrap(),
        );
        let reference = Reference::new(&cond);
        let bias = plant.dynamics().preload_torque();
        let rec = entry["open_loop"].as_object().unwrap();
        for k in 0..=1000u64 {
            if let Some(r) = rec.get(&k.to_string()) {
                for (i, (got, want)) in plant.state().iter().zip(vec_of(&r["state"])).enumerate() {
                    close(&format!("{name} open loop k={k} x[{i}]"), *got, want);
                }
                let t = k as f64 * DT;
                let phi_ref = reference.angles(t);
                let cost = 0.25
                    * (0..4)
                        .map(|i| (phi_ref[i] - plant.state()[i]).abs())
                        .sum::<f64>();
                close(
                    &format!("{name} open loop reward k={k}"),
                    cost,
                    r["reward"].as_f64().unwrap(),
                );
            }
            if k == 1000 {
                break;
            }
            let t = k as f64 * DT;
            let u: [f64; 4] = std::array::from_fn(|i| {
                bias[i] + 0.05 * (cond.omega() * t + cond.phases_rad[i]).sin()
            });
            plant.apply_torque(u);
            plant.advance().unwrap();
        }
    }
}

#[test]
fn aerodynamic_test_states_match() {
    let g = golden();
    let cond = NamedCondition::Hz40Standard.condition().unwrap();
    let dyn_ = Dynamics::new(&PlantParams::default(), &cond).unwrap();
    for (n, t) in g["aero_tests"].as_array().unwrap().iter().enumerate() {
        let xs = vec_of(&t["state"]);
        let x: [f64; 16] = xs.try_into().unwrap();
        let loads = dyn_.loads(&x);
        let field = |k: &str| vec_of(&t[k]);
        for (i, l) in loads.iter().enumerate() {
            let w = format!("test {n} wing {}", i + 1);
            close(
                &format!("{w} Ty_single"),
                l.single.t_y,
                field("Ty_single")[i],
            );
            close(
                &format!("{w} Tz_single"),
                l.single.t_z,
                field("Tz_single")[i],
            );
            close(
                &format!("{w} C_T"),
                l.c_t_percent,
                field("C_T_percent_clipped")[i],
            );
            close(
                &format!("{w} Ty_tandem"),
                l.single.t_y * l.tandem_factor,
                field("Ty_tandem")[i],
            );
            close(
                &format!("{w} Tz_tandem"),
                l.single.t_z * l.tandem_factor,
                field("Tz_tandem")[i],
            );
            close(
                &format!("{w} K_wing"),
                l.membrane.k_wing,
                field("K_wing")[i],
            );
            close(
                &format!("{w} C_wing"),
                l.membrane.c_wing,
                field("C_wing")[i],
            );
            let m = t["added_mass_matrix_single"].as_array().unwrap();
            let am = [
                l.added_mass.a11,
                l.added_mass.a12,
                l.added_mass.a21,
                l.added_mass.a22,
            ];
            for (j, got) in am.iter().enumerate() {
                close(&format!("{w} added mass [{j}]"), *got, vec_of(&m[j])[i]);
            }
        }
        let d = dyn_.derivative(&x, &[0.0; 4]);
        for (i, want) in field("deriv").iter().enumerate() {
            close(&format!("test {n} deriv[{i}]"), d[i], *want);
        }
    }
}

//! concerto-policy scores runs without depending on the plant, so it defines the plant's
//! constants it needs locally; they must be the plant's.

#[test]
fn run_metrics_constants_are_the_plants() {
    assert_eq!(concerto_policy::DEG, concerto_plant::DEG);
    assert_eq!(
        concerto_policy::DAMAGE_LIMIT_RAD,
        concerto_plant::DAMAGE_LIMIT_RAD
    );
}

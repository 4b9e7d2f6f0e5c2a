//! ARCHITECTURE.md's invariants about what a crate does not know, checked on the dependency graph
//! cargo resolves (`cargo metadata`, normal dependencies, transitively): a crate that gains a
//! dependency the code map says it lacks fails here, not in a reviewer's eye.

use std::collections::BTreeSet;

use anyhow::{Context, Result};

/// This machine's target triple (`rustc -vV`): the graph is the one built here, so nothing has to
/// be fetched for other platforms.
fn host() -> Result<String> {
    let out = std::process::Command::new("rustc")
        .arg("-vV")
        .output()
        .context("running rustc -vV")?;
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .find_map(|l| l.strip_prefix("host: ").map(str::to_string))
        .context("rustc -vV names no host")
}

/// Every crate `krate` depends on, transitively, as building it alone resolves them (`cargo tree
/// -p KRATE -e normal`: normal dependencies, not dev or build ones, with the features that build
/// enables).
fn reach(krate: &str) -> Result<BTreeSet<String>> {
    let out = std::process::Command::new(env!("CARGO"))
        .args(["tree", "-p", krate, "-e", "normal", "--prefix", "none"])
        .args(["--locked", "--offline", "--target", &host()?])
        .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
        .output()
        .context("running cargo tree")?;
    anyhow::ensure!(
        out.status.success(),
        "cargo tree -p {krate}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    Ok(String::from_utf8_lossy(&out.stdout)
        .lines()
        .skip(1) // the crate itself
        .filter_map(|l| l.split_whitespace().next())
        .map(str::to_string)
        .collect())
}

fn assert_lacks(krate: &str, absent: &[&str]) -> Result<()> {
    let r = reach(krate)?;
    let found: Vec<_> = absent.iter().filter(|a| r.contains(**a)).collect();
    anyhow::ensure!(
        found.is_empty(),
        "{krate} depends on {found:?}, which ARCHITECTURE.md says it does not"
    );
    Ok(())
}

/// The crates of ours `krate` depends on.
fn ours(krate: &str) -> Result<BTreeSet<String>> {
    Ok(reach(krate)?
        .into_iter()
        .filter(|d| d.starts_with("concerto"))
        .collect())
}

fn set(v: &[&str]) -> BTreeSet<String> {
    v.iter().map(|s| s.to_string()).collect()
}

#[test]
fn the_dependency_direction_is_the_code_maps() -> Result<()> {
    // The pure core: no async, no network, no protobuf, no sled.
    let io = ["tokio", "tonic", "hyper", "axum", "prost", "sled", "mio"];
    for core in [
        "concerto-plant",
        "concerto-control",
        "concerto-policy",
        "concerto-sac",
        "concerto-composer",
        "concerto-rollout",
        "concerto-learner",
        "concerto-experiment",
        "concerto-farm",
    ] {
        assert_lacks(core, &io)?;
    }
    // Crates that depend on no crate of ours.
    for leaf in [
        "concerto-plant",
        "concerto-policy",
        "concerto-composer",
        "concerto-farm",
    ] {
        assert_eq!(ours(leaf)?, BTreeSet::new(), "{leaf}");
    }
    // burn is concerto-sac's test reference (a dev-dependency): not even the learner links it.
    for learner_side in [
        "concerto-sac",
        "concerto-learner",
        "concerto-server",
        "concerto",
    ] {
        assert_lacks(learner_side, &["burn"])?;
    }
    // Nothing a bench host links reaches the learning core.
    for no_burn in [
        "concerto-plant",
        "concerto-control",
        "concerto-policy",
        "concerto-composer",
        "concerto-rollout",
        "concerto-client",
        "concerto-proto",
        "concerto-onnx",
        "concerto-farm",
    ] {
        assert_lacks(no_burn, &["burn", "concerto-sac"])?;
    }
    // The client (an API boundary): the protocol and plain values, nothing of the learner.
    assert_eq!(
        ours("concerto-client")?,
        set(&["concerto-proto", "concerto-policy"])
    );
    assert_lacks("concerto-client", &["sled", "axum"])?;
    assert_eq!(ours("concerto-onnx")?, set(&["concerto-policy"]));
    // The worker reaches the learner only through the client.
    assert_lacks(
        "concerto-worker",
        &["concerto-server", "concerto-store", "sled", "axum"],
    )?;
    // The files know no network, and the log and checkpoints no sled (the policy store's).
    assert_lacks(
        "concerto-persist",
        &["tokio", "tonic", "sled", "concerto-proto"],
    )?;
    assert_lacks("concerto-store", &["tokio", "tonic", "burn"])?;
    for not_sled in ["concerto-experiment", "concerto-persist", "concerto-wire"] {
        assert_lacks(not_sled, &["sled", "concerto-store"])?;
    }
    // The experiment core knows no protobuf; the conversion is concerto-wire's.
    assert_lacks("concerto-experiment", &["concerto-proto", "concerto-wire"])?;
    // The learner server is used by the binary alone.
    for lib in [
        "concerto-worker",
        "concerto-client",
        "concerto-wire",
        "concerto-experiment",
    ] {
        assert_lacks(lib, &["concerto-server", "concerto"])?;
    }
    Ok(())
}

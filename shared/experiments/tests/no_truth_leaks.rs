//! The truth can't leak (issue 3): the correlation core must not depend, directly or through
//! anything else, on the sky model or the photon emulator, so that its estimates come from the
//! timestamps alone. Read from `cargo metadata`'s resolved dependency graph, normal, build and
//! dev dependencies alike.

use std::collections::{HashMap, HashSet};
use std::process::Command;

#[test]
fn the_receiving_side_depends_on_neither_sky_nor_photons() {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .args(["metadata", "--format-version", "1", "--locked", "--offline"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("run cargo metadata");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let meta: serde_json::Value = serde_json::from_slice(&out.stdout).expect("metadata JSON");
    let name_of: HashMap<&str, &str> = meta["packages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| (p["id"].as_str().unwrap(), p["name"].as_str().unwrap()))
        .collect();
    let nodes: HashMap<&str, Vec<&str>> = meta["resolve"]["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| {
            let deps = n["deps"]
                .as_array()
                .unwrap()
                .iter()
                .map(|d| d["pkg"].as_str().unwrap())
                .collect();
            (n["id"].as_str().unwrap(), deps)
        })
        .collect();
    // Every crate on the receiving side: the correlation core, the pipeline library and the
    // correlator service. None may reach the sky model, the emulator, the experiments (which
    // hold the truth) or the world-side services' library.
    for receiver in [
        "skyclock-correlate",
        "skyclock-pipeline",
        "skyclock-correlator",
    ] {
        let start = name_of
            .iter()
            .find(|(_, n)| **n == receiver)
            .map(|(id, _)| *id)
            .unwrap_or_else(|| panic!("{receiver} in the workspace"));
        let mut seen = HashSet::new();
        let mut stack = vec![start];
        while let Some(id) = stack.pop() {
            if seen.insert(id) {
                stack.extend(nodes.get(id).into_iter().flatten().copied());
            }
        }
        let names: HashSet<&str> = seen.iter().map(|id| name_of[id]).collect();
        assert!(
            names.contains("realfft"),
            "the walk from {receiver} found the FFT crate: {names:?}"
        );
        for forbidden in [
            "skyclock-sky",
            "skyclock-photons",
            "skyclock-experiments",
            "skyclock-world",
        ] {
            assert!(!names.contains(forbidden), "{receiver} reaches {forbidden}");
        }
    }
}

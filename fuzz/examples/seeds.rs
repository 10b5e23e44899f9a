//! Writes the valid seed files of `skyclock_timetags::fuzz::seeds` into `fuzz/corpus/<target>/`
//! for every target, next to the malformed files the README passes from
//! `tests/data/timetags/`.
//!
//! Usage: `cargo run --manifest-path fuzz/Cargo.toml --example seeds`

use std::path::Path;

const TARGETS: [&str; 6] = [
    "a1",
    "a1_legacy",
    "ptu",
    "csv",
    "native",
    "native_recovering",
];

fn main() -> std::io::Result<()> {
    let corpus = Path::new(env!("CARGO_MANIFEST_DIR")).join("corpus");
    for target in TARGETS {
        let dir = corpus.join(target);
        std::fs::create_dir_all(&dir)?;
        for (name, bytes) in skyclock_timetags::fuzz::seeds() {
            std::fs::write(dir.join(format!("seed-{name}")), bytes)?;
        }
        println!(
            "{}: {} seeds",
            dir.display(),
            skyclock_timetags::fuzz::seeds().len()
        );
    }
    Ok(())
}

//! Process tests of how the recorder and the replay treat files on disk (issue 17): the
//! recorder never overwrites an earlier recording unless `--force`, creates its files before
//! it subscribes and reports a failure; the replay drops a1 events flagged as rollovers unless
//! `--keep-flagged-a1`; `scripts/replay` takes `--backpressure-deadline-ms` and prints its help
//! alone. None of them needs a source: each is a few seconds at most.

use std::path::Path;
use std::time::Duration;

use skyclock_tests::{read_json, Run};

/// Bound on each run: the processes here start, do one thing and stop.
const DEADLINE: Duration = Duration::from_secs(120);

fn strings(args: &[&str]) -> Vec<String> {
    args.iter().map(|s| s.to_string()).collect()
}

fn path_str(p: &Path) -> String {
    p.to_str().expect("UTF-8 test path").to_owned()
}

fn log(run: &Run, label: &str) -> String {
    std::fs::read_to_string(run.dir.join(format!("{label}.log"))).unwrap_or_default()
}

#[test]
fn the_replay_drops_a1_events_flagged_as_rollovers_unless_kept() {
    let link = "flg";
    // 1000 events 1 us apart: even ones on channel 0 (local), odd ones on channel 1 (remote);
    // every fourth event flagged as a rollover (250 of them, on channel 0).
    let mut bytes = Vec::new();
    for k in 0..1000u64 {
        let t = (1_000_000 + k * 1_000_000) * 256 / 1000;
        let flag = if k % 4 == 0 { 0x10 } else { 0 };
        bytes.extend(((t << 10) | flag | (1 << (k % 2))).to_le_bytes());
    }
    for (keep, tags) in [(false, 750), (true, 1000)] {
        let mut run = Run::new("flg", &[link], DEADLINE);
        let file = run.dir.join("tags.a1");
        std::fs::write(&file, &bytes).unwrap();
        let report = run.dir.join("replay.json");
        let mut args = strings(&[
            "--run-id",
            &run.id,
            "--speed",
            "max",
            "--expect-subscribers",
            "0",
            "--report",
            &path_str(&report),
        ]);
        if keep {
            args.push("--keep-flagged-a1".into());
        }
        args.push(format!("{}={link}:a:0,1", path_str(&file)));
        let r = run.spawn("replay", "skyclock-replay", &args);
        run.wait_ok(r);
        let v = read_json(&report);
        assert_eq!(v["tags"], tags, "--keep-flagged-a1 {keep}: {v}");
        let text = log(&run, "replay");
        let said = if keep {
            "250 a1 events flagged as rollovers read as detections"
        } else {
            "250 a1 events flagged as rollovers dropped"
        };
        assert!(text.contains(said), "{text}");
        assert!(run.leftovers().is_empty());
    }
}


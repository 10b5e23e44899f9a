//! Instrument delays, injected and calibrated (issue 11; docs/model.md section 8): the sources
//! add a fixed delay to each of the four channels (`skyclock-source --delays`), and the
//! correlator subtracts the delays it is told (`skyclock-correlator --delays`). Judged by the
//! emulator's truth: without calibration delta is biased by exactly what the delays predict,
//! `((b_remote - a_local) - (a_remote - b_local)) / 2`; with the right calibration there is no
//! bias; with a calibration error of X ps on one channel the bias is X/2.

use std::path::Path;
use std::time::Duration;

use skyclock_tests::{read_csv, set_arg, truth, truth_at, LinkArgs, Run};

/// Bound on one run of a few seconds of sim time on a loaded 2-core machine.
const DEADLINE: Duration = Duration::from_secs(240);

/// The injected delays, ps: T_AB gains 2500 - 1200 = 1300 and T_BA gains 300 - 700 = -400, so
/// an uncalibrated delta is off by (1300 + 400) / 2 = 850 ps.
const INJECTED: [f64; 4] = [1200.0, 300.0, 700.0, 2500.0];
const INJECTED_BIAS_PS: f64 = 850.0;
/// The calibration error on B's local channel, ps: its correction grows by X/2.
const B_LOCAL_ERROR_PS: f64 = 400.0;

fn delays_toml(link: &str, [al, ar, bl, br]: [f64; 4]) -> String {
    format!(
        "[links.{link}]\na_local_ps = {al}\na_remote_ps = {ar}\nb_local_ps = {bl}\nb_remote_ps = {br}\n"
    )
}

/// The mean error of the locked estimates in `out` against the truth, with its standard
/// error (distinct intervals hold distinct photons, so their errors are independent).
fn mean_error(run: &Run, out: &Path, link: &str) -> (f64, f64, usize) {
    let truth = truth(run);
    let rows = read_csv(&out.join(format!("estimates-{link}.csv")));
    let (mut sum, mut var, mut n) = (0.0, 0.0, 0usize);
    for r in rows.iter().filter(|r| r["status"] == "locked") {
        let t: u64 = r["reference_time_ps"].parse().unwrap();
        let d: f64 = r["delta_ps"].parse().unwrap();
        let s: f64 = r["sigma_ps"].parse().unwrap();
        sum += d - truth_at(&truth, t);
        var += s * s;
        n += 1;
    }
    assert!(n >= 15, "{n} locked estimates");
    (sum / n as f64, var.sqrt() / n as f64, n)
}

/// Runs the link with `INJECTED` delays at the sources, and one correlator per calibration
/// (`None`: no --delays); returns each correlator's (mean error, its sigma, estimates).
fn run_with(tag: &str, seed: u64, calibrations: &[Option<[f64; 4]>]) -> Vec<(f64, f64, usize)> {
    let link = tag;
    let l = LinkArgs {
        link: link.into(),
        duration_s: 4.0,
        seed,
    };
    let mut run = Run::new(tag, &[link], DEADLINE);
    let injected = run.dir.join("injected.toml");
    std::fs::write(&injected, delays_toml(link, INJECTED)).unwrap();
    let mut outs = Vec::new();
    let mut procs = Vec::new();
    for (k, cal) in calibrations.iter().enumerate() {
        let out = run.dir.join(format!("out{k}"));
        std::fs::create_dir_all(&out).unwrap();
        let mut args = l.correlator(&run, &out);
        if let Some(d) = cal {
            let path = run.dir.join(format!("calibration{k}.toml"));
            std::fs::write(&path, delays_toml(link, *d)).unwrap();
            args.extend(["--delays".into(), path.display().to_string()]);
        }
        procs.push(run.spawn(&format!("correlator{k}"), "skyclock-correlator", &args));
        outs.push(out);
    }
    let mut geo = l.geometry(&run);
    set_arg(
        &mut geo,
        "--expect-subscribers",
        &calibrations.len().to_string(),
    );
    let g = run.spawn("geometry", "skyclock-geometry", &geo);
    for party in ["a", "b"] {
        let mut args = l.source(&run, party);
        set_arg(
            &mut args,
            "--expect-subscribers",
            &calibrations.len().to_string(),
        );
        args.extend(["--delays".into(), injected.display().to_string()]);
        let p = run.spawn(&format!("source-{party}"), "skyclock-source", &args);
        procs.push(p);
    }
    for p in procs {
        run.wait_ok(p);
    }
    run.wait_ok(g);
    outs.iter().map(|o| mean_error(&run, o, link)).collect()
}

#[test]
fn delays_bias_delta_by_half_their_difference_and_calibration_removes_it() {
    let exact = INJECTED;
    let mut off = INJECTED;
    off[2] += B_LOCAL_ERROR_PS;
    let first = run_with("dly", 21, &[None, Some(exact)]);
    let second = run_with("dlx", 22, &[Some(off)]);
    let cases = [
        ("no calibration", first[0], INJECTED_BIAS_PS),
        ("exact calibration", first[1], 0.0),
        // The correction includes b_local / 2 too much: delta comes out X/2 low.
        ("B local off by 400 ps", second[0], -B_LOCAL_ERROR_PS / 2.0),
    ];
    for (what, (mean, sigma, n), expected) in cases {
        // 4 standard errors of the mean (a few ps), far below the 200 ps and 850 ps tested.
        assert!(
            (mean - expected).abs() <= 4.0 * sigma,
            "{what}: mean error {mean:.1} ps +- {sigma:.1} over {n} estimates, expected {expected} ps"
        );
    }
}

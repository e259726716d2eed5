//! Fuzzing on stable Rust: structure-aware mutation of valid inputs, driven by a seeded
//! RNG, through the public API. Targets:
//!
//! - `recording_dir`: frames.csv, recording.json (and truth.json) of a directory recording;
//! - `mcap`: MCAP recordings, container records and CDR payloads;
//! - `image`: PNG and JPEG files through the decoder the pipeline uses;
//! - `config`: the TOML configuration, and the control stage under a valid one;
//! - `segmentation`: arbitrary pixels into the marker detection;
//! - `ros2_bag`: ROS 2 bag folders (`metadata.yaml`, split files, `/tf`) and their options;
//! - `live` (feature `live`): the Zenoh payload decoders of `live::messages`;
//! - `manifest`: batch manifests, CSV and JSON lines (and a shard of one run).
//!
//! Every case must end in a clean error (one line) or a frame skipped with its reason:
//! never a panic, an abort, an allocation over 1 GiB ([`guard`]) or a case over 10 s.
//! Cases run in a child process ([`driver`]), so an abort ends one case only.
//!
//! `cargo test --test fuzz` runs a bounded number of cases per target (fixed seeds) and
//! replays the crash corpus `tests/fuzz_corpus/<target>/` (inputs that once failed,
//! kept as regression tests; `tests/fuzz_corpus/pending/<target>/` holds the ones whose
//! fix is still to come, replayed only on demand). Long runs: `tools/fuzz.sh TARGET
//! SECONDS [SEED]` (docs/robustness.md).

#[path = "fuzz/common.rs"]
mod common;
#[path = "fuzz/driver.rs"]
mod driver;
#[path = "fuzz/guard.rs"]
mod guard;
#[path = "fuzz/mutate.rs"]
mod mutate;
#[path = "fuzz/target_bag.rs"]
mod target_bag;
#[path = "fuzz/target_config.rs"]
mod target_config;
#[path = "fuzz/target_dir.rs"]
mod target_dir;
#[path = "fuzz/target_image.rs"]
mod target_image;
#[cfg(feature = "live")]
#[path = "fuzz/target_live.rs"]
mod target_live;
#[path = "fuzz/target_manifest.rs"]
mod target_manifest;
#[path = "fuzz/target_mcap.rs"]
mod target_mcap;
#[path = "fuzz/target_segmentation.rs"]
mod target_segmentation;

use std::path::{Path, PathBuf};
use std::time::Duration;

use common::Input;
use driver::{Budget, Report};
use mutate::Rng;

#[global_allocator]
static ALLOCATOR: guard::Guard = guard::Guard;

/// A level a case can get to (opened, yielded frames, decoded images, ran the pipeline,
/// …), and the least share of cases that get there, derived from the generator's rates.
#[derive(Debug)]
pub struct Depth {
    /// What reaching it means, as printed.
    pub name: &'static str,
    /// A lower bound on the probability that a case gets this far: the probability that
    /// its generator leaves the input unchanged, or changes it only in ways the contract
    /// says keep this level (the derivation is beside each target's table). The bounded
    /// runs assert at least `binomial_floor(cases, p_min)` cases reached it.
    pub p_min: f64,
}

/// A fuzz target: how to make a case's input, and how to run it.
pub struct Target {
    /// The name on the command line (`tools/fuzz.sh NAME`) and in the corpus.
    pub name: &'static str,
    /// A mutated valid input.
    pub generate: fn(&mut Rng) -> Input,
    /// Runs one input through the public API; `Err` when a check fails. It calls
    /// `common::reach(k)` as the case gets past level `k` of `depths`.
    pub execute: fn(&Input) -> Result<(), String>,
    /// The levels a case can reach, in order (level `k` is `depths[k - 1]`).
    pub depths: &'static [Depth],
}

pub static TARGETS: &[Target] = &[
    Target {
        name: "recording_dir",
        generate: target_dir::generate,
        execute: target_dir::execute,
        depths: target_dir::DEPTHS,
    },
    Target {
        name: "mcap",
        generate: target_mcap::generate,
        execute: target_mcap::execute,
        depths: target_mcap::DEPTHS,
    },
    Target {
        name: "image",
        generate: target_image::generate,
        execute: target_image::execute,
        depths: target_image::DEPTHS,
    },
    Target {
        name: "config",
        generate: target_config::generate,
        execute: target_config::execute,
        depths: target_config::DEPTHS,
    },
    Target {
        name: "segmentation",
        generate: target_segmentation::generate,
        execute: target_segmentation::execute,
        depths: target_segmentation::DEPTHS,
    },
    Target {
        name: "ros2_bag",
        generate: target_bag::generate,
        execute: target_bag::execute,
        depths: target_bag::DEPTHS,
    },
    #[cfg(feature = "live")]
    Target {
        name: "live",
        generate: target_live::generate,
        execute: target_live::execute,
        depths: target_live::DEPTHS,
    },
    Target {
        name: "manifest",
        generate: target_manifest::generate,
        execute: target_manifest::execute,
        depths: target_manifest::DEPTHS,
    },
];

fn target(name: &str) -> &'static Target {
    TARGETS.iter().find(|t| t.name == name).expect("a target")
}

/// The seed of the bounded runs of `cargo test`.
const TEST_SEED: u64 = 20_100_202;

/// Failures known and being fixed elsewhere: (target, texts the failure contains). The
/// bounded runs of `cargo test` print them without failing; long runs and the corpus
/// replay report them as any other. Remove an entry when its fix lands (and move its
/// inputs from `tests/fuzz_corpus/pending/` to `tests/fuzz_corpus/<target>/`).
const KNOWN: &[(&str, &[&str])] = &[
    // None: every failure found so far is fixed, and its input replayed from the corpus.
];

/// The time bound of a case: the bounded runs' is shorter (a known hang costs less);
/// long runs take `STEREOSERVO_FUZZ_CASE_SECONDS` when set.
const CASE_LIMIT_TEST: Duration = Duration::from_secs(5);
const CASE_LIMIT_LONG: Duration = Duration::from_secs(10);

fn case_limit_long() -> Duration {
    std::env::var("STEREOSERVO_FUZZ_CASE_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .map_or(CASE_LIMIT_LONG, Duration::from_secs)
}

/// Where the bounded runs of `cargo test` save failing inputs (not the source tree).
fn scratch_failures() -> PathBuf {
    PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("fuzz-failures")
}

fn corpus() -> PathBuf {
    common::root().join("tests").join("fuzz_corpus")
}

/// The probability a correct generator is allowed to fail a depth check: a run from any
/// other seed fails it at most once in a thousand.
const DEPTH_ALPHA: f64 = 1e-3;

/// The largest `k` with P(X < k) ≤ `alpha` for X ~ Binomial(`n`, `p`): a run of `n` cases,
/// each reaching a level with probability at least `p`, has `k` cases there or more but
/// with probability `alpha`.
fn binomial_floor(n: u64, p: f64, alpha: f64) -> u64 {
    // ln P(X = j) from j = 0 up, summed until the tail passes alpha.
    let (ln_p, ln_q) = (p.ln(), (1.0 - p).ln());
    let mut ln_pmf = n as f64 * ln_q;
    let mut cdf = 0.0;
    for j in 0..=n {
        if j > 0 {
            ln_pmf += ((n - j + 1) as f64).ln() - (j as f64).ln() + ln_p - ln_q;
        }
        cdf += ln_pmf.exp();
        if cdf > alpha {
            return j;
        }
    }
    n
}

/// Asserts that enough of a run's cases got to each of its target's levels.
fn assert_depths(report: &Report) {
    for (i, level) in report.levels.iter().enumerate() {
        let floor = binomial_floor(report.cases, level.p_min, DEPTH_ALPHA);
        let got = report.reaching(i + 1);
        // The run must be long enough that a generator whose cases never get there fails.
        assert!(
            floor >= 1,
            "{}: {} cases are too few to check \"{}\" (p ≥ {}): raise the count",
            report.target,
            report.cases,
            level.name,
            level.p_min
        );
        println!(
            "fuzz {}: depth \"{}\": {got} of {} cases ({:.0} %), at least {floor} asserted (p ≥ {:.3})",
            report.target,
            level.name,
            report.cases,
            100.0 * got as f64 / report.cases.max(1) as f64,
            level.p_min
        );
        assert!(
            got >= floor,
            "{}: only {got} of {} cases reached \"{}\", fewer than the {floor} its generator's rates give (p ≥ {}): the generator's cases are refused too early",
            report.target,
            report.cases,
            level.name,
            level.p_min
        );
    }
}

fn bounded(name: &str, cases: u64) {
    let report = driver::fuzz(
        target(name),
        TEST_SEED,
        Budget::Cases(cases),
        CASE_LIMIT_TEST,
        &scratch_failures(),
    );
    report.print();
    let known = |what: &str| {
        KNOWN
            .iter()
            .any(|(t, texts)| *t == name && texts.iter().all(|x| what.contains(x)))
    };
    let unexpected: Vec<_> = report.failures.iter().filter(|f| !known(&f.what)).collect();
    if unexpected.len() < report.failures.len() {
        println!(
            "fuzz {name}: {} known failures (being fixed elsewhere: see KNOWN)",
            report.failures.len() - unexpected.len()
        );
    }
    assert_eq!(report.cases, cases, "not every case ran");
    assert!(
        unexpected.is_empty(),
        "{name}: {} failures, e.g. case {}: {} (input saved as {:?})",
        unexpected.len(),
        unexpected[0].case,
        unexpected[0].what,
        unexpected[0].saved
    );
    assert_depths(&report);
}

#[test]
fn binomial_floor_matches_tails_computed_by_hand() {
    // Bin(40, 1/6): P(X = 0) = (5/6)^40 = 6.8e-4 ≤ 1e-3 < P(X ≤ 1) = 6.2e-3.
    assert_eq!(binomial_floor(40, 1.0 / 6.0, 1e-3), 1);
    // Bin(10, 1/2): P(X ≤ 0) = 9.8e-4 ≤ 1e-3 < P(X ≤ 1) = 1.1e-2.
    assert_eq!(binomial_floor(10, 0.5, 1e-3), 1);
    // Too few cases: (1 − 0.1)^10 = 0.35.
    assert_eq!(binomial_floor(10, 0.1, 1e-3), 0);
    // Certain: every case.
    assert_eq!(binomial_floor(50, 1.0 - 1e-15, 1e-3), 50);
}

#[test]
fn fuzz_recording_dir() {
    bounded("recording_dir", 200);
}

#[test]
fn fuzz_mcap() {
    bounded("mcap", 200);
}

#[test]
fn fuzz_image() {
    bounded("image", 3000);
}

#[test]
fn fuzz_config() {
    bounded("config", 120);
}

#[test]
fn fuzz_segmentation() {
    bounded("segmentation", 600);
}

#[test]
fn fuzz_ros2_bag() {
    bounded("ros2_bag", 150);
}

#[cfg(feature = "live")]
#[test]
fn fuzz_live() {
    bounded("live", 2000);
}

#[test]
fn fuzz_manifest() {
    bounded("manifest", 300);
}

/// The saved inputs under `dir/<target>/`, sorted.
fn corpus_entries(dir: &Path, target: &str) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir.join(target))
        .map(|rd| {
            rd.filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.file_name().is_some_and(|n| !n.to_string_lossy().starts_with('.')))
                .filter(|p| p.extension().is_none_or(|e| e != "md"))
                .collect()
        })
        .unwrap_or_default();
    files.sort();
    files
}

#[test]
fn crash_corpus_replays_without_failure() {
    let mut failed = Vec::new();
    for t in TARGETS {
        let files = corpus_entries(&corpus(), t.name);
        if files.is_empty() {
            continue;
        }
        let report = driver::replay(t, &files, CASE_LIMIT_LONG);
        report.print();
        failed.extend(
            report
                .failures
                .into_iter()
                .map(|f| format!("{}: {:?}: {}", t.name, f.saved, f.what)),
        );
    }
    assert!(failed.is_empty(), "{failed:#?}");
}

/// The child process of the driver: does nothing unless `STEREOSERVO_FUZZ_JOB` is set.
#[test]
#[ignore = "run by the fuzz driver in a child process"]
fn fuzz_child() {
    if let Ok(job) = std::env::var("STEREOSERVO_FUZZ_JOB") {
        driver::child_main(&job);
    }
}

/// Long runs (`tools/fuzz.sh`): `STEREOSERVO_FUZZ_TARGET` (a name, `all`, or `pending`
/// to replay the pending corpus), `STEREOSERVO_FUZZ_SECONDS` per target (default 60),
/// `STEREOSERVO_FUZZ_SEED` (default: from the clock). Failing inputs are saved under
/// `tests/fuzz_corpus/<target>/`.
#[test]
#[ignore = "long run: tools/fuzz.sh TARGET SECONDS [SEED]"]
fn fuzz_long() {
    let which = std::env::var("STEREOSERVO_FUZZ_TARGET").unwrap_or_else(|_| "all".into());
    let seconds: f64 = std::env::var("STEREOSERVO_FUZZ_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(60.0);
    let seed: u64 = std::env::var("STEREOSERVO_FUZZ_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| {
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(1, |d| d.as_secs())
        });
    let reports: Vec<Report> = if which == "pending" {
        TARGETS
            .iter()
            .filter_map(|t| {
                let files = corpus_entries(&corpus().join("pending"), t.name);
                (!files.is_empty()).then(|| driver::replay(t, &files, case_limit_long()))
            })
            .collect()
    } else {
        TARGETS
            .iter()
            .filter(|t| which == "all" || which == t.name)
            .map(|t| {
                println!("fuzz {}: {seconds} s from seed {seed} …", t.name);
                let r = driver::fuzz(t, seed, Budget::Seconds(seconds), case_limit_long(), &corpus());
                r.print();
                r
            })
            .collect()
    };
    assert!(!reports.is_empty() || which == "pending", "no target named {which:?}");
    println!();
    println!("| target | seed | seconds | cases | cases/s | failures | distinct | depth reached |");
    println!("|---|---|---|---|---|---|---|---|");
    for r in &reports {
        let depth: Vec<String> = r
            .levels
            .iter()
            .enumerate()
            .map(|(i, l)| {
                format!(
                    "{} {:.0} %",
                    l.name,
                    100.0 * r.reaching(i + 1) as f64 / r.cases.max(1) as f64
                )
            })
            .collect();
        println!(
            "| {} | {} | {:.0} | {} | {:.1} | {} | {} | {} |",
            r.target,
            r.seed,
            r.seconds,
            r.cases,
            r.cases_per_s(),
            r.failures.len(),
            r.by_signature().len(),
            depth.join(", ")
        );
    }
    for r in &reports {
        r.print();
    }
    let failures: usize = reports.iter().map(|r| r.failures.len()).sum();
    assert_eq!(
        failures, 0,
        "{failures} failing cases (inputs saved under tests/fuzz_corpus/)"
    );
}
